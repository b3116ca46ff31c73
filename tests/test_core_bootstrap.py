"""The bootstrap over patients behind the resampled interval methods: scipy's BCa, exact ties."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fulcrum_analysis import cohort_interval


def planted_cohort(rng: np.random.Generator, n_patients: int) -> list[np.ndarray]:
    """Patients whose mean |eps| is Gamma(4, 1.75) (mean 7 mm), 15 cores each around it."""
    means = rng.gamma(4.0, 1.75, n_patients)
    return [m * rng.gamma(4.0, 0.25, 15) for m in means]


@pytest.mark.parametrize("method", ["BCa", "studentized"])
def test_a_seed_fixes_a_resampled_interval(method: str) -> None:
    data = [np.array([1.0, 2.0, 3.0]), np.array([10.0]), np.array([4.0, 4.0]), np.array([7.0]),
            np.array([2.0, 5.0]), np.array([6.0, 6.5, 9.0])]  # fmt: skip
    ci = cohort_interval(data, method=method, seed=1, n_resamples=999)
    assert ci.estimate == pytest.approx(59.5 / 12.0)
    assert ci.n_patients == 6 and ci.n_cores == 12 and ci.n_resamples == 999
    assert ci == cohort_interval(data, method=method, seed=1, n_resamples=999)
    assert ci.low is not None and ci.high is not None and ci.low < ci.estimate < ci.high
    assert ci != cohort_interval(data, method=method, seed=2, n_resamples=999)


def test_bca_of_a_difference_resamples_patients_with_both_groups() -> None:
    rng = np.random.default_rng(5)
    first = [rng.normal(8.0, 1.0, 12) for _ in range(9)]
    second = [rng.normal(5.0, 1.0, 3) for _ in range(9)]
    d = cohort_interval(first, minus=second, method="BCa")
    assert d.estimate == pytest.approx(np.concatenate(first).mean() - np.concatenate(second).mean())
    assert d.low < 3.0 < d.high and d.n_patients == 9 and d.n_cores == 135


def _scipy_pooled_low(per_patient: list[np.ndarray], seed: int = 0) -> float:
    sums = np.array([p.sum() for p in per_patient])
    counts = np.array([float(p.size) for p in per_patient])
    res = stats.bootstrap(
        (sums, counts), lambda s, c, axis=-1: s.sum(axis) / c.sum(axis), paired=True,
        vectorized=True, n_resamples=9999, method="BCa", random_state=np.random.default_rng(seed),
    )  # fmt: skip
    return float(res.confidence_interval.low)


def test_the_interval_is_scipys_bca_when_no_resample_ties_the_estimate() -> None:
    # with 30 patients a resample drawing each patient once has probability 30!/30^30 ~ 1e-12:
    # no tie, and the same draws and arithmetic as scipy.stats.bootstrap give its interval
    rng = np.random.default_rng(3)
    cohort = planted_cohort(rng, 30)
    for seed in (0, 1):
        ci = cohort_interval(cohort, method="BCa", seed=seed)
        assert ci.method == "BCa"
        assert ci.low == pytest.approx(_scipy_pooled_low(cohort, seed), rel=1e-12)


def test_rounding_of_the_inputs_does_not_move_the_bca_interval() -> None:
    # 9 patients: about 9 of 9999 resamples draw each patient once and equal the estimate; they
    # are exact ties here, so perturbing the inputs by a few ulps (what another CPU's rounding
    # does to the site errors) moves the interval by rounding only. Summed in draw order, as
    # scipy.stats.bootstrap does, those resamples fall either side of the estimate by rounding:
    # on these cohorts its lower end spread over 2.8e-3 mm
    rng = np.random.default_rng(7)
    base = planted_cohort(rng, 9)
    lows = []
    for _ in range(20):
        ulps = 1.0 + rng.integers(-4, 5, 9) * 2.0**-52
        ci = cohort_interval([p * u for p, u in zip(base, ulps, strict=True)], method="BCa")
        lows.append(ci.low)
    assert np.ptp(lows) < 1e-12


def test_the_studentized_interval_is_the_bootstrap_t_of_the_patient_means() -> None:
    # equal counts: the pooled mean is the mean of the patient means and the linearised se
    # is sd(means) / sqrt(n); an independent bootstrap-t on the means with the same draws
    rng = np.random.default_rng(11)
    cohort = planted_cohort(rng, 12)
    ci = cohort_interval(cohort, method="studentized", n_resamples=4999)
    means = np.array([p.mean() for p in cohort])
    n = means.size
    draws = np.random.default_rng(0).integers(0, n, (4999, n))
    star = means[draws]
    t_star = (star.mean(axis=1) - means.mean()) / (star.std(axis=1, ddof=1) / np.sqrt(n))
    se = means.std(ddof=1) / np.sqrt(n)
    q_lo, q_hi = np.quantile(t_star, [0.025, 0.975])
    assert (ci.low, ci.high) == pytest.approx((means.mean() - q_hi * se, means.mean() - q_lo * se))


def test_the_studentized_difference_is_the_bootstrap_t_of_per_patient_differences() -> None:
    # 12 systematic and 3 targeted cores per patient: the difference of the pooled means is the
    # mean of the per-patient differences, and its linearised se that of those differences
    rng = np.random.default_rng(13)
    first = [rng.normal(8.0, 1.0, 12) + b for b in rng.normal(0, 2, 10)]
    second = [rng.normal(5.0, 1.0, 3) for _ in range(10)]
    ci = cohort_interval(first, minus=second, n_resamples=4999)
    d = np.array([a.mean() - b.mean() for a, b in zip(first, second, strict=True)])
    n = d.size
    star = d[np.random.default_rng(0).integers(0, n, (4999, n))]
    t_star = (star.mean(axis=1) - d.mean()) / (star.std(axis=1, ddof=1) / np.sqrt(n))
    t_star = t_star[np.isfinite(t_star)]
    se = d.std(ddof=1) / np.sqrt(n)
    q_lo, q_hi = np.quantile(t_star, [0.025, 0.975])
    assert ci.method == "studentized" and ci.n_cores == 150
    assert (ci.low, ci.high) == pytest.approx((d.mean() - q_hi * se, d.mean() - q_lo * se))
