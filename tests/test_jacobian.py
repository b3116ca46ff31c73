"""Estimators of the local map dT = J dW (fulcrum_analysis.core.jacobian).

Planted truth: the tip is generated from the wrist through a known J (constant, changing, or
held still), both measured with encoder noise; each estimator must find J within a tolerance
derived from that noise, follow a change, and stay put through a 30-second still period.
"""

from __future__ import annotations

import numpy as np
import pytest

from fulcrum_analysis.core.jacobian import (
    ESTIMATORS,
    STRUCTURES,
    BroydenJacobian,
    ConstantJacobian,
    ForgettingRLS,
    JacobianEstimator,
    RandomWalkKalman,
    SmoothedLeastSquares,
    jacobian_from_params,
    lever_jacobian,
    make_estimator,
    n_params,
    params_from_jacobian,
    structured,
)
from fulcrum_analysis.core.jacobian_track import replay
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

RATE_HZ = 100.0
NOISE_MM = 0.05  # per coordinate, on W and on T
LAG = 5  # the estimators' default displacement lag
#: the shortest memory of the learning estimators' defaults, in regression rows (the paper's
#: window, Broyden's 1/beta; RLS keeps 1/(1-mu) = 33, the Kalman filter more)
MEMORY_ROWS = 20

LEVER = lever_jacobian([0.0, 150.0, 0.0], [0.0, 0.0, 0.0], 250.0)  # J_xx = J_zz = -2/3

TRUE = {
    "diagonal": np.diag([-0.55, 1.0, -0.42]),
    "full": np.array([[-0.55, 0.0, 0.08], [0.0, 1.0, 0.0], [-0.05, 0.0, -0.42]]),
}

LEARNERS = [SmoothedLeastSquares, ForgettingRLS, RandomWalkKalman, BroydenJacobian]
#: Every structure, the full one slow: ``-m "not slow"`` still runs each learner (diagonal).
STRUCTURES_FULL_SLOW = [
    pytest.param(s, marks=pytest.mark.slow) if s == "full" else s for s in STRUCTURES
]


def make(cls: type, structure: str, **kw: float) -> JacobianEstimator:
    return cls(LEVER, structure=structure, **kw)  # type: ignore[no-any-return]


def exciting_wrist(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) wrist path, mm: incommensurate sines in x and z (persistently exciting), slow y."""
    t = np.arange(n) / RATE_HZ
    phase = rng.uniform(0, 2 * np.pi, 3)
    return np.column_stack(
        [
            15.0 * np.sin(2 * np.pi * 0.30 * t + phase[0]),
            3.0 * np.sin(2 * np.pi * 0.10 * t + phase[1]),
            12.0 * np.sin(2 * np.pi * 0.41 * t + phase[2]),
        ]
    )


def tips_through(wrist: np.ndarray, jacs: np.ndarray) -> np.ndarray:
    """(n, 3) tip path with dT_k = J_k dW_k (J per sample, (n, 3, 3)), from T_0 = W_0 + 250 y."""
    d_w = np.diff(wrist, axis=0)
    d_t = np.einsum("nab,nb->na", jacs[1:], d_w)
    start = wrist[0] + np.array([0.0, 250.0, 0.0])
    return np.vstack([start, start + np.cumsum(d_t, axis=0)])


def measured(a: np.ndarray, rng: np.random.Generator, noise: float = NOISE_MM) -> np.ndarray:
    return a + rng.normal(0.0, noise, a.shape)


def tolerance(jac: np.ndarray, d_w: np.ndarray) -> float:
    """Four standard errors of an entry of J for the estimators' memory, from the noise.

    One regression residual has variance ``2 s^2 (1 + J^2)`` (a displacement is a difference of
    two noisy samples, on T and, through J, on W). The rows in memory overlap by ``LAG - 1``
    samples, so they hold about ``MEMORY_ROWS / LAG`` independent ones, each with a regressor of
    mean square ``E[d_w^2]``. Errors in variables bias the slope by ``2 s^2 / E[d_w^2]`` of J.
    """
    j2 = float(np.max(np.abs(jac[[0, 2]][:, [0, 2]]))) ** 2
    resid = np.sqrt(2 * NOISE_MM**2 * (1 + j2))
    ms = float(np.mean(d_w**2))
    se = resid / np.sqrt(ms * MEMORY_ROWS / LAG)
    bias = np.sqrt(j2) * 2 * NOISE_MM**2 / ms
    return 4 * se + bias


def lagged(wrist: np.ndarray) -> np.ndarray:
    return (wrist[LAG:] - wrist[:-LAG])[:, [0, 2]]


# -- parametrisation and the lever model ---------------------------------------------------------


@pytest.mark.parametrize("structure", STRUCTURES)
def test_params_round_trip_and_structure(structure: str) -> None:
    p = n_params(structure)  # type: ignore[arg-type]
    theta = np.arange(1.0, p + 1.0)
    jac = jacobian_from_params(theta, structure)  # type: ignore[arg-type]
    np.testing.assert_array_equal(jac[1], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(jac[:, 1], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(params_from_jacobian(jac, structure), theta)  # type: ignore[arg-type]
    dense = np.arange(9.0).reshape(3, 3)
    proj = structured(dense, structure)  # type: ignore[arg-type]
    assert proj[0, 0] == 0.0 and proj[2, 2] == 8.0 and proj[1, 1] == 1.0
    assert (proj[0, 2], proj[2, 0]) == ((2.0, 6.0) if structure == "full" else (0.0, 0.0))


def test_lever_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    fulcrum = np.array([4.0, 160.0, -3.0])
    length = 250.0

    def tip(w: np.ndarray) -> np.ndarray:
        r = fulcrum - w
        return w + length * r / np.linalg.norm(r)

    for _ in range(5):
        w = rng.normal(0.0, 10.0, 3)
        jac = lever_jacobian(fulcrum, w, length)
        h = 1e-5
        fd = np.column_stack([(tip(w + h * e) - tip(w - h * e)) / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(jac, fd, atol=1e-7)


def test_lever_jacobian_on_axis_is_the_lever_ratio() -> None:
    jac = lever_jacobian([0.0, 150.0, 0.0], [0.0, 0.0, 0.0], 250.0)
    np.testing.assert_allclose(jac, np.diag([1 - 250 / 150, 1.0, 1 - 250 / 150]), atol=1e-15)


def test_constant_from_lever_is_structured_and_never_moves() -> None:
    est = ConstantJacobian.from_lever([5.0, 150.0, 4.0], [0.0, 0.0, 0.0], 250.0, structure="full")
    before = est.estimate.copy()
    np.testing.assert_array_equal(before[1], [0.0, 1.0, 0.0])
    assert before[0, 2] != 0.0  # the tilted lever couples x and z, which "full" keeps
    rng = np.random.default_rng(2)
    w = exciting_wrist(500, rng)
    track = replay(est, w, w * 2.0)
    np.testing.assert_array_equal(track.estimate[-1], before)
    assert not track.updated.any() and track.covariance is None
    diag = ConstantJacobian.from_lever([5.0, 150.0, 4.0], [0.0, 0.0, 0.0], 250.0)
    assert diag.estimate[0, 2] == 0.0 and diag.estimate[2, 0] == 0.0


# -- recovery of a constant J -----------------------------------------------------------------


@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("cls", LEARNERS)
def test_recovers_constant_j_exactly_without_noise(cls: type, structure: str) -> None:
    rng = np.random.default_rng(3)
    w = exciting_wrist(2000, rng)
    true = TRUE[structure]
    t = tips_through(w, np.broadcast_to(true, (w.shape[0], 3, 3)))
    track = replay(make(cls, structure), w, t)
    np.testing.assert_allclose(track.estimate[-1], true, atol=1e-6)
    assert track.updated.mean() > 0.9


@pytest.mark.parametrize("structure", STRUCTURES_FULL_SLOW)
@pytest.mark.parametrize("cls", LEARNERS)
def test_recovers_constant_j_within_noise_tolerance(cls: type, structure: str) -> None:
    rng = np.random.default_rng(4)
    w = exciting_wrist(3000, rng)
    true = TRUE[structure]
    t = tips_through(w, np.broadcast_to(true, (w.shape[0], 3, 3)))
    track = replay(make(cls, structure), measured(w, rng), measured(t, rng))
    tol = tolerance(true, lagged(w))
    assert tol < 0.25  # the test means something: the lever start is 0.12-0.25 away
    err = np.abs(track.estimate[-300:] - true).max()
    assert err < tol, f"{cls.__name__}/{structure}: max error {err:.4f} > tolerance {tol:.4f}"


def test_diagonal_ignores_the_other_axis_while_one_moves() -> None:
    """Motion along x only: J_xx is learnt, J_zz keeps its initial value (no fitting of noise)."""
    rng = np.random.default_rng(5)
    n = 2000
    w = np.zeros((n, 3))
    w[:, 0] = 15.0 * np.sin(2 * np.pi * 0.3 * np.arange(n) / RATE_HZ)
    true = TRUE["diagonal"]
    t = tips_through(w, np.broadcast_to(true, (n, 3, 3)))
    for cls in LEARNERS:
        track = replay(make(cls, "diagonal"), measured(w, rng), measured(t, rng))
        assert abs(track.estimate[-1, 0, 0] - true[0, 0]) < tolerance(true, lagged(w))
        assert track.estimate[-1, 2, 2] == pytest.approx(LEVER[2, 2], abs=1e-12), cls.__name__


def exciting_then_along_x(
    rng: np.random.Generator, structure: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """10 s of motion exciting x and z, then 60 s along x only (z still: d_z is pure noise)."""
    first = exciting_wrist(1000, rng)
    t = np.arange(6000) / RATE_HZ
    along_x = first[-1] + np.column_stack([15.0 * np.sin(2 * np.pi * 0.3 * t), 0 * t, 0 * t])
    w = np.vstack([first, along_x])
    tip = tips_through(w, np.broadcast_to(TRUE[structure], (w.shape[0], 3, 3)))
    return measured(w, rng), measured(tip, rng), first, 1000 + LAG


#: the z column of J (J_xz, J_zz) as (row, column) entries and as indices of the parameters
Z_COLUMN = {"diagonal": ([(2, 2)], [1]), "full": ([(0, 2), (2, 2)], [1, 3])}


@pytest.mark.parametrize("structure", STRUCTURES_FULL_SLOW)
@pytest.mark.parametrize("cls", LEARNERS)
def test_motion_along_x_only_does_not_learn_the_z_column_from_noise(
    cls: type, structure: str
) -> None:
    """The directional dead-zone: while only x moves, d_z is encoder noise; the z column keeps
    what the exciting motion taught (no errors-in-variables pull of J_zz toward zero) and RLS
    forgets none of its information about it. The x column goes on learning."""
    rng = np.random.default_rng(11)
    w, t, first, k_x = exciting_then_along_x(rng, structure)
    true = TRUE[structure]
    track = replay(make(cls, structure), w, t)
    entries, idx = Z_COLUMN[structure]
    tol = tolerance(true, lagged(first))
    for r, c in entries:
        err = np.abs(track.estimate[k_x:, r, c] - true[r, c]).max()
        assert err < tol, f"{cls.__name__}/{structure}: J[{r},{c}] off by {err:.4f} > {tol:.4f}"
        # not updated at all once the exciting rows have left the paper's window (1 s)
        held = track.estimate[k_x + 100 :, r, c]
        assert np.abs(held - held[0]).max() < 1e-9, f"{cls.__name__}/{structure}: J[{r},{c}]"
    assert np.abs(track.estimate[-300:, 0, 0] - true[0, 0]).max() < tol
    if cls is ForgettingRLS:
        assert track.covariance is not None
        before = track.covariance[k_x][np.ix_(idx, idx)]
        after = track.covariance[-1][np.ix_(idx, idx)]
        assert np.linalg.eigvalsh(before - after).min() > -1e-12 * np.abs(before).max()
        np.testing.assert_allclose(after, before, rtol=1e-9)


@pytest.mark.parametrize("cls", LEARNERS)
def test_directional_dead_zone_moves_the_known_part_to_the_left(cls: type) -> None:
    """A real sub-dead-zone z motion (0.3 mm per pair, every pair): the z column is not learnt
    from it, but its known part J_hat[:, z] d_z is taken out of the tip displacement, so the x
    column converges to the truth exactly (dropping the term instead would bias J_xx and J_zx
    by J_xz d_z / d_x and J_zz d_z / d_x)."""
    true = TRUE["full"]
    initial = true.copy()
    initial[0, 0], initial[2, 0] = LEVER[0, 0], 0.1  # x column wrong, z column right
    est = cls(initial, structure="full")
    cov0 = None if est.covariance is None else est.covariance.copy()
    for k in range(3000):
        d_w = np.array([(2.5 + 1.5 * np.sin(0.37 * k)) * (-1.0) ** k, 0.0, 0.3])
        est.update_pair(d_w, true @ d_w)
        assert est.last_updated
    np.testing.assert_allclose(est.estimate, true, atol=1e-6)
    np.testing.assert_array_equal(est.estimate[:, 2], initial[:, 2])
    if cls is ForgettingRLS:
        assert cov0 is not None and est.covariance is not None
        np.testing.assert_allclose(est.covariance[np.ix_([1, 3], [1, 3])], cov0[1::2, 1::2])
    # neither component above the dead-zone (though |d_w| is): not a regression row at all
    before = est.estimate.copy()
    est.update_pair(np.array([0.3, 5.0, 0.3]), np.array([1.0, 5.0, 1.0]))
    assert not est.last_updated
    np.testing.assert_array_equal(est.estimate, before)


# -- tracking a J that changes -----------------------------------------------------------------


@pytest.mark.parametrize("structure", STRUCTURES_FULL_SLOW)
@pytest.mark.parametrize("cls", LEARNERS)
def test_tracks_a_change_of_j(cls: type, structure: str) -> None:
    rng = np.random.default_rng(6)
    n = 4000  # 40 s: J_a for 15 s, then a 5 s ramp to J_b
    w = exciting_wrist(n, rng)
    j_a = TRUE[structure]
    j_b = j_a.copy()
    j_b[0, 0], j_b[2, 2] = -0.35, -0.60
    s = np.clip((np.arange(n) / RATE_HZ - 15.0) / 5.0, 0.0, 1.0)[:, None, None]
    jacs = (1 - s) * j_a + s * j_b
    t = tips_through(w, jacs)
    track = replay(make(cls, structure), measured(w, rng), measured(t, rng))
    tol = tolerance(j_b, lagged(w))
    k_a = int(15.0 * RATE_HZ)
    assert np.abs(track.estimate[k_a - 100 : k_a] - j_a).max() < tolerance(j_a, lagged(w))
    err = np.abs(track.estimate[-500:] - j_b).max()  # from 15 s after the ramp's end
    assert err < tol, f"{cls.__name__}/{structure}: {err:.4f} > {tol:.4f} after the change"


# -- a 30-second still period -------------------------------------------------------------------


def still_then(rng: np.random.Generator, structure: str) -> tuple[np.ndarray, np.ndarray, int]:
    """10 s of exciting motion, then 30 s standing still (only encoder noise)."""
    moving = exciting_wrist(1000, rng)
    w = np.vstack([moving, np.repeat(moving[-1:], 3000, axis=0)])
    true = TRUE[structure]
    t = tips_through(w, np.broadcast_to(true, (w.shape[0], 3, 3)))
    return measured(w, rng), measured(t, rng), 1000 + LAG


@pytest.mark.parametrize("structure", STRUCTURES_FULL_SLOW)
@pytest.mark.parametrize("cls", LEARNERS)
def test_bounded_through_a_still_period(cls: type, structure: str) -> None:
    rng = np.random.default_rng(7)
    w, t, k_still = still_then(rng, structure)
    est = make(cls, structure)
    track = replay(est, w, t)
    before = track.estimate[k_still]
    # the estimate does not move while nothing moves
    assert np.abs(track.estimate[k_still:] - before).max() < 1e-12
    assert not track.updated[k_still + LAG :].any()
    if track.covariance is not None:
        cov_before = track.covariance[k_still]
        cov_after = track.covariance[-1]
        assert np.isfinite(track.covariance).all()
        # no wind-up: RLS keeps its covariance; the Kalman filter's grows, up to its prior cap
        prior = np.eye(cov_after.shape[0]) * 0.3**2
        assert np.linalg.eigvalsh(prior - cov_after).min() > -1e-12
        if cls is ForgettingRLS:
            np.testing.assert_allclose(cov_after, cov_before, rtol=1e-12, atol=1e-15)
        assert np.linalg.eigvalsh(cov_after).min() > 0


@pytest.mark.slow
def test_without_the_dead_zone_noise_corrupts_the_estimate() -> None:
    """The still-period test can fail: with no dead-zone the estimators learn from noise."""
    rng = np.random.default_rng(8)
    w, t, k_still = still_then(rng, "diagonal")
    for cls in (SmoothedLeastSquares, ForgettingRLS, BroydenJacobian):
        track = replay(make(cls, "diagonal", dead_zone_mm=0.0), w, t)
        drift = np.abs(track.estimate[-1] - track.estimate[k_still]).max()
        assert drift > 0.1, f"{cls.__name__} drifted only {drift:.3f}"


# -- interface and bad input ---------------------------------------------------------------------


@pytest.mark.parametrize("cls", [ConstantJacobian, *LEARNERS])
def test_every_estimator_follows_the_protocol_and_resets(cls: type) -> None:
    est = make(cls, "full")
    assert isinstance(est, JacobianEstimator)
    rng = np.random.default_rng(9)
    w = exciting_wrist(300, rng)
    cov0 = est.covariance
    replay(est, w, w @ TRUE["full"].T, reset=False)
    est.reset()
    np.testing.assert_array_equal(est.estimate, structured(LEVER, "full"))
    if cov0 is not None:
        np.testing.assert_allclose(est.covariance, cov0)  # type: ignore[arg-type]


@pytest.mark.slow
def test_replay_reports_progress_and_shapes() -> None:
    rng = np.random.default_rng(10)
    w = exciting_wrist(12000, rng)
    calls: list[tuple[int, int]] = []
    track = replay(ForgettingRLS(LEVER), w, w, progress=lambda d, n: calls.append((d, n)))
    assert calls == [(5000, 12000), (10000, 12000), (12000, 12000)]
    assert track.estimate.shape == (12000, 3, 3)
    assert track.covariance is not None and track.covariance.shape == (12000, 2, 2)
    assert track.params.shape == (12000, 2) and track.name == "rls"


def test_bad_input_messages() -> None:
    with pytest.raises(
        InvalidInputError,
        match=r"^structure: expected one of 'diagonal', 'full', got 'dense'$",
    ):
        SmoothedLeastSquares(LEVER, structure="dense")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"^gain: expected a number > 0 and <= 1, got 0$"):
        SmoothedLeastSquares(LEVER, gain=0)
    with pytest.raises(
        InvalidInputError, match=r"^forgetting: expected a number > 0 and <= 1, got 1.5$"
    ):
        ForgettingRLS(LEVER, forgetting=1.5)
    with pytest.raises(
        InvalidInputError,
        match=r"^lag: expected an integer >= 1, got 0$",
    ):
        BroydenJacobian(LEVER, lag=0)
    with pytest.raises(InvalidInputError, match=r"initial has shape \(2, 2\), expected \(3, 3\)"):
        RandomWalkKalman(np.eye(2))
    est = ForgettingRLS(LEVER)
    with pytest.raises(InvalidInputError, match=r"wrist_mm has shape \(2,\), expected \(3,\)"):
        est.update([1.0, 2.0], [0.0, 0.0, 0.0])
    with pytest.raises(InvalidInputError, match=r"tip_mm is not finite"):
        est.update([1.0, 2.0, 3.0], [0.0, np.nan, 0.0])
    w = np.zeros((10, 3))
    with pytest.raises(InvalidInputError, match=r"tip_mm has shape \(9, 3\), expected \(10, 3\)"):
        replay(est, w, w[:9])
    bad = w.copy()
    bad[4, 1] = np.inf
    with pytest.raises(
        InvalidInputError,
        match=r"wrist_mm is not finite "
        r"\(NaN or Inf\) at row 4 of 10",
    ):
        replay(est, bad, w)
    with pytest.raises(IllConditionedError, match=r"fulcrum coincides with the wrist centre"):
        lever_jacobian([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], 250.0)
    with pytest.raises(
        InvalidInputError,
        match=r"^probe_length_mm: expected a number > 0, got -1.0$",
    ):
        lever_jacobian([0.0, 150.0, 0.0], [0.0, 0.0, 0.0], -1.0)


def test_the_registry_builds_each_estimator_with_its_class_settings() -> None:
    assert list(ESTIMATORS) == ["constant", "eq3", "rls", "kalman", "broyden"]
    for name, cls in ESTIMATORS.items():
        est = make_estimator(name, LEVER, structure="full")
        assert type(est) is cls and est.name == name and est.structure == "full"
        np.testing.assert_array_equal(
            est.estimate, LEVER if name == "constant" else structured(LEVER, "full")
        )
    eq3, rls, broyden = (make_estimator(n, LEVER) for n in ("eq3", "rls", "broyden"))
    assert (eq3.gain, eq3.window, rls.forgetting, broyden.damping) == (0.05, 20, 0.97, 0.05)
    with pytest.raises(InvalidInputError) as err:
        make_estimator("newton", LEVER)
    assert str(err.value) == (
        "estimator: expected one of 'constant', 'eq3', 'rls', 'kalman', 'broyden', got 'newton'"
    )
    with pytest.raises(InvalidInputError) as err:
        make_estimator("paper", LEVER)
    assert str(err.value) == (
        "estimator: the estimator 'paper' is now 'eq3' (the toolkit's estimator of Eq. 3; "
        "'paper' names the paper's published numbers only)"
    )
