"""The tissue model: equilibrium of a rigid probe held by compliant supports."""

from __future__ import annotations

import re

import numpy as np
import pytest

from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.sim.tissue import DriftingRest, Support, TissueModel

L_MM = 250.0


def two_supports(stiffening: float | None = 8.0, drift: bool = True) -> TissueModel:
    rest_r: np.ndarray | DriftingRest = np.array([0.5, -1.0])
    if drift:
        rest_r = DriftingRest(
            rest0_mm=[0.5, -1.0],
            relax_mm=[3.0, 1.0],
            relax_tau_s=200.0,
            sway_amplitude_mm=[[1.0, 0.5]],
            sway_period_s=[60.0],
            sway_phase_rad=[0.3],
            shift_mm=[[4.0, -2.0]],
            shift_t_s=[500.0],
            shift_width_s=[10.0],
        )
    anal = Support(170.0, [1.0, -2.0], np.diag([0.5, 2.0]), stiffening)
    rectal = Support(205.0, rest_r, [[1.5, 0.3], [0.3, 0.8]], stiffening)
    return TissueModel((anal, rectal), L_MM)


def random_wrists(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.normal(0, 20, n), rng.normal(0, 5, n), rng.normal(0, 20, n)])


@pytest.mark.parametrize("stiffening", [None, 5.0])
def test_one_support_without_drift_is_the_ideal_lever(stiffening: float | None) -> None:
    rest = np.array([3.0, -4.0])
    model = TissueModel((Support(160.0, rest, [[0.7, 0.2], [0.2, 3.0]], stiffening),), L_MM)
    rng = np.random.default_rng(11)
    w = random_wrists(rng, 2000)
    eq = model.equilibrium(w, np.linspace(0, 100, 2000))
    pivot = np.array([rest[0], 160.0, rest[1]])
    np.testing.assert_allclose(eq.fulcrum_mm, np.broadcast_to(pivot, w.shape), atol=1e-9)
    lever_tip = w + L_MM * (pivot - w) / np.linalg.norm(pivot - w, axis=1, keepdims=True)
    np.testing.assert_allclose(eq.tip_mm, lever_tip, atol=1e-9)
    np.testing.assert_allclose(eq.deflection_mm, 0.0, atol=1e-9)


def test_equilibrium_moment_residual_vanishes_with_stiffening() -> None:
    model = two_supports()
    rng = np.random.default_rng(2)
    w = random_wrists(rng, 5000)
    t = np.linspace(0, 1000, 5000)
    eq = model.equilibrium(w, t)
    # forces of several N at lever arms of ~200 mm: a residual of 1e-8 N mm is round-off
    assert np.abs(eq.force_n).max() > 1.0
    assert eq.moment_residual_nmm.max() < 1e-8
    # recompute the moment from the returned forces independently
    h = np.array([170.0, 205.0])[None, :] - w[:, 1:2]
    moment = np.einsum("nk,nka->na", h, eq.force_n)
    assert np.abs(moment).max() < 1e-8
    np.testing.assert_allclose(np.linalg.norm(eq.axis, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.linalg.norm(eq.tip_mm - w, axis=1), L_MM, atol=1e-9)
    assert np.all(eq.fulcrum_mm[:, 1] == 170.0)


def test_linear_tissue_matches_the_closed_form() -> None:
    model = two_supports(stiffening=None, drift=False)
    w = np.array([[4.0, -3.0, 7.0], [-10.0, 2.0, 1.0]])
    eq = model.equilibrium(w, 0.0)
    k = [np.asarray(s.stiffness_n_per_mm) for s in model.supports]
    r = [np.asarray(s.rest_mm) for s in model.supports]
    for i, wi in enumerate(w):
        h = [s.y_mm - wi[1] for s in model.supports]
        lhs = h[0] ** 2 * k[0] + h[1] ** 2 * k[1]
        rhs = -(h[0] * k[0] @ (wi[[0, 2]] - r[0]) + h[1] * k[1] @ (wi[[0, 2]] - r[1]))
        np.testing.assert_allclose(eq.slopes[i], np.linalg.solve(lhs, rhs), rtol=1e-12)


def test_two_isotropic_linear_supports_pivot_about_the_weighted_rest_point() -> None:
    ra, rr = np.array([2.0, -1.0]), np.array([-3.0, 4.0])
    ka, kr = 0.6, 1.8
    model = TissueModel(
        (Support(170.0, ra, ka * np.eye(2)), Support(210.0, rr, kr * np.eye(2))), L_MM
    )
    rng = np.random.default_rng(5)
    w = random_wrists(rng, 300)
    w[:, 1] = -12.0  # constant insertion: a lever, though not about the anus
    eq = model.equilibrium(w, 0.0)
    ha, hr = 170.0 + 12.0, 210.0 + 12.0
    depth = (ha**2 * ka + hr**2 * kr) / (ha * ka + hr * kr)
    point = (ha * ka * ra + hr * kr * rr) / (ha * ka + hr * kr)
    on_axis = w + (depth / eq.axis[:, 1:2]) * eq.axis
    np.testing.assert_allclose(on_axis[:, [0, 2]], np.broadcast_to(point, (300, 2)), atol=1e-9)
    # the anal-plane crossing (the true fulcrum) moves, though
    assert np.ptp(eq.fulcrum_mm[:, 0]) > 5.0


def test_symmetric_set_up_gives_symmetric_answers() -> None:
    model = TissueModel(
        (
            Support(170.0, [0.0, 0.0], np.diag([0.5, 2.0]), 6.0),
            Support(215.0, [0.0, 0.0], np.diag([1.5, 0.7]), 4.0),
        ),
        L_MM,
    )
    on_axis = model.equilibrium(np.array([0.0, 5.0, 0.0]))
    np.testing.assert_allclose(on_axis.axis[0], [0.0, 1.0, 0.0], atol=1e-15)
    w = np.array([[12.0, 3.0, -7.0]])
    mirrors = [np.diag([-1.0, 1.0, 1.0]), np.diag([1.0, 1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
    base = model.equilibrium(w)
    for mirror in mirrors:
        eq = model.equilibrium(w @ mirror)
        np.testing.assert_allclose(eq.tip_mm, base.tip_mm @ mirror, atol=1e-10)
        np.testing.assert_allclose(eq.fulcrum_mm, base.fulcrum_mm @ mirror, atol=1e-10)


def test_jacobian_equals_central_differences() -> None:
    model = two_supports()
    rng = np.random.default_rng(8)
    w = random_wrists(rng, 20)
    t = np.linspace(0, 900, 20)
    jac = model.jacobian(w, t)
    step = 1e-4
    for i in range(w.shape[0]):
        cols = [
            (model.tip(w[i] + step * e, t[i]) - model.tip(w[i] - step * e, t[i])) / (2 * step)
            for e in np.eye(3)
        ]
        # central differences are exact to O(step^2) ~ 1e-8 of curvature terms
        np.testing.assert_allclose(jac[i], np.column_stack(cols), atol=1e-7)
    np.testing.assert_allclose(model.jacobian(w[3], t[3]), jac[3], rtol=0, atol=0)


def test_jacobian_middle_row_is_0_1_0_only_along_y() -> None:
    model = TissueModel((Support(170.0, [0.0, 0.0], np.diag([0.5, 2.0]), 6.0),), L_MM)
    straight = model.jacobian(np.array([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(straight[1], [0.0, 1.0, 0.0], atol=1e-12)
    # the ideal lever about a point at depth a: the lateral gain is 1 - L/a
    np.testing.assert_allclose(straight[0, 0], 1 - L_MM / 170.0, rtol=1e-12)
    tilted = model.jacobian(np.array([30.0, 0.0, -20.0]))
    assert np.abs(tilted[1] - [0.0, 1.0, 0.0]).max() > 1e-2


def test_inverse_round_trip() -> None:
    model = two_supports()
    rng = np.random.default_rng(3)
    w = random_wrists(rng, 200)
    t = np.linspace(0, 1000, 200)
    tips = model.tip(w, t)
    back = model.inverse(tips, t)
    np.testing.assert_allclose(back, w, atol=1e-7)
    np.testing.assert_allclose(model.tip(back, t), tips, atol=1e-9)
    one = model.inverse(tips[0], t[0], wrist_guess_mm=w[0] + 1.0)
    assert one.shape == (3,)
    np.testing.assert_allclose(one, w[0], atol=1e-7)


def test_drifting_rest_point() -> None:
    drift = DriftingRest(
        rest0_mm=[1.0, 2.0],
        relax_mm=[3.0, -1.0],
        relax_tau_s=50.0,
        shift_mm=[[5.0, 0.0]],
        shift_t_s=[100.0],
        shift_width_s=[1.0],
    )
    r = drift(np.array([0.0, 1e6]))
    np.testing.assert_allclose(r[0], [1.0, 2.0], atol=1e-12 + 5.0 * 0.5 * (1 - np.tanh(100)))
    np.testing.assert_allclose(r[1], [9.0, 1.0], atol=1e-12)
    model = TissueModel((Support(170.0, drift, np.eye(2)),), L_MM)
    f = model.fulcrum(np.zeros((2, 3)), np.array([0.0, 1e6]))
    np.testing.assert_allclose(f[:, [0, 2]], r, atol=1e-9)


def test_bad_parameters_have_clear_messages() -> None:
    with pytest.raises(SimulationError, match=re.escape("expected a positive definite matrix")):
        Support(170.0, [0.0, 0.0], [[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(SimulationError, match=re.escape("expected a symmetric 2x2 matrix")):
        Support(170.0, [0.0, 0.0], [[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(SimulationError, match=re.escape("expected shape (2,), got (3,)")):
        Support(170.0, [0.0, 0.0, 0.0], np.eye(2))
    with pytest.raises(SimulationError, match=re.escape("stiffening_mm: expected a length > 0")):
        Support(170.0, [0.0, 0.0], np.eye(2), 0.0)
    model = two_supports()
    with pytest.raises(
        SimulationError,
        match=re.escape(
            "wrist_mm: sample 1 has the wrist at y = 180.000 mm, at or beyond support 0 "
            "(y = 170.000 mm); every support must lie in front of the wrist"
        ),
    ):
        model.equilibrium(np.array([[0.0, 0.0, 0.0], [0.0, 180.0, 0.0]]))
    with pytest.raises(SimulationError, match=re.escape("does not reach support 1")):
        model.equilibrium(np.array([[0.0, -60.0, 0.0]]))
    with pytest.raises(SimulationError, match=re.escape("t_s: expected a scalar or shape (2,)")):
        model.equilibrium(np.zeros((2, 3)), np.zeros(3))
