"""Cohort statistics with a bootstrap over patients (cores are nested in patients).

The cores of one patient share that patient's anatomy and fulcrum fit, so they are not independent
draws: the cohort mean's uncertainty comes from the patients. :func:`cohort_mean_ci` resamples
*patients* with replacement (BCa interval, :data:`N_RESAMPLES` resamples, seeded; the draws and
arithmetic of ``scipy.stats.bootstrap``, with exact ties: see ``_interval``) and recomputes the
pooled mean ``sum_p sum_c |eps| / sum_p n_p`` of each resample: every core counts once, as in the
cohort mean itself, and a patient brings all of its cores along. :func:`cohort_difference_ci`
does the same for the difference of two groups of cores (systematic minus targeted), resampling
the patients once for both groups.

With few patients every bootstrap interval is too narrow (it uses the resampled spread with no
small-sample correction): for 9 patients it covers the truth 87-91 % of the time on planted
cohorts (200 cohorts of Gamma-distributed patient means, 2000-9999 resamples) and in 24-26 of 30
seeds of the simulator (``python benchmarks/calibrate_cohort.py --seeds 1-30``), not 95 %; with
30 patients it is close to 95 % (the coverage test).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import special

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
        The interval's ends (mm); None with fewer than 2 patients. When every resample is equal
        (BCa undefined) they are the percentile interval, here a point.
    n_patients : int
        Patients that contributed at least one core.
    n_cores : int
        Cores pooled.
    confidence : float
        Confidence level.
    n_resamples : int
        Bootstrap resamples.
    method : str
        The interval's method: ``"BCa"``, or ``"percentile"`` where BCa is degenerate.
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


def _pooled(s: npt.NDArray[np.float64], c: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return np.sum(s, axis=-1) / np.sum(c, axis=-1)


def _difference(
    s1: npt.NDArray[np.float64],
    c1: npt.NDArray[np.float64],
    s2: npt.NDArray[np.float64],
    c2: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    return _pooled(s1, c1) - _pooled(s2, c2)


def _resample_weights(seed: int, n: int, n_resamples: int) -> npt.NDArray[np.float64]:
    """How often each of ``n`` patients is drawn in each resample, ``(n_resamples, n)``: the
    draws of ``scipy.stats.bootstrap`` (``Generator.integers(0, n, (n_resamples, n))``),
    counted."""
    draws = np.random.default_rng(seed).integers(0, n, (n_resamples, n))
    cells = (draws + n * np.arange(n_resamples)[:, None]).ravel()
    counts = np.bincount(cells, minlength=n_resamples * n).reshape(n_resamples, n)
    weights = counts.astype(np.float64)
    weights.flags.writeable = False
    return weights


#: The largest ``n * n_resamples`` whose weights are kept for the next interval (8 MB).
_CACHED_WEIGHTS = 1_000_000
_cached_weights = functools.lru_cache(maxsize=1)(_resample_weights)


def _interval(
    values: tuple[npt.NDArray[np.float64], ...],
    statistic: Callable[..., npt.NDArray[np.float64]],
    n_cores: int,
    seed: int,
    n_resamples: int,
    confidence: float,
) -> CohortInterval:
    """The BCa interval of ``statistic`` over patients resampled with replacement.

    ``statistic(*weighted)`` takes each of ``values`` (one entry per patient) multiplied by
    patient weights, shape ``(k, n)``, and sums over the last axis. A resample is a vector of
    integer weights (how often each patient is drawn), so every resample is summed in patient
    order, exactly like the cohort itself (weights all 1): a resample that draws each patient
    once (a permutation of the cohort, about 9 in 9999 with 9 patients) equals the estimate
    bit for bit and counts as a tie. Summing the drawn patients in draw order instead, as
    ``scipy.stats.bootstrap`` does, makes those resamples fall either side of the estimate by
    rounding, which moves the bias correction and the interval by about 1e-3 mm between
    machines. The draws are scipy's (``Generator.integers(0, n, (n_resamples, n))``) and so is
    the BCa arithmetic (Efron & Tibshirani 1993, 14.3): away from ties the two agree to rounding.
    """
    n = values[0].size
    ones = np.ones((1, n))
    estimate = float(statistic(*(v * ones for v in values))[0])
    if n < 2:
        return CohortInterval(estimate, None, None, n, n_cores, confidence, n_resamples)
    if n * n_resamples <= _CACHED_WEIGHTS:  # a report asks for ~100 intervals of one cohort
        weights = _cached_weights(seed, n, n_resamples)
    else:
        weights = _resample_weights(seed, n, n_resamples)
    theta = statistic(*(v * weights for v in values))
    alpha = (1.0 - confidence) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        # bias: the share of resamples below the estimate, ties counted half
        below = (np.count_nonzero(theta < estimate) + np.count_nonzero(theta <= estimate)) / 2
        z0 = special.ndtri(below / n_resamples)
        # acceleration, from the jackknife (each patient left out once)
        jack = statistic(*(v * (1.0 - np.eye(n)) for v in values))
        u = (n - 1) * (jack.mean() - jack)
        accel = np.sum(u**3) / n**3 / (6.0 * (np.sum(u**2) / n**2) ** 1.5)
        z = special.ndtri(np.array([alpha, 1.0 - alpha]))
        levels = special.ndtr(z0 + (z0 + z) / (1.0 - accel * (z0 + z)))
    method = "BCa"
    if not np.isfinite(levels).all():  # degenerate (e.g. every patient equal): percentiles
        levels, method = np.array([alpha, 1.0 - alpha]), "percentile"
    lo, hi = np.quantile(theta, levels)
    return CohortInterval(
        estimate, float(lo), float(hi), n, n_cores, confidence, n_resamples, method
    )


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
    return _interval((sums, counts), _pooled, int(counts.sum()), seed, n_resamples, confidence)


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

    return _interval(
        (s1, c1, s2, c2), _difference, int(c1.sum() + c2.sum()), seed, n_resamples, confidence
    )
