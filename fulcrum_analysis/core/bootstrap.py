"""Cohort statistics with a bootstrap over patients (cores are nested in patients).

The cores of one patient share that patient's anatomy and fulcrum fit, so they are not independent
draws: the cohort mean's uncertainty comes from the patients. :func:`cohort_mean_ci` resamples
*patients* with replacement (``scipy.stats.bootstrap``, BCa interval, :data:`N_RESAMPLES`
resamples, seeded) and recomputes the pooled mean ``sum_p sum_c |eps| / sum_p n_p`` of each
resample: every core counts once, as in the cohort mean itself, and a patient brings all of its
cores along. :func:`cohort_difference_ci` does the same for the difference of two groups of cores
(systematic minus targeted), resampling the patients once for both groups.

With few patients every bootstrap interval is too narrow (it uses the resampled spread with no
small-sample correction): for 9 patients it covers the truth 87-91 % of the time on planted
cohorts (200 cohorts of Gamma-distributed patient means, 2000-9999 resamples) and in 24-26 of 30
seeds of the simulator (``python benchmarks/calibrate_cohort.py --seeds 1-30``), not 95 %; with
30 patients it is close to 95 % (the coverage test).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats

from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "CONFIDENCE",
    "N_RESAMPLES",
    "CohortInterval",
    "cohort_difference_ci",
    "cohort_mean_ci",
]

#: Bootstrap resamples of every cohort interval.
N_RESAMPLES = 9999
#: Confidence level of every cohort interval.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class CohortInterval:
    """A cohort statistic with its bootstrap interval.

    Attributes
    ----------
    estimate : float
        The statistic on the cohort itself (mm).
    low, high : float or None
        The interval's ends (mm); None when it cannot be computed (fewer than 2 patients, or
        every resample equal).
    n_patients : int
        Patients that contributed at least one core.
    n_cores : int
        Cores pooled.
    confidence : float
        Confidence level.
    n_resamples : int
        Bootstrap resamples.
    method : str
        scipy's interval method (``"BCa"``, or ``"percentile"`` where BCa is degenerate).
    """

    estimate: float
    low: float | None
    high: float | None
    n_patients: int
    n_cores: int
    confidence: float = CONFIDENCE
    n_resamples: int = N_RESAMPLES
    method: str = "BCa"

    @property
    def interval(self) -> list[float] | None:
        """``[low, high]``, or None."""
        if self.low is None or self.high is None:
            return None
        return [self.low, self.high]


def _groups(
    per_patient: Sequence[npt.ArrayLike],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    sums, counts = [], []
    for p, values in enumerate(per_patient):
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if not np.isfinite(arr).all():
            raise InvalidInputError(f"cohort statistics: patient {p} has a non-finite value")
        sums.append(float(arr.sum()))
        counts.append(float(arr.size))
    return np.asarray(sums, dtype=np.float64), np.asarray(counts, dtype=np.float64)


def _pooled(s: npt.NDArray[np.float64], c: npt.NDArray[np.float64], axis: int = -1) -> object:
    return np.sum(s, axis=axis) / np.sum(c, axis=axis)


def _interval(
    data: tuple[npt.NDArray[np.float64], ...],
    statistic: object,
    estimate: float,
    n_patients: int,
    n_cores: int,
    seed: int,
    n_resamples: int,
    confidence: float,
) -> CohortInterval:
    if n_patients < 2:
        return CohortInterval(estimate, None, None, n_patients, n_cores, confidence, n_resamples)
    for method in ("BCa", "percentile"):
        # BCa is undefined when the resamples are degenerate (e.g. every patient equal): scipy
        # warns and returns NaN; the percentile interval is then used
        with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", stats.DegenerateDataWarning)
            res = stats.bootstrap(
                data,
                statistic,
                paired=True,
                vectorized=True,
                n_resamples=n_resamples,
                confidence_level=confidence,
                method=method,
                random_state=np.random.default_rng(seed),
            )
        lo, hi = float(res.confidence_interval.low), float(res.confidence_interval.high)
        if np.isfinite(lo) and np.isfinite(hi):
            return CohortInterval(
                estimate, lo, hi, n_patients, n_cores, confidence, n_resamples, method
            )
    return CohortInterval(estimate, None, None, n_patients, n_cores, confidence, n_resamples)


def cohort_mean_ci(
    per_patient: Sequence[npt.ArrayLike],
    *,
    seed: int = 0,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
) -> CohortInterval:
    """Pooled mean of the cores' values with a bootstrap interval over patients.

    Parameters
    ----------
    per_patient : sequence of (k_p,) array_like
        Each patient's values (e.g. ``|eps|`` at its cores, mm); patients with no value are
        left out.
    seed : int
        Seed of the resampling (same seed, same interval).
    n_resamples : int
        Bootstrap resamples.
    confidence : float
        Confidence level, in (0, 1).

    Returns
    -------
    CohortInterval

    Raises
    ------
    InvalidInputError
        No value at all, or a non-finite one.
    """
    sums, counts = _groups(per_patient)
    used = counts > 0
    sums, counts = sums[used], counts[used]
    if not used.any():
        raise InvalidInputError("cohort statistics: no value in any patient")
    estimate = float(sums.sum() / counts.sum())
    return _interval(
        (sums, counts), _pooled, estimate, int(used.sum()), int(counts.sum()),
        seed, n_resamples, confidence,
    )  # fmt: skip


def cohort_difference_ci(
    first: Sequence[npt.ArrayLike],
    second: Sequence[npt.ArrayLike],
    *,
    seed: int = 0,
    n_resamples: int = N_RESAMPLES,
    confidence: float = CONFIDENCE,
) -> CohortInterval:
    """Pooled mean of ``first`` minus pooled mean of ``second``, bootstrapped over patients.

    Parameters
    ----------
    first, second : sequence of (k_p,) array_like
        Each patient's values in the two groups (e.g. systematic and targeted cores), patients in
        the same order; a resample takes a patient's cores of both groups together.
    seed, n_resamples, confidence
        As in :func:`cohort_mean_ci`.

    Returns
    -------
    CohortInterval
        ``n_patients`` counts the patients with cores in both groups (only they are resampled),
        ``n_cores`` the cores of both groups.

    Raises
    ------
    InvalidInputError
        The sequences differ in length, or no patient has values in both groups.
    """
    if len(first) != len(second):
        raise InvalidInputError(
            f"cohort difference: {len(first)} patients in the first group, {len(second)} in "
            "the second"
        )
    s1, c1 = _groups(first)
    s2, c2 = _groups(second)
    used = (c1 > 0) & (c2 > 0)
    if not used.any():
        raise InvalidInputError("cohort difference: no patient has values in both groups")
    s1, c1, s2, c2 = s1[used], c1[used], s2[used], c2[used]

    def diff(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, axis: int = -1) -> object:
        return np.sum(a, axis=axis) / np.sum(b, axis=axis) - np.sum(c, axis=axis) / np.sum(
            d, axis=axis
        )

    estimate = float(s1.sum() / c1.sum() - s2.sum() / c2.sum())
    return _interval(
        (s1, c1, s2, c2), diff, estimate, int(used.sum()), int(c1.sum() + c2.sum()),
        seed, n_resamples, confidence,
    )  # fmt: skip
