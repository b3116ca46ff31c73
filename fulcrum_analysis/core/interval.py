r"""The cohort mean's interval, with patients as clusters: :func:`cohort_interval`.

The cores of one patient share that patient's anatomy and fulcrum fit, so they are not
independent draws: the cohort mean's uncertainty comes from the patients. The estimate is the
pooled mean over the cores, ``r = sum_p s_p / sum_p c_p`` (``s_p`` the sum of patient p's values,
``c_p`` its number of cores): every core counts once, and a patient brings all its cores along.
Every method below treats the patients as the independent units (clusters).

Methods (:data:`INTERVAL_METHODS`; the default :data:`DEFAULT_METHOD` is the one whose measured
coverage is closest to nominal, ``python benchmarks/interval_coverage.py``):

``studentized`` (default)
    The bootstrap-t over patients: patients resampled with replacement (:data:`N_RESAMPLES`
    resamples, seeded; :mod:`fulcrum_analysis.core.bootstrap`), the interval ``[r - q_hi se,
    r - q_lo se]`` from the quantiles ``q`` of ``(r* - r) / se*`` with ``se*`` the
    cluster-robust se below computed on each resample. It corrects for the skew of the
    patient means, which the t interval cannot. With fewer than
    :data:`MIN_STUDENTIZED_PATIENTS` patients there are too few distinct resamples, and the
    interval is the t interval, named ``"t"``.
``t``
    The cluster-robust Student t interval: ``r +- t_{n-1} se`` with the linearised (delta
    method) variance of the ratio, ``se^2 = n / (n - 1) sum_p e_p^2 / (sum_p c_p)^2``,
    ``e_p = s_p - r c_p``, and ``n - 1`` degrees of freedom (n patients). When every patient
    has as many cores it *is* the t interval on the patient means (``se = sd(means) / sqrt
    n``). For a difference of two pooled means (systematic minus targeted) ``e_p`` is the
    difference of the two groups' linearised terms, each over its own ``sum c``. Exact
    arithmetic: no resampling, no seed.
``BCa``
    The bias-corrected and accelerated percentile bootstrap over patients.

On planted cohorts (1000 per cell; normal patient means, Gamma ones with a coefficient of
variation of 0.5 and of 1; 9, 20 and 30 patients of 8-22 cores) the studentized interval
covers 93.8-95.2 %, the t interval 88.6-95.7 % (too narrow when the patient means are skewed,
most with few patients) and BCa 85.5-93.1 % (too narrow everywhere: a percentile bootstrap
uses the resampled spread with no small-sample correction). The studentized interval is the
widest of the three (at 9 patients 5-30 % wider than t), which is the price of its coverage.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import stats

from fulcrum_analysis.core.checks import check_option
from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "CONFIDENCE",
    "DEFAULT_METHOD",
    "INTERVAL_METHODS",
    "MIN_STUDENTIZED_PATIENTS",
    "N_RESAMPLES",
    "CohortInterval",
    "IntervalMethod",
    "cohort_interval",
    "format_interval",
    "interval_decimals",
]

FloatArray = npt.NDArray[np.float64]
#: Bootstrap resamples of every resampled interval.
N_RESAMPLES = 9999
#: Confidence level of every cohort interval.
CONFIDENCE = 0.95


@dataclass(frozen=True)
class CohortInterval:
    """A cohort statistic with its interval.

    Attributes
    ----------
    estimate : float
        The statistic on the cohort itself (mm).
    low, high : float or None
        The interval's ends (mm); None with fewer than 2 patients. Where the cohort has no
        spread at all (every patient equal) they are the estimate.
    n_patients : int
        Patients that contributed at least one core.
    n_cores : int
        Cores pooled.
    confidence : float
        Confidence level.
    method : str
        The name of the method that made the interval, a key of :data:`INTERVAL_METHODS`
        (``"t"`` where the studentized one has too few patients, ``"percentile"`` where BCa is
        degenerate).
    n_resamples : int or None
        Bootstrap resamples; None for a method that does not resample.
    """

    estimate: float
    low: float | None
    high: float | None
    n_patients: int
    n_cores: int
    confidence: float = CONFIDENCE
    method: str = "t"
    n_resamples: int | None = None

    @property
    def interval(self) -> list[float] | None:
        """``[low, high]``, or None."""
        if self.low is None or self.high is None:
            return None
        return [self.low, self.high]

    def format_interval(self, sep: str = " to ") -> str:
        """The ends to the decimals their method supports (:func:`format_interval`)."""
        return format_interval(self.low, self.high, self.method, sep)

    def __repr__(self) -> str:
        return (
            f"CohortInterval({self.estimate:.2f} mm, {100 * self.confidence:g} % "
            f"{self.method} interval {self.format_interval()} mm, {self.n_patients} patients, "
            f"{self.n_cores} cores)"
        )

    def _repr_html_(self) -> str:
        from fulcrum_analysis._text import summary_html

        return summary_html(
            "CohortInterval",
            [
                ("estimate_mm", f"{self.estimate:.2f}"),
                (f"{100 * self.confidence:g} % interval_mm", self.format_interval()),
                ("method", self.method),
                ("patients", self.n_patients),
                ("cores", self.n_cores),
            ],
        )


def interval_decimals(method: str) -> int:
    """Decimals of mm an interval of ``method`` is shown to (:attr:`IntervalMethod.decimals`;
    1 for a name outside the registry, e.g. BCa's ``"percentile"`` fallback, also resampled)."""
    m = INTERVAL_METHODS.get(method)
    return 1 if m is None else m.decimals


def format_interval(low: float | None, high: float | None, method: str, sep: str = " to ") -> str:
    """``"low to high"`` in mm to :func:`interval_decimals` of ``method``, or ``"none"`` when
    either end is missing (None or NaN)."""
    if low is None or high is None or not (np.isfinite(low) and np.isfinite(high)):
        return "none"
    d = interval_decimals(method)
    return f"{low:.{d}f}{sep}{high:.{d}f}"


def _groups(per_patient: Sequence[npt.ArrayLike]) -> tuple[FloatArray, FloatArray]:
    sums, counts = [], []
    for p, values in enumerate(per_patient):
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if not np.isfinite(arr).all():
            raise InvalidInputError(f"cohort statistics: patient {p} has a non-finite value")
        sums.append(float(arr.sum()))
        counts.append(float(arr.size))
    return np.asarray(sums, dtype=np.float64), np.asarray(counts, dtype=np.float64)


def _wsum(w: FloatArray, v: FloatArray) -> FloatArray:
    """``sum_p w[:, p] v[p]`` per row, summed along the row as the cohort itself is (not a
    matrix product, whose order of summation depends on the shape): a resample that draws each
    patient once equals the estimate bit for bit."""
    return np.sum(w * v, axis=1)


def pooled_mean(w: FloatArray, s: FloatArray, c: FloatArray) -> FloatArray:
    """The pooled mean ``sum w s / sum w c`` per row of patient weights ``w`` (k, n), summed
    as the cohort itself is (:func:`_wsum`)."""
    return _wsum(w, s) / _wsum(w, c)


def difference(
    w: FloatArray, s1: FloatArray, c1: FloatArray, s2: FloatArray, c2: FloatArray
) -> FloatArray:
    """Pooled mean of group 1 minus that of group 2, per row of ``w``."""
    return pooled_mean(w, s1, c1) - pooled_mean(w, s2, c2)


def pooled_mean_se(w: FloatArray, s: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The pooled mean and its cluster-robust se, per row of ``w`` (k, n).

    A row is a cohort of ``m = sum w`` patients, so the small-sample factor is ``m / (m - 1)``.
    Everything comes from one matrix product of ``w`` with the patients' residuals about the
    cohort's own estimate ``r0`` (``e0 = s - r0 c``; a row's mean is ``r0 + sum w e0 / sum w
    c`` and its residuals ``e0 - (r - r0) c``): no cancellation, and a cohort without spread
    (every ``e0`` zero) has a se of exactly 0. The means agree with :func:`pooled_mean` to
    rounding (not bit for bit: BCa's ties use :func:`pooled_mean`).
    """
    r0 = float(np.sum(s) / np.sum(c))
    e0 = s - r0 * c
    mom = w @ np.stack([e0, c, e0**2, e0 * c, c**2], axis=1)
    de = mom[:, 0] / mom[:, 1]
    squares = np.maximum(mom[:, 2] - 2.0 * de * mom[:, 3] + de**2 * mom[:, 4], 0.0)
    m = w.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = m / (m - 1.0) * squares / mom[:, 1] ** 2
    return r0 + de, np.sqrt(var)


def difference_se(
    w: FloatArray, s1: FloatArray, c1: FloatArray, s2: FloatArray, c2: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Pooled mean of group 1 minus that of group 2 and its cluster-robust se, per row of ``w``
    (the groups' linearised terms subtracted patient by patient, so their covariance counts)."""
    t1, t2 = _wsum(w, c1), _wsum(w, c2)
    r1, r2 = _wsum(w, s1) / t1, _wsum(w, s2) / t2
    e = (s1 - r1[:, None] * c1) / t1[:, None] - (s2 - r2[:, None] * c2) / t2[:, None]
    m = w.sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        var = m / (m - 1.0) * np.sum(w * e**2, axis=1)
    return r1 - r2, np.sqrt(var)


@dataclass(frozen=True)
class _Statistic:
    """A cohort statistic of patient data: ``exact(w, *values)`` summed as the cohort is (the
    estimate, BCa's resamples), ``linearised(w, *values) -> (value, se)`` (t, studentized)."""

    exact: Callable[..., FloatArray]
    linearised: Callable[..., tuple[FloatArray, FloatArray]]


_POOLED = _Statistic(pooled_mean, pooled_mean_se)
_DIFFERENCE = _Statistic(difference, difference_se)


def _t(
    values: tuple[FloatArray, ...], statistic: _Statistic, confidence: float, **_: object
) -> tuple[float, float, str, int | None]:
    n = values[0].size
    r = float(statistic.exact(np.ones((1, n)), *values)[0])
    se = float(statistic.linearised(np.ones((1, n)), *values)[1][0])
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * se
    return r - half, r + half, "t", None


#: Fewer patients than this and the studentized interval is the t interval (and says so): a
#: cohort of n patients has only ``C(2n - 1, n) - n`` distinct resamples with a se (31 for 4,
#: 1 for 2), too few for the quantiles of ``(r* - r) / se*``.
MIN_STUDENTIZED_PATIENTS = 5


def _studentized(
    values: tuple[FloatArray, ...],
    statistic: _Statistic,
    confidence: float,
    *,
    seed: int,
    n_resamples: int,
) -> tuple[float, float, str, int | None]:
    from fulcrum_analysis.core.bootstrap import studentized_interval

    if values[0].size < MIN_STUDENTIZED_PATIENTS:
        return _t(values, statistic, confidence)

    lo, hi = studentized_interval(values, statistic.linearised, confidence, seed, n_resamples)
    return lo, hi, "studentized", n_resamples


def _bca(
    values: tuple[FloatArray, ...],
    statistic: _Statistic,
    confidence: float,
    *,
    seed: int,
    n_resamples: int,
) -> tuple[float, float, str, int | None]:
    from fulcrum_analysis.core.bootstrap import bca_interval

    def exact(w: FloatArray) -> FloatArray:
        return statistic.exact(w, *values)

    lo, hi, name = bca_interval(values[0].size, exact, confidence, seed, n_resamples)
    return lo, hi, name, n_resamples


@dataclass(frozen=True)
class IntervalMethod:
    """One way of making :func:`cohort_interval`'s interval.

    Attributes
    ----------
    name : str
        Its key in :data:`INTERVAL_METHODS` (the ``method`` of the interval and of
        ``summary.json``).
    description : str
        One line, as ``summary.json`` records it.
    resampled : bool
        Whether the ends come from a bootstrap (and so carry Monte Carlo error).
    decimals : int
        Decimals of mm the ends are shown to: 2 for exact arithmetic; 1 for a resampled
        method, whose ends' Monte Carlo sd is 0.03-0.06 mm at :data:`N_RESAMPLES` resamples.
    coverage : str
        What its coverage was measured to be (one sentence, shown where its intervals are).
    compute : callable
        ``(values, statistic, confidence, seed=, n_resamples=) -> (low, high, name,
        n_resamples)``.
    """

    name: str
    description: str
    resampled: bool
    decimals: int
    coverage: str
    compute: Callable[..., tuple[float, float, str, int | None]]


#: Every interval method by name (the one registry: the report, summary.json and any command
#: line choice read it).
_COVERAGE_SCRIPT = "python benchmarks/interval_coverage.py"
INTERVAL_METHODS: dict[str, IntervalMethod] = {
    m.name: m
    for m in (
        IntervalMethod(
            name="t",
            description="cluster-robust Student t with n_patients - 1 degrees of freedom (the "
            "t interval on the patient means when every patient has as many cores)",
            resampled=False,
            decimals=2,
            coverage="On planted cohorts of 9 patients this interval covers 95-96 % with normal "
            "patient means but 93 % with skewed ones (Gamma, CV 0.5) and 89 % with CV 1: too "
            f"narrow under skew ({_COVERAGE_SCRIPT}).",
            compute=_t,
        ),
        IntervalMethod(
            name="studentized",
            description="studentized (bootstrap-t) bootstrap over patients, with the "
            "cluster-robust se of the pooled mean on each resample",
            resampled=True,
            decimals=1,
            coverage="On planted cohorts of 9, 20 and 30 patients this interval covers 94-95 %, "
            f"whether the patient means are normal or skewed (Gamma, CV 0.5 or 1; "
            f"{_COVERAGE_SCRIPT}).",
            compute=_studentized,
        ),
        IntervalMethod(
            name="BCa",
            description="BCa bootstrap over patients (scipy.stats.bootstrap's draws and "
            "arithmetic, exact ties)",
            resampled=True,
            decimals=1,
            coverage="This interval is too narrow with few patients: on planted cohorts it "
            f"covers 86-89 % at 9 patients and 92-93 % at 30 ({_COVERAGE_SCRIPT}).",
            compute=_bca,
        ),
    )
}
#: The method of every interval of the report: the one whose coverage is closest to nominal.
DEFAULT_METHOD = "studentized"


def cohort_interval(
    values: Sequence[npt.ArrayLike],
    confidence: float = CONFIDENCE,
    method: str = DEFAULT_METHOD,
    *,
    minus: Sequence[npt.ArrayLike] | None = None,
    seed: int = 0,
    n_resamples: int = N_RESAMPLES,
) -> CohortInterval:
    """The pooled mean of the cores' values with its interval, patients as clusters.

    Parameters
    ----------
    values : sequence of (k_p,) array_like
        Each patient's values (e.g. ``|eps|`` at its cores, mm); patients with no value are
        left out.
    confidence : float
        Confidence level, in (0, 1).
    method : str
        A key of :data:`INTERVAL_METHODS`.
    minus : sequence of (k_p,) array_like, optional
        A second group of the same patients, in the same order: the statistic is then the
        pooled mean of ``values`` minus that of ``minus``, and only patients with values in
        both groups count (a patient's cores of both groups go together).
    seed, n_resamples : int
        Seed and resamples of a resampled method (same seed, same interval).

    Returns
    -------
    CohortInterval

    Raises
    ------
    InvalidInputError
        An unknown method, a confidence outside (0, 1), no value at all, a non-finite value,
        or groups of different lengths.

    Examples
    --------
    >>> cohort_interval([[6.0, 8.0], [5.0], [9.0, 9.5, 10.0]])
    CohortInterval(7.92 mm, 95 % t interval 3.34-12.51 mm, 3 patients, 6 cores)
    """
    check_option("method", method, INTERVAL_METHODS)
    if not 0.0 < confidence < 1.0:
        raise InvalidInputError(f"cohort interval: confidence {confidence} is not in (0, 1)")
    data: tuple[FloatArray, ...]
    if minus is None:
        s, c = _groups(values)
        used = c > 0
        if not used.any():
            raise InvalidInputError("cohort statistics: no value in any patient")
        data, statistic, n_cores = (s[used], c[used]), _POOLED, int(c.sum())
    else:
        if len(values) != len(minus):
            raise InvalidInputError(
                f"cohort difference: {len(values)} patients in the first group, {len(minus)} "
                "in the second"
            )
        s1, c1 = _groups(values)
        s2, c2 = _groups(minus)
        used = (c1 > 0) & (c2 > 0)
        if not used.any():
            raise InvalidInputError("cohort difference: no patient has values in both groups")
        data = (s1[used], c1[used], s2[used], c2[used])
        statistic, n_cores = _DIFFERENCE, int(c1[used].sum() + c2[used].sum())
    n = data[0].size
    estimate = float(statistic.exact(np.ones((1, n)), *data)[0])
    if n < 2:
        return CohortInterval(estimate, None, None, n, n_cores, confidence, method)
    if statistic.linearised(np.ones((1, n)), *data)[1][0] == 0.0:  # no spread at all
        return CohortInterval(estimate, estimate, estimate, n, n_cores, confidence, method)
    lo, hi, name, used_resamples = INTERVAL_METHODS[method].compute(
        data, statistic, confidence, seed=seed, n_resamples=n_resamples
    )
    return CohortInterval(estimate, lo, hi, n, n_cores, confidence, name, used_resamples)
