"""The cohort bootstrap over patients: coverage on planted cohorts, and its edge cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fulcrum_analysis.core.bootstrap import cohort_difference_ci, cohort_mean_ci
from fulcrum_analysis.errors import InvalidInputError

N_COHORTS = 200


def planted_cohort(rng: np.random.Generator, n_patients: int) -> list[np.ndarray]:
    """Patients whose mean |eps| is Gamma(4, 1.75) (mean 7 mm), 15 cores each around it."""
    means = rng.gamma(4.0, 1.75, n_patients)
    return [m * rng.gamma(4.0, 0.25, 15) for m in means]


def test_the_interval_covers_the_true_mean_95_percent_of_the_time() -> None:
    # 30 patients: with 9 a bootstrap interval is too narrow (about 90 %; see the module)
    rng = np.random.default_rng(2024)
    hits = 0
    for k in range(N_COHORTS):
        ci = cohort_mean_ci(planted_cohort(rng, 30), seed=k)
        hits += ci.low <= 7.0 <= ci.high
    lo, hi = stats.binom.ppf([0.001, 0.999], N_COHORTS, 0.95)  # 3-sigma-ish binomial band
    assert lo <= hits <= hi, hits


def test_the_estimate_is_the_pooled_mean_and_a_seed_fixes_the_interval() -> None:
    data = [np.array([1.0, 2.0, 3.0]), np.array([10.0]), np.array([4.0, 4.0])]
    ci = cohort_mean_ci(data, seed=1, n_resamples=999)
    assert ci.estimate == pytest.approx(24.0 / 6.0)
    assert ci.n_patients == 3 and ci.n_cores == 6 and ci.n_resamples == 999
    assert ci == cohort_mean_ci(data, seed=1, n_resamples=999)
    assert ci.low < ci.estimate < ci.high


def test_one_patient_has_no_interval_and_empty_patients_are_left_out() -> None:
    ci = cohort_mean_ci([np.array([1.0, 3.0]), np.array([])])
    assert (ci.estimate, ci.low, ci.high, ci.n_patients, ci.interval) == (2.0, None, None, 1, None)
    with pytest.raises(InvalidInputError, match=r"^cohort statistics: no value in any patient$"):
        cohort_mean_ci([np.array([])])


def test_difference_resamples_patients_with_both_groups() -> None:
    rng = np.random.default_rng(5)
    first = [rng.normal(8.0, 1.0, 12) for _ in range(9)]
    second = [rng.normal(5.0, 1.0, 3) for _ in range(9)]
    d = cohort_difference_ci(first, second, seed=0)
    assert d.estimate == pytest.approx(np.concatenate(first).mean() - np.concatenate(second).mean())
    assert d.low < 3.0 < d.high and d.n_patients == 9 and d.n_cores == 135
    with pytest.raises(InvalidInputError, match=r"^cohort difference: 9 patients in the first"):
        cohort_difference_ci(first, second[:2])


def test_identical_patients_give_a_point_interval_without_a_warning() -> None:
    # BCa is degenerate here (every resample equal): the percentile interval, a point
    ci = cohort_mean_ci([np.array([2.0, 4.0]), np.array([2.0, 4.0]), np.array([3.0])])
    assert (ci.estimate, ci.low, ci.high, ci.method) == (3.0, 3.0, 3.0, "percentile")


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
        ci = cohort_mean_ci(cohort, seed=seed)
        assert ci.method == "BCa"
        assert ci.low == pytest.approx(_scipy_pooled_low(cohort, seed), rel=1e-12)


def test_rounding_of_the_inputs_does_not_move_the_interval() -> None:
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
        lows.append(cohort_mean_ci([p * u for p, u in zip(base, ulps, strict=True)]).low)
    assert np.ptp(lows) < 1e-12
