"""Moving fulcrum: O(n) running sums equal refitting each window; it follows a planted drift."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.core.moving import track_fulcrum, track_fulcrum_forgetting
from fulcrum_analysis.errors import InvalidInputError

from ._lines import ar1_pivoting, cone_axes

RATE_HZ = 200.0


def drifting(seed: int, n: int, sigma_mm: float, radius_mm: float = 12.0):
    """Lines through a fulcrum that goes once round a circle (plus a slow rise) during the run.

    Returns t_s (n,), wrist (n, 3), axis (n, 3), true fulcrum (n, 3), all far from the origin.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ + 1000.0  # a late start: times far from 0
    phase = 2 * np.pi * (t - t[0]) / (t[-1] - t[0])
    centre = np.array([400.0, -250.0, 900.0])
    truth = centre + np.stack(
        [radius_mm * np.cos(phase), radius_mm * np.sin(phase), 5.0 * phase / (2 * np.pi)], axis=1
    )
    axis = cone_axes(rng, n, 15.0, mean_dir=np.array([0.0, 1.0, 0.2]))
    depth = rng.uniform(150, 300, size=n)
    wrist = truth - axis * depth[:, None] + sigma_mm * rng.normal(size=(n, 3))
    return t, wrist, axis, truth


@pytest.mark.parametrize(
    ("kw", "step"),
    [
        ({"window_n": 500}, 1),
        ({"window_n": 2000}, 13),
        ({"window_s": 3.3}, 1),
        ({"window_s": 1.0}, 7),
    ],
)
def test_running_sums_equal_refitting_every_window(kw: dict, step: int) -> None:
    t, wrist, axis, _ = drifting(1, 40_000, 0.5)
    traj = track_fulcrum(t, wrist, axis, step=step, **kw)
    assert traj.valid.all()
    rng = np.random.default_rng(0)
    picks = np.unique(np.r_[0, traj.m - 1, rng.integers(0, traj.m, size=150)])
    worst = worst_cov = 0.0
    for k in picks:
        end = int(traj.end_index[k])
        if "window_n" in kw:
            start = end - kw["window_n"] + 1
        else:
            start = int(np.flatnonzero(t > t[end] - kw["window_s"])[0])
        assert traj.n_lines[k] == end - start + 1
        ref = fit_fulcrum(wrist[start : end + 1], axis[start : end + 1])
        worst = max(worst, float(np.abs(ref.fulcrum_mm - traj.fulcrum_mm[k]).max()))
        worst_cov = max(worst_cov, float(np.abs(ref.cov_mm2 - traj.cov_mm2[k]).max()))
        assert traj.sigma_mm[k] == pytest.approx(ref.sigma_mm, rel=1e-6)
        assert traj.lag1_autocorrelation[k] == pytest.approx(ref.lag1_autocorrelation, abs=1e-9)
        assert traj.n_effective[k] == pytest.approx(ref.n_effective, rel=1e-6)
        np.testing.assert_allclose(traj.cov_serial_mm2[k], ref.cov_serial_mm2, rtol=1e-6)
        assert traj.condition_number[k] == pytest.approx(ref.condition_number, rel=1e-6)
        assert traj.t_mid_s[k] == pytest.approx(t[start : end + 1].mean(), abs=1e-9)
    assert worst < 1e-6
    assert worst_cov < 1e-9
    # windows are complete and in order, every step-th sample
    assert np.all(np.diff(traj.end_index) == step)
    np.testing.assert_array_equal(traj.t_s, t[traj.end_index])


def test_tracker_follows_a_planted_drifting_fulcrum_within_the_noise() -> None:
    sigma = 0.5
    t, wrist, axis, truth = drifting(2, 60_000, sigma)  # 300 s, 12 mm circle + 5 mm rise
    traj = track_fulcrum(t, wrist, axis, window_s=2.0, step=50)
    assert traj.valid.all()
    # what each window should find without noise: the fit of its noiseless lines
    depth = np.einsum("ij,ij->i", truth - wrist, axis)  # wrist position along each line
    noiseless = truth - axis * depth[:, None]
    maha = []
    err_to_path = []
    for k in range(0, traj.m, 7):
        end = int(traj.end_index[k])
        sl = slice(end - traj.n_lines[k] + 1, end + 1)
        target = fit_fulcrum(noiseless[sl], axis[sl]).fulcrum_mm
        err = traj.fulcrum_mm[k] - target
        maha.append(float(err @ np.linalg.solve(traj.cov_mm2[k], err)))
        mid = int(np.searchsorted(t, traj.t_mid_s[k]))
        err_to_path.append(float(np.linalg.norm(traj.fulcrum_mm[k] - truth[mid])))
    maha = np.array(maha)
    # noise bound: the tracked fulcrum sits inside its own 99% ellipsoid about the truth of the
    # window at (about) the nominal rate; windows 7 x 50 samples apart barely overlap
    miss = float(np.mean(maha > stats.chi2.ppf(0.99, 3)))
    assert miss < 0.03
    # and follows the path itself: noise sd of a window is ~ sigma / sqrt(n sin^2) ~ 0.3 mm
    sd_max = float(np.sqrt(np.nanmax(traj.cov_mm2[:, [0, 1, 2], [0, 1, 2]])))
    assert np.max(err_to_path) < 5 * sd_max + 0.2
    # path length of the planted fulcrum: a 12 mm circle with a 5 mm rise: ~75.6 mm
    true_len = float(np.linalg.norm(np.diff(truth, axis=0), axis=1).sum())
    assert traj.travel_mm == pytest.approx(true_len, rel=0.1)
    assert traj.span_mm == pytest.approx(np.hypot(24.0, 2.5), abs=1.5)
    # split about the session's mean axis: the same motion seen sideways and along the probe
    m = traj.mean_axis
    assert np.linalg.norm(m) == pytest.approx(1.0)
    assert float(m @ (axis.mean(axis=0) / np.linalg.norm(axis.mean(axis=0)))) == pytest.approx(1.0)
    along = truth @ m
    lateral = truth - np.outer(along, m)
    true_lat_len = float(np.linalg.norm(np.diff(lateral, axis=0), axis=1).sum())
    sub = lateral[::200]
    true_lat_span = float(np.sqrt(((sub[:, None] - sub[None]) ** 2).sum(-1).max()))
    assert traj.lateral_travel_mm == pytest.approx(true_lat_len, rel=0.1)
    assert traj.lateral_span_mm == pytest.approx(true_lat_span, abs=1.5)
    assert traj.axial_span_mm == pytest.approx(float(along.max() - along.min()), abs=1.5)
    assert traj.lateral_span_mm <= traj.span_mm + 1e-9


def test_lag1_running_sums_equal_the_direct_residual_autocorrelation() -> None:
    # correlated residuals, so that rho is far from the clip at 0 in every window
    t, wrist, axis = ar1_pivoting(np.random.default_rng(11), 6000, 0.9, 0.5)
    wrist = wrist + np.array([300.0, -800.0, 1200.0])  # far from the origin
    traj = track_fulcrum(t, wrist, axis, window_n=700, step=37)
    assert traj.valid.all()
    for k in range(0, traj.m, 9):
        end = int(traj.end_index[k])
        sl = slice(end - 699, end + 1)
        r = traj.fulcrum_mm[k] - wrist[sl]
        perp = r - axis[sl] * np.einsum("ij,ij->i", axis[sl], r)[:, None]
        rho = np.einsum("ij,ij->", perp[:-1], perp[1:]) / np.einsum("ij,ij->", perp, perp)
        assert 0.5 < rho < 1.0
        assert traj.lag1_autocorrelation[k] == pytest.approx(rho, abs=1e-9)
        assert traj.n_effective[k] == pytest.approx(700 * (1 - rho) / (1 + rho), rel=1e-6)


@pytest.mark.slow
def test_serial_covariance_covers_a_planted_fulcrum_under_ar1_noise() -> None:
    """AR(1) wrist noise (rho 0.95: 39 samples carry one's information) about a known point.

    The iid covariance misses the truth nearly always; the serial one at the nominal rate.
    With independent noise the correction is ~1 and the coverage nominal too.
    """
    limit = stats.chi2.ppf(0.95, 3)
    n_trials, n = 200, 3000
    lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n_trials, 0.05)
    for rho in (0.95, 0.0):
        miss_iid = miss_serial = 0
        inflation = []
        for seed in range(n_trials):
            t, wrist, axis = ar1_pivoting(np.random.default_rng(seed), n, rho, 0.5)
            traj = track_fulcrum(t, wrist, axis, window_n=n)
            err = traj.fulcrum_mm[-1]  # the truth is the origin
            miss_iid += float(err @ np.linalg.solve(traj.cov_mm2[-1], err)) > limit
            miss_serial += float(err @ np.linalg.solve(traj.cov_serial_mm2[-1], err)) > limit
            inflation.append(n / float(traj.n_effective[-1]))
        assert lo <= miss_serial <= hi, (rho, miss_serial, lo, hi)
        if rho > 0:
            assert miss_iid > hi, miss_iid
            # (1 + rho) / (1 - rho) = 39; rho-hat has sd ~ sqrt((1 - rho^2) / n) ~ 0.006
            assert np.median(inflation) == pytest.approx((1 + rho) / (1 - rho), rel=0.15)
        else:
            # rho-hat ~ N(0, 1 / (2n)) clipped at 0: E[f] - 1 ~ 2 sd / sqrt(2 pi) ~ 0.01
            excess = 2.0 / np.sqrt(2 * n) / np.sqrt(2 * np.pi)
            assert 1.0 <= np.mean(inflation) <= 1.0 + 2.0 * excess
            assert np.median(inflation) == pytest.approx(1.0, abs=1e-9)  # half are clipped


def test_windows_with_parallel_axes_are_marked_invalid() -> None:
    t, wrist, axis, _ = drifting(3, 5000, 0.2)
    axis = axis.copy()
    axis[2000:3000] = axis[2000]  # the probe stops pivoting for 5 s
    traj = track_fulcrum(t, wrist, axis, window_n=400, min_spread_deg=0.0)
    inside = (traj.end_index >= 2399) & (traj.end_index < 3000)
    assert not traj.valid[inside].any() and traj.valid[~inside].all()
    assert np.isnan(traj.fulcrum_mm[inside]).all() and np.isnan(traj.cov_mm2[inside]).all()


def test_windows_of_a_probe_held_still_are_marked_invalid() -> None:
    t, wrist, axis, truth = drifting(3, 5000, 0.2)
    rng = np.random.default_rng(3)
    held = slice(2000, 3000)  # locked for a core: the axis jitters by ~0.2 degree only
    axis = axis.copy()
    axis[held] = axis[2000] + rng.normal(scale=np.radians(0.2), size=(1000, 3))
    axis[held] /= np.linalg.norm(axis[held], axis=1)[:, None]
    depth = rng.uniform(150, 300, size=1000)
    wrist = wrist.copy()
    wrist[held] = truth[held] - axis[held] * depth[:, None] + rng.normal(0, 0.2, (1000, 3))
    lax = track_fulcrum(t, wrist, axis, window_n=400, min_spread_deg=0.0)
    strict = track_fulcrum(t, wrist, axis, window_n=400)
    inside = (strict.end_index >= 2399) & (strict.end_index < 3000)
    assert lax.valid.all()  # numerically fine: condition numbers ~ 1e4 to 1e5
    assert not strict.valid[inside].any()
    # every window with at least a tenth of its lines from the pivoting probe is kept
    start = strict.end_index - 399
    pivoting = np.clip(2000 - start, 0, 400) + np.clip(strict.end_index - 2999, 0, 400)
    assert strict.valid[pivoting >= 40].all()
    with pytest.raises(
        InvalidInputError, match=r"^min_spread_deg: expected a number >= 0 and <= 90, got -1.0$"
    ):
        track_fulcrum(t, wrist, axis, window_n=400, min_spread_deg=-1.0)


def test_progress_is_reported_up_to_the_last_sample() -> None:
    t, wrist, axis, _ = drifting(4, 3000, 0.2)
    calls: list[tuple[int, int]] = []
    track_fulcrum(t, wrist, axis, window_n=100, progress=lambda d, n: calls.append((d, n)))
    assert calls and calls[-1] == (3000, 3000)
    assert all(a <= b for (a, _), (b, _) in itertools.pairwise(calls))


def test_bad_arguments() -> None:
    t, wrist, axis, _ = drifting(5, 100, 0.2)
    with pytest.raises(InvalidInputError, match="give exactly one of window_s and window_n"):
        track_fulcrum(t, wrist, axis)
    with pytest.raises(InvalidInputError, match="give exactly one of window_s and window_n"):
        track_fulcrum(t, wrist, axis, window_s=1.0, window_n=10)
    with pytest.raises(InvalidInputError, match=r"^window_n: expected an integer >= 3, got 2$"):
        track_fulcrum(t, wrist, axis, window_n=2)
    with pytest.raises(InvalidInputError, match=r"^window_s: expected a number > 0, got -1.0$"):
        track_fulcrum(t, wrist, axis, window_s=-1.0)
    with pytest.raises(InvalidInputError) as info:
        track_fulcrum(t, wrist, axis, window_s=1.0)
    assert str(info.value) == (
        "window_s=1 s is longer than the data (100 samples over 0.495 s): choose a shorter window"
    )
    bad_t = t.copy()
    bad_t[50] = bad_t[49]
    with pytest.raises(InvalidInputError, match=r"^t_s is not strictly increasing at sample 50$"):
        track_fulcrum(bad_t, wrist, axis, window_n=10)
    wrist = wrist.copy()
    wrist[7, 0] = np.nan
    with pytest.raises(InvalidInputError, match=r"^wrist_mm is not finite \(NaN or Inf\) at row 7"):
        track_fulcrum(t, wrist, axis, window_n=10)


def test_closed_form_3x3_helpers_match_lapack() -> None:
    from fulcrum_analysis.core.moving import _sym3_extreme_eigenvalues, _sym3_inverse

    # the matrices the tracker meets: S = sum of line projectors P_i (eigenvalues in [0, n],
    # summing to 2n, so at most one is small), from cones of 0.001 to 90 degrees half-angle
    rng = np.random.default_rng(6)
    mats = []
    for _ in range(300):
        k = int(rng.integers(3, 300))
        u = cone_axes(rng, k, 10.0 ** rng.uniform(-3, np.log10(90.0)))
        mats.append(k * np.eye(3) - u.T @ u)
    mats_arr = np.array(mats)
    ref = np.linalg.eigvalsh(mats_arr)
    cond = ref[:, 2] / ref[:, 0]
    assert cond.min() < 3 and cond.max() > 1e7  # the range up to the validity limit
    iu = np.triu_indices(3)
    s6 = mats_arr[:, iu[0], iu[1]]
    lo, hi = _sym3_extreme_eigenvalues(s6)
    # two nearly equal large eigenvalues make the closed form accurate to sqrt(eps) only
    np.testing.assert_allclose(hi, ref[:, 2], rtol=1e-7)
    assert np.all(np.abs(lo / ref[:, 0] - 1) < 1e-12 * cond + 1e-12)
    inv = _sym3_inverse(s6)
    err = np.abs(inv - np.linalg.inv(mats_arr)).max(axis=(1, 2)) * ref[:, 0]
    assert np.all(err < 1e-12 * cond)


# -- exponential forgetting ---------------------------------------------------------------------


@pytest.mark.parametrize("tau_s", [0.02, 1.5])  # 0.02 s: 17 chunks of 300 tau carried over
def test_forgetting_equals_the_weighted_refit(tau_s: float) -> None:
    t, wrist, axis, _ = drifting(7, 20_000, 0.5)
    traj = track_fulcrum_forgetting(t, wrist, axis, time_constant_s=tau_s, step=3)
    assert traj.valid.all() and traj.time_constant_s == tau_s
    assert traj.t_s[0] >= t[0] + tau_s and np.all(np.diff(traj.end_index) == 3)
    rng = np.random.default_rng(1)
    for k in np.unique(np.r_[0, traj.m - 1, rng.integers(0, traj.m, size=40)]):
        end = int(traj.end_index[k])
        w = np.exp(-(t[end] - t[: end + 1]) / tau_s)
        ref = fit_fulcrum(wrist[: end + 1], axis[: end + 1], weights=w)
        assert np.abs(ref.fulcrum_mm - traj.fulcrum_mm[k]).max() < 1e-6
        # the sandwich covariance, computed the long way
        u = axis[: end + 1]
        s1 = w.sum() * np.eye(3) - (u * w[:, None]).T @ u
        s2 = (w**2).sum() * np.eye(3) - (u * (w**2)[:, None]).T @ u
        inv = np.linalg.inv(s1)
        rss = float(w @ ref.distances_mm[: end + 1] ** 2)
        sigma2 = rss / (2 * w.sum() - np.trace(inv @ s2))
        np.testing.assert_allclose(traj.cov_mm2[k], sigma2 * inv @ s2 @ inv, rtol=1e-6)
        # weighted lag-1 autocorrelation of the residual vectors, pairs by sqrt(w w)
        r = ref.fulcrum_mm - wrist[: end + 1]
        perp = r - u * np.einsum("ij,ij->i", u, r)[:, None]
        lag1 = np.sqrt(w[:-1] * w[1:]) @ np.einsum("ij,ij->i", perp[:-1], perp[1:])
        rho = max(lag1 / rss, 0.0)
        assert traj.lag1_autocorrelation[k] == pytest.approx(rho, abs=1e-8)
        n_w = w.sum() ** 2 / (w**2).sum()
        assert traj.n_effective[k] == pytest.approx(max(n_w * (1 - rho) / (1 + rho), 2.0), rel=1e-6)
        assert traj.t_mid_s[k] == pytest.approx(np.sum(w * t[: end + 1]) / w.sum(), abs=1e-9)


def test_forgetting_covariance_covers_the_truth_at_the_nominal_rate() -> None:
    limit = stats.chi2.ppf(0.95, 3)
    misses = 0
    n_seeds = 300
    for seed in range(n_seeds):
        rng = np.random.default_rng(seed)
        n = 400
        t = np.arange(n) / RATE_HZ
        axis = cone_axes(rng, n, 10.0)
        wrist = -axis * rng.uniform(150, 300, size=(n, 1)) + 0.5 * rng.normal(size=(n, 3))
        traj = track_fulcrum_forgetting(t, wrist, axis, time_constant_s=0.25, step=n)
        err = traj.fulcrum_mm[-1]  # the true fulcrum is the origin
        misses += float(err @ np.linalg.solve(traj.cov_mm2[-1], err)) > limit
    lo, hi = stats.binom.ppf([1e-4, 1 - 1e-4], n_seeds, 0.05)
    assert lo <= misses <= hi, (misses, lo, hi)


def test_forgetting_follows_a_drift_and_rejects_bad_arguments() -> None:
    t, wrist, axis, truth = drifting(8, 30_000, 0.3)
    traj = track_fulcrum_forgetting(t, wrist, axis, time_constant_s=1.0, step=10)
    mid = np.searchsorted(t, traj.t_mid_s)
    sd_max = float(np.sqrt(np.nanmax(traj.cov_mm2[:, [0, 1, 2], [0, 1, 2]])))
    assert np.linalg.norm(traj.fulcrum_mm - truth[mid], axis=1).max() < 5 * sd_max + 0.3
    with pytest.raises(InvalidInputError, match=r"^time_constant_s must be at least twice the med"):
        track_fulcrum_forgetting(t, wrist, axis, time_constant_s=0.001)
    with pytest.raises(InvalidInputError, match=r"^time_constant_s=1000 s is longer than the data"):
        track_fulcrum_forgetting(t, wrist, axis, time_constant_s=1000.0)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("kw", "step"),
    [({"window_s": 2.0}, 1), ({"window_n": 300}, 7), ({"window_n": 50}, 3000)],  # gaps too
)
def test_block_sizes_do_not_change_a_digit(monkeypatch, kw: dict, step: int) -> None:
    """The running sums are added block by block in the order of one cumsum per chunk."""
    from fulcrum_analysis.core import moving

    t, wrist, axis, _ = drifting(4, 30_000, 0.5)
    ref = track_fulcrum(t, wrist, axis, step=step, **kw)
    for samples, windows in ((64, 17), (1000, 1), (999_999, 999_999)):
        monkeypatch.setattr(moving, "BLOCK_SAMPLES", samples)
        monkeypatch.setattr(moving, "BLOCK_WINDOWS", windows)
        got = track_fulcrum(t, wrist, axis, step=step, **kw)
        for name in ("fulcrum_mm", "cov_mm2", "cov_serial_mm2", "sigma_mm", "n_effective",
                     "lag1_autocorrelation", "condition_number", "t_mid_s", "n_lines"):  # fmt: skip
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)


def test_covariances_are_the_line_variances_times_one_shared_factor() -> None:
    t, wrist, axis, _ = drifting(5, 5_000, 0.5)
    for traj in (
        track_fulcrum(t, wrist, axis, window_s=3.0),
        track_fulcrum_forgetting(t, wrist, axis, time_constant_s=1.0),
    ):
        cov, cov_s = traj.cov_mm2, traj.cov_serial_mm2
        assert cov.shape == cov_s.shape == (traj.m, 3, 3)
        scale = float(np.nanmax(np.abs(cov)))  # the sandwich is symmetric up to rounding
        np.testing.assert_allclose(cov, np.swapaxes(cov, 1, 2), rtol=0, atol=1e-12 * scale)
        ratio = traj.sigma2_serial_mm2 / traj.sigma2_mm2
        np.testing.assert_allclose(cov_s, ratio[:, None, None] * cov, rtol=1e-12)
        np.testing.assert_allclose(traj.sigma_mm, np.sqrt(traj.sigma2_mm2), rtol=0)
        diag = np.sqrt(np.clip(np.diagonal(cov_s, axis1=1, axis2=2), 0.0, None))
        np.testing.assert_array_equal(traj.sd_serial_mm, diag)
        assert traj.cov_mm2 is cov  # built once


def test_peak_memory_stays_under_three_times_the_input_arrays() -> None:
    """stamps, W, u (and the tip the tracker does not read): 80 bytes a sample (bench_scaling)."""
    import tracemalloc

    n = 400_000
    t, wrist, axis, _ = drifting(6, n, 0.5)
    tracemalloc.start()
    try:
        traj = track_fulcrum(t, wrist, axis, window_s=10.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert traj.m == n - int(10.0 * RATE_HZ)  # the first window ends 10 s after the start
    assert peak < 3 * 80 * n, f"{peak / (80 * n):.2f}x"


@pytest.mark.parametrize("capacity", [1, 700, 30_001])  # grows; moves rows back; holds all
@pytest.mark.parametrize("block", [64, 1000])
def test_running_sums_rows_are_those_of_one_cumsum_whatever_the_buffer(
    capacity: int, block: int
) -> None:
    from fulcrum_analysis.core.moving import _RunningSums

    t, wrist, axis, _ = drifting(6, 30_000, 0.5)
    ref = wrist.mean(axis=0)
    whole = _RunningSums(t, wrist, axis, ref, float(t[0]), 0, 30_000, 30_000, 30_001)
    rows = whole.upto(0, 30_000).copy()
    sums = _RunningSums(t, wrist, axis, ref, float(t[0]), 0, 30_000, block, capacity)
    rng = np.random.default_rng(block)
    first, last = 0, 0
    while last < 30_000:  # windows of 50 .. 600 rows, advancing by 1 .. 400 rows
        last = min(last + int(rng.integers(1, 400)), 30_000)
        first = max(first, last - int(rng.integers(50, 600)))
        np.testing.assert_array_equal(sums.upto(first, last), rows[first : last + 1])


def test_a_window_edge_compares_stamps_in_integer_nanoseconds() -> None:
    """t_end - window_s < t <= t_end on the recorded stamps: at 100 Hz a 0.3 s window holds 30
    samples, every one (in float seconds a third of them held 31, the edge sample rounding in)."""
    _, wrist, axis, _ = drifting(2, 3000, 0.1)
    stamps = 1_700_000_000_123_456_789 + np.arange(3000, dtype=np.int64) * 10_000_000
    t = (stamps - stamps[0]) * 1e-9 + 0.37  # seconds since an earlier start, as sessions give
    traj = track_fulcrum(t, wrist, axis, window_s=0.3)
    assert traj.end_index[0] == 30 and np.all(traj.n_lines == 30)
    forgetting = track_fulcrum_forgetting(t, wrist, axis, time_constant_s=0.3)
    assert forgetting.end_index[0] == 30  # the first sample one time constant after the start


def _diameter_by_broadcasting(pts: np.ndarray) -> float:
    """The path's diameter as it was computed before pdist: every pair of the same points by
    broadcasting their differences."""
    from fulcrum_analysis.core.moving import DIAMETER_POINTS

    m = pts.shape[0]
    idx = np.linspace(0, m - 1, min(m, DIAMETER_POINTS)).astype(np.intp)
    extremes = np.concatenate([np.argmin(pts, axis=0), np.argmax(pts, axis=0)])
    sub = pts[np.unique(np.concatenate([idx, extremes]))]
    diff = sub[:, None, :] - sub[None, :, :]
    return float(np.sqrt(np.einsum("ijk,ijk->ij", diff, diff).max()))


@pytest.mark.slow
def test_the_diameter_is_that_of_every_pair_to_the_last_bit() -> None:
    from fulcrum_analysis.core.moving import diameter_mm

    rng = np.random.default_rng(11)
    for k in range(40):
        m = int(rng.integers(2, 4500))
        pts = np.cumsum(rng.normal(size=(m, 3)) * rng.uniform(1e-3, 10.0), axis=0)
        pts += rng.normal(size=3) * 100.0
        if k % 3 == 0:
            pts[:, 2] = 0.0  # a lateral path: planar
        if k % 11 == 0:
            pts[:] = pts[0]  # a fulcrum that never moved
        assert diameter_mm(pts) == _diameter_by_broadcasting(pts), (k, m)
    assert diameter_mm(np.zeros((1, 3))) == 0.0
    assert np.isnan(diameter_mm(np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 2.0], [3.0, 4.0, 5.0]])))


def test_condensed_pairs_are_those_of_pdist() -> None:
    from fulcrum_analysis.core.moving import _condensed_pairs

    for n in (2, 3, 4, 17, 2006):
        i, j = _condensed_pairs(np.arange(n * (n - 1) // 2), n)
        a, b = np.triu_indices(n, 1)
        assert np.array_equal(i, a) and np.array_equal(j, b), n
