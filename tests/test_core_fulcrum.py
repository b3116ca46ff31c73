"""Least-squares and robust fulcrum fits: planted truth, noise tiers, invariances, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from fulcrum_analysis.core.fulcrum import (
    MAX_CONDITION,
    fit_fulcrum,
    fit_fulcrum_robust,
    line_distances_mm,
)
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

from ._lines import ar1_pivoting, lines_through, random_frame


@pytest.mark.parametrize("half_angle_deg", [5.0, 10.0, 20.0])
@pytest.mark.parametrize("seed", range(4))
def test_noiseless_lines_meet_at_the_planted_point(half_angle_deg: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rot, shift = random_frame(rng)
    fulcrum = rot @ np.array([12.0, -40.0, 250.0]) + shift
    wrist, axis = lines_through(rng, fulcrum, 300, half_angle_deg)
    fit = fit_fulcrum(wrist, axis)
    assert np.abs(fit.fulcrum_mm - fulcrum).max() < 1e-9
    assert fit.rms_mm < 1e-9
    assert fit.n == 300 and not fit.behind_wrist and not fit.weighted
    assert np.all(fit.along_axis_mm > 100)
    # the eigenvalues of sum P_i sum to 2n (trace of n rank-2 projectors), smallest along the cone
    assert fit.eigenvalues.sum() == pytest.approx(600.0)
    assert fit.eigenvalues[0] < 300 * np.sin(np.radians(half_angle_deg)) ** 2


@pytest.mark.parametrize("sigma_mm", [0.1, 0.5, 3.0])
def test_noise_tiers_errors_within_returned_covariance(sigma_mm: float) -> None:
    rng = np.random.default_rng(int(sigma_mm * 10))
    fulcrum = np.array([5.0, 30.0, -120.0])
    n = 800
    wrist, axis = lines_through(rng, fulcrum, n, 12.0, sigma_mm)
    fit = fit_fulcrum(wrist, axis)
    err = fit.fulcrum_mm - fulcrum
    maha = float(err @ np.linalg.solve(fit.cov_mm2, err))
    assert maha < stats.chi2.ppf(1 - 1e-6, 3)
    # sigma estimate: sigma^2 (2n-3) / true^2 ~ chi2(2n-3), relative sd 1/sqrt(2(2n-3)) ~ 1.8%
    assert fit.sigma_mm == pytest.approx(sigma_mm, rel=6 / np.sqrt(2 * (2 * n - 3)))
    # residual distances are Rayleigh(sigma): rms = sigma sqrt(2)
    assert fit.rms_mm == pytest.approx(sigma_mm * np.sqrt(2), rel=0.1)
    # the worst-determined direction is the mean probe direction (the cone axis)
    mean_dir = axis.mean(axis=0) / np.linalg.norm(axis.mean(axis=0))
    assert abs(fit.eigenvectors[:, 0] @ mean_dir) > 0.99


def test_serial_covariance_covers_the_truth_under_ar1_noise_and_is_iid_otherwise() -> None:
    """Whole-session fit of a pivoting probe with AR(1) wrist noise (rho 0.95) about the origin.

    ``cov_mm2`` (independent noise, docs/models/fulcrum.md) misses the truth nearly always;
    ``cov_serial_mm2`` covers it at the nominal rate. With independent noise both agree with
    each other and with the nominal rate.
    """
    limit = stats.chi2.ppf(0.95, 3)
    n_trials, n = 200, 3000
    lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n_trials, 0.05)
    for rho in (0.95, 0.0):
        miss_iid = miss_serial = 0
        ratio = []
        for seed in range(n_trials):
            _, wrist, axis = ar1_pivoting(np.random.default_rng(500 + seed), n, rho, 0.5)
            fit = fit_fulcrum(wrist, axis)
            err = fit.fulcrum_mm
            miss_iid += float(err @ np.linalg.solve(fit.cov_mm2, err)) > limit
            miss_serial += float(err @ np.linalg.solve(fit.cov_serial_mm2, err)) > limit
            ratio.append(float(np.trace(fit.cov_serial_mm2) / np.trace(fit.cov_mm2)))
            assert fit.n_effective == pytest.approx(
                n * (1 - fit.lag1_autocorrelation) / (1 + fit.lag1_autocorrelation)
            )
        assert lo <= miss_serial <= hi, (rho, miss_serial, lo, hi)
        if rho > 0:
            assert miss_iid > hi
            assert np.median(ratio) == pytest.approx((1 + rho) / (1 - rho), rel=0.15)
        else:
            assert lo <= miss_iid <= hi
            # rho-hat ~ N(0, 1 / (2n)) clipped at 0: the mean inflation exceeds 1 by ~0.01
            assert 1.0 <= np.mean(ratio) <= 1.0 + 4.0 / np.sqrt(2 * n) / np.sqrt(2 * np.pi)


def test_serial_autocorrelation_is_that_of_the_residual_vectors_in_sample_order() -> None:
    _, wrist, axis = ar1_pivoting(np.random.default_rng(3), 2000, 0.8, 0.5)
    fit = fit_fulcrum(wrist, axis)
    r = fit.fulcrum_mm - wrist
    perp = r - axis * np.einsum("ij,ij->i", axis, r)[:, None]
    rho = np.einsum("ij,ij->", perp[:-1], perp[1:]) / np.einsum("ij,ij->", perp, perp)
    assert fit.lag1_autocorrelation == pytest.approx(rho, abs=1e-12)
    assert 0.7 < rho < 0.9
    np.testing.assert_allclose(
        fit.cov_serial_mm2,
        fit.cov_mm2 * (2 * 2000 - 3) / (2 * fit.n_effective - 3),
        rtol=1e-12,
    )
    assert np.all(fit.sd_serial_mm > fit.sd_mm)
    # shuffling the samples destroys the serial correlation (the iid fit does not change)
    perm = np.random.default_rng(4).permutation(2000)
    shuffled = fit_fulcrum(wrist[perm], axis[perm])
    assert shuffled.lag1_autocorrelation < 0.1
    np.testing.assert_allclose(shuffled.cov_mm2, fit.cov_mm2, rtol=1e-9)


@pytest.mark.parametrize(("level", "n_seeds"), [(0.99, 600), (0.90, 400)])
def test_confidence_ellipsoid_coverage_rate(level: float, n_seeds: int) -> None:
    limit = stats.chi2.ppf(level, 3)
    fulcrum = np.array([0.0, 0.0, 100.0])
    misses = 0
    for seed in range(n_seeds):
        rng = np.random.default_rng(10_000 + seed)
        wrist, axis = lines_through(rng, fulcrum, 60, 8.0, 0.5)
        fit = fit_fulcrum(wrist, axis)
        err = fit.fulcrum_mm - fulcrum
        misses += float(err @ np.linalg.solve(fit.cov_mm2, err)) > limit
    # misses ~ Binomial(n_seeds, 1 - level); accept the central 99.98% of that distribution
    lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n_seeds, 1 - level)
    assert lo <= misses <= hi, (misses, lo, hi)


def test_rotating_and_translating_the_frame_moves_the_fit_with_it() -> None:
    rng = np.random.default_rng(7)
    wrist, axis = lines_through(rng, np.array([1.0, 2.0, 3.0]), 400, 10.0, 1.0)
    base = fit_fulcrum(wrist, axis)
    rot, shift = random_frame(rng)
    moved = fit_fulcrum(wrist @ rot.T + shift, axis @ rot.T)
    np.testing.assert_allclose(moved.fulcrum_mm, rot @ base.fulcrum_mm + shift, atol=1e-9)
    np.testing.assert_allclose(moved.cov_mm2, rot @ base.cov_mm2 @ rot.T, atol=1e-12)
    np.testing.assert_allclose(moved.distances_mm, base.distances_mm, atol=1e-9)
    np.testing.assert_allclose(moved.eigenvalues, base.eigenvalues, rtol=1e-12)


def test_permuting_the_samples_changes_nothing() -> None:
    rng = np.random.default_rng(8)
    wrist, axis = lines_through(rng, np.array([-50.0, 2.0, 3.0]), 500, 15.0, 0.5)
    base = fit_fulcrum(wrist, axis)
    perm = rng.permutation(500)
    other = fit_fulcrum(wrist[perm], axis[perm])
    np.testing.assert_allclose(other.fulcrum_mm, base.fulcrum_mm, atol=1e-10)
    np.testing.assert_allclose(other.cov_mm2, base.cov_mm2, rtol=1e-9)
    np.testing.assert_allclose(other.distances_mm, base.distances_mm[perm], atol=1e-10)


def test_far_from_origin_loses_no_digits() -> None:
    rng = np.random.default_rng(9)
    fulcrum = np.array([1e6, -2e6, 5e5])  # a kilometre away: cancellation would show
    wrist, axis = lines_through(rng, fulcrum, 20_000, 6.0)
    assert np.abs(fit_fulcrum(wrist, axis).fulcrum_mm - fulcrum).max() < 1e-6


def test_weights_equal_repeated_lines_and_zero_weight_ignores_a_line() -> None:
    rng = np.random.default_rng(10)
    wrist, axis = lines_through(rng, np.zeros(3), 50, 10.0, 1.0)
    w = rng.integers(1, 4, size=50).astype(float)
    weighted = fit_fulcrum(wrist, axis, weights=w)
    repeated = fit_fulcrum(
        np.repeat(wrist, w.astype(int), axis=0), np.repeat(axis, w.astype(int), axis=0)
    )
    np.testing.assert_allclose(weighted.fulcrum_mm, repeated.fulcrum_mm, atol=1e-10)
    assert weighted.weighted
    w0 = np.ones(50)
    w0[3] = 0.0
    wrist_bad = wrist.copy()
    wrist_bad[3] += 500.0
    np.testing.assert_allclose(
        fit_fulcrum(wrist_bad, axis, weights=w0).fulcrum_mm,
        fit_fulcrum(np.delete(wrist, 3, 0), np.delete(axis, 3, 0)).fulcrum_mm,
        atol=1e-10,
    )


def test_non_unit_axes_are_normalised() -> None:
    rng = np.random.default_rng(11)
    wrist, axis = lines_through(rng, np.ones(3), 30, 10.0, 0.2)
    scaled = axis * rng.uniform(0.1, 10, size=(30, 1))
    np.testing.assert_allclose(
        fit_fulcrum(wrist, scaled).fulcrum_mm, fit_fulcrum(wrist, axis).fulcrum_mm, atol=1e-10
    )


def test_fulcrum_behind_the_wrist_is_flagged() -> None:
    rng = np.random.default_rng(12)
    wrist, axis = lines_through(rng, np.zeros(3), 40, 10.0)
    fit = fit_fulcrum(wrist, -axis)  # axes pointing away from the fulcrum
    assert fit.behind_wrist and fit.n_behind_wrist == 40


def test_line_distances() -> None:
    wrist = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    axis = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(
        line_distances_mm([3.0, 4.0, 9.0], wrist, axis), [5.0, np.hypot(3.0, 8.0)]
    )


# -- degenerate and bad input -------------------------------------------------------------------


def test_parallel_axes_raise_with_the_eigenvalues_in_the_message() -> None:
    rng = np.random.default_rng(13)
    wrist = rng.normal(size=(100, 3)) * 10
    axis = np.tile([0.0, 0.6, 0.8], (100, 1))
    with pytest.raises(IllConditionedError) as info:
        fit_fulcrum(wrist, axis)
    msg = str(info.value)
    assert msg.startswith("fulcrum fit is ill-conditioned: eigenvalues of sum P_i are (")
    assert f"exceeds {MAX_CONDITION:.3g}" in msg and "for 100 lines" in msg
    assert "\n" not in msg


def test_nearly_parallel_axes_respect_the_threshold() -> None:
    rng = np.random.default_rng(14)
    wrist, axis = lines_through(rng, np.zeros(3), 200, 0.5)
    cond = fit_fulcrum(wrist, axis).condition_number
    assert 1e3 < cond < 1e6
    with pytest.raises(IllConditionedError, match="condition number"):
        fit_fulcrum(wrist, axis, max_condition=cond / 2)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_lines(n: int) -> None:
    rng = np.random.default_rng(15)
    wrist, axis = lines_through(rng, np.zeros(3), 5, 10.0)
    with pytest.raises(IllConditionedError) as info:
        fit_fulcrum(wrist[:n], axis[:n])
    assert str(info.value) == (
        f"fulcrum fit needs at least 3 probe axes (lines), got {n}: record more poses"
    )


def test_nan_input_names_the_parameter_and_row() -> None:
    rng = np.random.default_rng(16)
    wrist, axis = lines_through(rng, np.zeros(3), 10, 10.0)
    wrist[4, 1] = np.nan
    with pytest.raises(InvalidInputError) as info:
        fit_fulcrum(wrist, axis)
    assert str(info.value) == (
        "wrist_mm is not finite (NaN or Inf) at row 4 of 10 (1 such rows): "
        "drop or repair those samples first"
    )
    axis[2] = np.inf
    with pytest.raises(InvalidInputError, match=r"^axis is not finite .* at row 2 of 10"):
        fit_fulcrum(np.zeros((10, 3)), axis)


def test_bad_shapes_zero_axes_and_negative_weights() -> None:
    with pytest.raises(
        InvalidInputError, match=r"^wrist_mm has shape \(4, 2\), expected \(n, 3\)$"
    ):
        fit_fulcrum(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(InvalidInputError, match=r"^axis has shape \(3, 3\), expected \(4, 3\)$"):
        fit_fulcrum(np.zeros((4, 3)), np.ones((3, 3)))
    axis = np.eye(3)[[0, 1, 2, 0]]
    axis[1] = 0.0
    with pytest.raises(InvalidInputError, match="zero-length direction at row 1"):
        fit_fulcrum(np.zeros((4, 3)), axis)
    with pytest.raises(InvalidInputError, match=r"weights must be >= 0, found -1 at row 2"):
        fit_fulcrum(np.zeros((4, 3)), np.eye(3)[[0, 1, 2, 0]], weights=[1, 1, -1, 1])


# -- robust fit ---------------------------------------------------------------------------------


def _with_outliers(seed: int, fraction: float, sigma_mm: float = 0.5, n: int = 1000):
    rng = np.random.default_rng(seed)
    fulcrum = np.array([20.0, -10.0, 400.0])
    wrist, axis = lines_through(rng, fulcrum, n, 10.0, sigma_mm)
    bad = rng.permutation(n)[: round(fraction * n)]
    # a wrong pose: the wrist moved 30-100 mm and the axis turned up to ~25 degrees
    shift = rng.normal(size=(bad.size, 3))
    shift *= (rng.uniform(30, 100, size=bad.size) / np.linalg.norm(shift, axis=1))[:, None]
    out_wrist, out_axis = wrist.copy(), axis.copy()
    out_wrist[bad] += shift
    out_axis[bad] += rng.normal(scale=0.25, size=(bad.size, 3))
    out_axis[bad] /= np.linalg.norm(out_axis[bad], axis=1)[:, None]
    is_bad = np.zeros(n, dtype=bool)
    is_bad[bad] = True
    return fulcrum, (wrist, axis), (out_wrist, out_axis), is_bad


@pytest.mark.parametrize("seed", range(5))
def test_robust_fit_survives_30_percent_gross_outliers(seed: int) -> None:
    fulcrum, clean, dirty, is_bad = _with_outliers(seed, 0.30)
    clean_fit = fit_fulcrum(*clean)
    lsq = fit_fulcrum(*dirty)
    robust = fit_fulcrum_robust(*dirty, rng=seed)
    assert np.linalg.norm(robust.fulcrum_mm - clean_fit.fulcrum_mm) < 0.5
    assert np.linalg.norm(lsq.fulcrum_mm - clean_fit.fulcrum_mm) > 5.0
    # whole samples are rejected: every outlier that misses the fulcrum by more than 10 sigma
    # (a few wrong poses happen to pass near it and are harmless), and almost no good line
    misses = line_distances_mm(fulcrum, *dirty) > 5.0
    assert is_bad[misses].all() and misses.sum() > 0.9 * is_bad.sum()
    assert not robust.inliers[misses].any()
    assert robust.inliers[~is_bad].mean() > 0.97
    assert robust.n_outliers == int((~robust.inliers).sum()) >= misses.sum()
    assert robust.converged
    # the robust scale estimates the per-component noise of the good lines (0.5 mm)
    assert 0.4 < robust.scale_mm < 0.8


def test_robust_fit_is_reproducible_and_takes_a_generator() -> None:
    _, _, dirty, _ = _with_outliers(3, 0.3)
    a = fit_fulcrum_robust(*dirty, rng=42)
    b = fit_fulcrum_robust(*dirty, rng=np.random.default_rng(42))
    np.testing.assert_array_equal(a.fulcrum_mm, b.fulcrum_mm)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_robust_fit_on_clean_data_keeps_almost_everything() -> None:
    _, clean, _, _ = _with_outliers(4, 0.0)
    robust = fit_fulcrum_robust(*clean, rng=0)
    lsq = fit_fulcrum(*clean)
    assert robust.inliers.mean() > 0.99
    assert np.linalg.norm(robust.fulcrum_mm - lsq.fulcrum_mm) < 3 * lsq.sd_mm.max()


def test_robust_fit_refuses_parallel_axes() -> None:
    wrist = np.random.default_rng(1).normal(size=(50, 3))
    axis = np.tile([0.0, 0.0, 1.0], (50, 1))
    with pytest.raises(IllConditionedError, match=r"none of 256 random pairs of the 50 probe axes"):
        fit_fulcrum_robust(wrist, axis, rng=1)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 60),
    half_angle_deg=st.floats(1.0, 60.0),
    sigma_mm=st.sampled_from([0.0, 0.1, 2.0]),
    quat=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(x * x for x in q) > 0.1),
    shift=st.tuples(*[st.floats(-2000, 2000)] * 3),
)
def test_property_frame_equivariance_and_order_invariance(
    seed: int, n: int, half_angle_deg: float, sigma_mm: float, quat: tuple, shift: tuple
) -> None:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    wrist, axis = lines_through(rng, rng.uniform(-500, 500, size=3), n, half_angle_deg, sigma_mm)
    base = fit_fulcrum(wrist, axis)
    rot = Rotation.from_quat(quat).as_matrix()
    moved = fit_fulcrum(wrist @ rot.T + np.array(shift), axis @ rot.T)
    perm = rng.permutation(n)
    shuffled = fit_fulcrum(wrist[perm], axis[perm])
    # rounding of coordinates ~3000 mm, amplified by the conditioning of sum P_i
    tol = 1e-12 * 3000 * base.condition_number
    np.testing.assert_allclose(moved.fulcrum_mm, rot @ base.fulcrum_mm + shift, atol=tol)
    np.testing.assert_allclose(shuffled.fulcrum_mm, base.fulcrum_mm, atol=tol)
    np.testing.assert_allclose(moved.rms_mm, base.rms_mm, atol=tol)
