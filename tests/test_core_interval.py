"""The cohort mean's interval (fulcrum_analysis.cohort_interval): coverage on planted cohorts, the
t interval against independent formulas, and its errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from fulcrum_analysis import cohort_interval
from fulcrum_analysis.core.interval import (
    DEFAULT_METHOD,
    INTERVAL_METHODS,
    format_interval,
    interval_decimals,
)
from fulcrum_analysis.errors import InvalidInputError

TRUE_MM = 7.0
N_COHORTS = 300
SHAPES = ("normal", "Gamma CV 0.5", "Gamma CV 1")


def planted_cohorts(
    rng: np.random.Generator, shape: str, n_patients: int, n_cohorts: int
) -> list[list[np.ndarray]]:
    """Cohorts whose patients' mean |eps| has mean 7 mm in ``shape`` (normal with sd 1.75 mm, or
    Gamma with the coefficient of variation named), 8-22 cores per patient (unequal counts),
    each core ``mean * Gamma(4, 1/4)``; drawn in a few vectorised calls."""
    size = (n_cohorts, n_patients)
    if shape == "normal":
        means = rng.normal(TRUE_MM, 0.25 * TRUE_MM, size)
    else:
        k = 1.0 / float(shape.split()[-1]) ** 2
        means = rng.gamma(k, TRUE_MM / k, size)
    counts = rng.integers(8, 23, size)
    cores = rng.gamma(4.0, 0.25, int(counts.sum()))
    cores *= np.repeat(means.ravel(), counts.ravel())
    patients = np.split(cores, np.cumsum(counts.ravel())[:-1])
    return [patients[c * n_patients : (c + 1) * n_patients] for c in range(n_cohorts)]


@pytest.mark.slow
@pytest.mark.parametrize("shape", SHAPES)
def test_the_default_interval_covers_the_planted_mean_95_percent_of_the_time(shape: str) -> None:
    """300 seeded cohorts for each of 9, 20 and 30 patients: the share whose interval covers the
    planted 7 mm lies within 3 binomial sd of 0.95 (sd = sqrt(0.95 * 0.05 / 300) = 1.26 points,
    so the band is 91.2-98.8 %): a method too narrow by 5 points, as BCa is at 9 patients
    (86-89 %), or the t interval with the heavier skew (89 %), fails. About 3-8 s a shape: 900
    intervals of 9999 resamples (benchmarks/interval_coverage.py measures every method)."""
    sd = np.sqrt(0.95 * 0.05 / N_COHORTS)
    for n in (9, 20, 30):
        rng = np.random.default_rng([21, SHAPES.index(shape), n])
        hits = 0
        for cohort in planted_cohorts(rng, shape, n, N_COHORTS):
            ci = cohort_interval(cohort)
            hits += ci.low <= TRUE_MM <= ci.high
        coverage = hits / N_COHORTS
        assert abs(coverage - 0.95) <= 3 * sd, (shape, n, coverage)


def test_with_equal_counts_the_t_interval_is_the_t_interval_of_the_patient_means() -> None:
    rng = np.random.default_rng(4)
    cohort = [m * rng.gamma(4.0, 0.25, 15) for m in rng.gamma(4.0, 1.75, 9)]
    means = np.array([p.mean() for p in cohort])
    ci = cohort_interval(cohort, method="t")
    lo, hi = stats.t.interval(0.95, 8, loc=means.mean(), scale=stats.sem(means))
    assert (ci.estimate, ci.low, ci.high) == pytest.approx((means.mean(), lo, hi), rel=1e-12)
    assert (ci.method, ci.n_resamples, ci.n_patients, ci.n_cores) == ("t", None, 9, 135)


def test_with_unequal_counts_it_is_the_ratio_estimators_t_interval() -> None:
    # Cochran's ratio estimator: r = ybar / xbar, v(r) = sum (y_i - r x_i)^2 / (n (n - 1) xbar^2)
    # with y_i a patient's sum and x_i its number of cores; t with n - 1 df
    rng = np.random.default_rng(8)
    means, counts = rng.normal(7, 2, 11), rng.integers(3, 30, 11)
    cohort = [rng.normal(m, 1.0, k) for m, k in zip(means, counts, strict=True)]
    y = np.array([p.sum() for p in cohort])
    x = np.array([float(p.size) for p in cohort])
    r = y.mean() / x.mean()
    se = np.sqrt(np.sum((y - r * x) ** 2) / (11 * 10 * x.mean() ** 2))
    ci = cohort_interval(cohort, confidence=0.9, method="t")
    half = stats.t.ppf(0.95, 10) * se
    assert ci.estimate == pytest.approx(np.concatenate(cohort).mean(), rel=1e-12)
    assert (ci.low, ci.high) == pytest.approx((r - half, r + half), rel=1e-12)
    assert ci.confidence == 0.9


def test_the_difference_with_equal_counts_is_the_t_interval_of_per_patient_differences() -> None:
    rng = np.random.default_rng(5)
    first = [rng.normal(8.0, 1.0, 12) + b for b in rng.normal(0, 2, 9)]
    second = [rng.normal(5.0, 1.0, 3) for _ in range(9)]
    d = np.array([a.mean() - b.mean() for a, b in zip(first, second, strict=True)])
    ci = cohort_interval(first, minus=second, method="t")
    lo, hi = stats.t.interval(0.95, 8, loc=d.mean(), scale=stats.sem(d))
    assert (ci.estimate, ci.low, ci.high) == pytest.approx((d.mean(), lo, hi), rel=1e-12)
    assert ci.n_patients == 9 and ci.n_cores == 135
    # a patient without cores in one group is left out of both
    ci = cohort_interval([*first, np.array([1.0])], minus=[*second, np.array([])], method="t")
    assert ci.n_patients == 9 and ci.estimate == pytest.approx(d.mean())


def test_one_patient_has_no_interval_and_identical_patients_a_point() -> None:
    ci = cohort_interval([np.array([1.0, 3.0]), np.array([])])
    assert (ci.estimate, ci.low, ci.high, ci.n_patients, ci.interval) == (2.0, None, None, 1, None)
    same = [np.array([2.0, 4.0]), np.array([2.0, 4.0]), np.array([3.0])]
    for method in INTERVAL_METHODS:
        ci = cohort_interval(same, method=method)
        assert (ci.estimate, ci.low, ci.high, ci.method) == (3.0, 3.0, 3.0, method)


def test_with_fewer_than_five_patients_the_studentized_interval_is_the_t_one() -> None:
    cohort = [np.array([5.0, 6.0]), np.array([9.0]), np.array([7.0, 8.0, 6.5]), np.array([4.0])]
    ci = cohort_interval(cohort)
    t = cohort_interval(cohort, method="t")
    assert (ci.method, ci.n_resamples) == ("t", None) and ci == t
    ci = cohort_interval([*cohort, np.array([10.0])])
    assert (ci.method, ci.n_resamples) == ("studentized", 9999) and ci.low < ci.estimate < ci.high


def test_bad_input_is_one_line_naming_the_problem() -> None:
    cases = [
        (([[1.0]],), {"method": "wald"},
         "method: expected one of 't', 'studentized', 'BCa', got 'wald'"),
        (([[1.0]], 1.0), {}, "cohort interval: confidence 1.0 is not in (0, 1)"),
        (([np.array([])],), {}, "cohort statistics: no value in any patient"),
        (([[1.0], [np.nan]],), {}, "cohort statistics: patient 1 has a non-finite value"),
        (([[1.0], [2.0]],), {"minus": [[1.0]]},
         "cohort difference: 2 patients in the first group, 1 in the second"),
        (([[1.0], []],), {"minus": [[], [1.0]]},
         "cohort difference: no patient has values in both groups"),
    ]  # fmt: skip
    for args, kwargs, message in cases:
        with pytest.raises(InvalidInputError) as err:
            cohort_interval(*args, **kwargs)
        assert str(err.value) == message


def test_the_registry_names_the_default_and_the_precision_of_each_method() -> None:
    assert DEFAULT_METHOD == "studentized" and list(INTERVAL_METHODS) == ["t", "studentized", "BCa"]
    assert all(name == m.name for name, m in INTERVAL_METHODS.items())
    # exact arithmetic keeps 0.01 mm; a resampled end's Monte Carlo sd is 0.03-0.06 mm
    assert [interval_decimals(m) for m in INTERVAL_METHODS] == [2, 1, 1]
    assert format_interval(5.004, 9.336, "t") == "5.00 to 9.34"
    assert format_interval(-5.004, -0.336, "BCa", ", ") == "-5.0, -0.3"
    assert format_interval(np.nan, 9.3, "t") == "none"


def test_the_repr_is_one_line_with_the_estimate_the_interval_and_the_method() -> None:
    ci = cohort_interval([[6.0, 8.0], [5.0], [9.0, 9.5, 10.0]], method="t")
    assert repr(ci) == (
        "CohortInterval(7.92 mm, 95 % t interval 2.76 to 13.07 mm, 3 patients, 6 cores)"
    )
    ci = cohort_interval([[6.0, 8.0], [5.0], [9.0, 9.5, 10.0], [7.0]], method="BCa", n_resamples=99)
    text = f"CohortInterval(7.79 mm, 95 % BCa interval {ci.low:.1f} to {ci.high:.1f} mm, 4 patients"
    assert repr(ci) == text + ", 7 cores)"
