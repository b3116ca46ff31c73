"""Lever model, tip errors and the propagation of cov(A) to the tip."""

from __future__ import annotations

import numpy as np
import pytest

from fulcrum_analysis.core.accuracy import (
    error_norm_sd_mm,
    fulcrum_jacobian,
    lever_tip_mm,
    predicted_tip_cov_mm2,
    tip_errors,
)
from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

from ._lines import lines_through


def test_lever_model_is_exact_when_the_probe_passes_through_the_fulcrum() -> None:
    rng = np.random.default_rng(0)
    fulcrum = np.array([3.0, -7.0, 150.0])
    wrist, axis = lines_through(rng, fulcrum, 100, 15.0)
    tip = wrist + 280.0 * axis
    errs = tip_errors(wrist, tip, fulcrum)
    assert errs.max_norm_mm < 1e-9
    np.testing.assert_allclose(errs.length_mm, 280.0)
    np.testing.assert_allclose(errs.predicted_tip_mm, tip, atol=1e-9)
    np.testing.assert_allclose(lever_tip_mm(wrist, fulcrum, 280.0), tip, atol=1e-9)


def test_tip_error_of_a_known_configuration() -> None:
    # W at the origin, A 100 mm up z, tip at (4, 0, 300): L = |T - W| = sqrt(300^2 + 4^2), so
    # the lever model puts the tip at (0, 0, L)
    length = np.hypot(300.0, 4.0)
    errs = tip_errors([[0.0, 0.0, 0.0]], [[4.0, 0.0, 300.0]], [0.0, 0.0, 100.0])
    np.testing.assert_allclose(errs.predicted_tip_mm, [[0.0, 0.0, length]])
    np.testing.assert_allclose(errs.error_mm, [[4.0, 0.0, 300.0 - length]])
    assert errs.lever_arm_mm[0] == pytest.approx(100.0)
    # with an explicit L the prediction sits at that length
    errs = tip_errors([[0.0, 0.0, 0.0]], [[4.0, 0.0, 300.0]], [0.0, 0.0, 100.0], length_mm=250.0)
    np.testing.assert_allclose(errs.error_mm, [[4.0, 0.0, 50.0]])
    assert (
        errs.mean_norm_mm
        == errs.median_norm_mm
        == errs.max_norm_mm
        == pytest.approx(np.hypot(4, 50))
    )


def test_tip_errors_rotate_with_the_frame() -> None:
    rng = np.random.default_rng(1)
    wrist, axis = lines_through(rng, np.zeros(3), 50, 10.0, 2.0)
    tip = wrist + 300 * axis + rng.normal(size=(50, 3))
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(random_state=rng).as_matrix()
    shift = np.array([10.0, -300.0, 20.0])
    a = tip_errors(wrist, tip, [1.0, 2.0, 3.0])
    b = tip_errors(wrist @ rot.T + shift, tip @ rot.T + shift, rot @ [1.0, 2.0, 3.0] + shift)
    np.testing.assert_allclose(b.error_mm, a.error_mm @ rot.T, atol=1e-9)
    np.testing.assert_allclose(b.error_norm_mm, a.error_norm_mm, atol=1e-9)


def test_fulcrum_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    wrist = rng.normal(scale=50, size=(20, 3))
    fulcrum = np.array([10.0, 20.0, 200.0])
    length = rng.uniform(250, 350, size=20)
    jac = fulcrum_jacobian(wrist, fulcrum, length)
    h = 1e-4
    num = np.empty((20, 3, 3))
    for k in range(3):
        step = np.zeros(3)
        step[k] = h
        num[:, :, k] = (
            lever_tip_mm(wrist, fulcrum + step, length)
            - lever_tip_mm(wrist, fulcrum - step, length)
        ) / (2 * h)
    np.testing.assert_allclose(jac, num, atol=1e-8)


def test_predicted_tip_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    fulcrum = np.array([0.0, 0.0, 120.0])
    wrist, axis = lines_through(rng, fulcrum, 300, 10.0, 1.0)
    fit = fit_fulcrum(wrist, axis)
    at = wrist[:5]
    cov = predicted_tip_cov_mm2(at, fit.fulcrum_mm, 300.0, fit.cov_mm2)
    draws = rng.multivariate_normal(fit.fulcrum_mm, fit.cov_mm2, size=20_000)
    tips = np.stack([lever_tip_mm(at, a, 300.0) for a in draws])  # (draws, 5, 3)
    for i in range(5):
        emp = np.cov(tips[:, i, :].T)
        # 20,000 draws: the sample covariance is within a few percent of the linearised one
        np.testing.assert_allclose(emp, cov[i], atol=0.05 * np.abs(cov[i]).max())
    # uncertainty along the lever does not move the tip: J e = 0
    e = (fit.fulcrum_mm - at) / np.linalg.norm(fit.fulcrum_mm - at, axis=1)[:, None]
    np.testing.assert_allclose(np.einsum("nij,nj->ni", cov, e), 0.0, atol=1e-12)


def test_bad_inputs() -> None:
    with pytest.raises(IllConditionedError, match=r"coincides with the wrist at sample 1"):
        tip_errors([[0.0, 0, 0], [1.0, 2, 3]], [[0.0, 0, 5], [1.0, 2, 8]], [1.0, 2, 3])
    with pytest.raises(InvalidInputError, match=r"^tip_mm has shape \(1, 3\), expected \(2, 3\)$"):
        tip_errors(np.zeros((2, 3)), np.zeros((1, 3)), [1.0, 2, 3])
    with pytest.raises(InvalidInputError, match=r"^fulcrum_mm is not finite"):
        tip_errors(np.zeros((2, 3)), np.zeros((2, 3)), [np.nan, 2, 3])
    with pytest.raises(InvalidInputError, match=r"^length_mm must be >= 0, found -1 at row 0$"):
        lever_tip_mm(np.zeros((2, 3)), [1.0, 2, 3], [-1.0, 2.0])
    with pytest.raises(InvalidInputError, match=r"fulcrum_cov_mm2 has shape \(3,\)"):
        predicted_tip_cov_mm2(np.zeros((2, 3)), [1.0, 2, 3], 1.0, np.ones(3))


def test_tip_errors_with_a_fulcrum_per_sample_are_each_samples_own() -> None:
    """(n, 3) fulcra (the cross definition's A per core): row k is tip_errors of sample k with
    A_k alone, to the bit (one formula for one A and for many)."""
    rng = np.random.default_rng(7)
    wrist = rng.normal(0, 50, (6, 3))
    tip = wrist + rng.normal(0, 1, (6, 3)) + [0, 0, 200]
    fulcra = rng.normal(0, 5, (6, 3)) + np.array([0.0, 0.0, 100.0])
    length = rng.uniform(150, 250, 6)
    for kw in ({}, {"length_mm": length}):
        many = tip_errors(wrist, tip, fulcra, **kw)
        for k in range(6):
            one = tip_errors(wrist[k : k + 1], tip[k : k + 1], fulcra[k],
                             **{n: v[k : k + 1] for n, v in kw.items()})  # fmt: skip
            for name in ("predicted_tip_mm", "error_mm", "error_norm_mm", "length_mm"):
                assert np.array_equal(getattr(many, name)[k], getattr(one, name)[0]), name
    with pytest.raises(
        InvalidInputError, match=r"^fulcrum_mm has shape \(5, 3\), expected \(6, 3\)$"
    ):
        tip_errors(wrist, tip, fulcra[:5])
    with pytest.raises(IllConditionedError, match=r"coincides with the wrist at sample 2"):
        tip_errors(wrist, tip, np.where(np.arange(6)[:, None] == 2, wrist, fulcra))


def test_error_norm_sd_is_the_covariance_along_eps_and_the_monte_carlo_sd() -> None:
    """Fig. 7's bar: the sd of |eps| under a planted covariance of eps is the covariance
    projected on eps's direction (first order), well below sqrt(trace), the 3D rms."""
    rng = np.random.default_rng(21)
    eps = np.array([3.0, -4.0, 1.5])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    cov = q @ np.diag([0.05, 0.15, 0.30]) ** 2 @ q.T  # anisotropic, turned
    u = eps / np.linalg.norm(eps)
    sd = error_norm_sd_mm(eps, cov)
    assert sd == pytest.approx(float(np.sqrt(u @ cov @ u)), rel=1e-12)
    n = 400_000
    norms = np.linalg.norm(rng.multivariate_normal(eps, cov, size=n), axis=1)
    mc = float(norms.std(ddof=1))
    # Monte Carlo error of a sample sd, sd / sqrt(2 (n - 1)), and the second-order part of |eps|
    # (|d_perp|^2 / 2|eps|), which adds at most 2 sum(lambda^2) / (4 |eps|^2) to the variance
    lam = np.linalg.eigvalsh(cov)
    tol = 4 * sd / np.sqrt(2 * (n - 1)) + 2 * float(lam @ lam) / (4 * (eps @ eps)) / (2 * sd)
    assert abs(mc - sd) < tol
    trace_sd = float(np.sqrt(np.trace(cov)))
    assert trace_sd - mc > 20 * tol  # the old bar, sqrt(trace), is not the sd of |eps|
    # at |eps| = 0 the norm has no direction: the sqrt of the trace
    assert error_norm_sd_mm(np.zeros(3), cov) == pytest.approx(trace_sd, rel=1e-12)


def test_error_norm_statistics_are_evos_six_with_the_sample_sd() -> None:
    from fulcrum_analysis.core.accuracy import error_norm_statistics

    x = np.random.default_rng(4).gamma(2.0, 3.0, size=37)
    st = error_norm_statistics(x)
    assert list(st) == ["mean", "median", "rmse", "sd", "min", "max"]
    # rmse^2 = mean^2 + the population variance, and the sample sd is sqrt(n / (n - 1)) times it
    n = x.size
    assert st["rmse"] ** 2 == pytest.approx(st["mean"] ** 2 + st["sd"] ** 2 * (n - 1) / n)
    assert st["min"] <= st["median"] <= st["max"] and st["min"] == x.min()
    one = error_norm_statistics([2.5])
    assert one["mean"] == one["rmse"] == one["min"] == one["max"] == 2.5
    assert np.isnan(one["sd"])  # undetermined from one value, never 0
    assert all(np.isnan(v) for v in error_norm_statistics([]).values())
