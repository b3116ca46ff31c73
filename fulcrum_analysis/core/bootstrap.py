"""The bootstrap over patients behind :func:`fulcrum_analysis.cohort_interval`'s resampled methods.

:mod:`fulcrum_analysis.core.interval` holds the interval itself (the estimate, the registry of
methods, the default t interval); this module resamples *patients* with replacement
(:data:`~fulcrum_analysis.core.interval.N_RESAMPLES` resamples, seeded): a resample is a vector
of integer weights, how often each patient is drawn, and every core of a drawn patient comes
along. :func:`bca_interval` is the BCa interval, :func:`studentized_interval` the bootstrap-t.

Why not ``scipy.stats.bootstrap``: its BCa interval agrees with :func:`bca_interval` to 3e-3 mm
and is fast enough, but (1) it sums each resample's drawn patients in draw order, so the
resamples that draw every patient once (about 9 in 9999 with 9 patients) fall either side of
the estimate by rounding and move the ends by up to 3e-3 mm between CPUs, where here they tie
the estimate exactly; (2) it has no studentized (bootstrap-t) method; (3) the weights of one
seed are counted once and shared by the ~100 intervals a report asks for. The draws and the BCa
arithmetic are scipy's, and a test checks the two agree where no resample ties.

With few patients BCa (like any percentile bootstrap) is too narrow: it covers 85-93 % on
planted cohorts of 9-30 patients (``python benchmarks/interval_coverage.py``), which is why it is
not the default.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from scipy import special

__all__ = ["bca_interval", "resample_weights", "studentized_interval"]

FloatArray = npt.NDArray[np.float64]


def _resample_weights(seed: int, n: int, n_resamples: int) -> FloatArray:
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


def resample_weights(seed: int, n: int, n_resamples: int) -> FloatArray:
    """:func:`_resample_weights`, kept for the next call when small (a report asks for ~100
    intervals of one cohort). Read-only."""
    if n * n_resamples <= _CACHED_WEIGHTS:
        return _cached_weights(seed, n, n_resamples)
    return _resample_weights(seed, n, n_resamples)


def bca_interval(
    n: int,
    statistic: Callable[[FloatArray], FloatArray],
    confidence: float,
    seed: int,
    n_resamples: int,
) -> tuple[float, float, str]:
    """The BCa interval of ``statistic`` over ``n`` patients resampled with replacement.

    ``statistic(w)`` takes patient weights ``(k, n)`` and returns one value per row; it must sum
    each row in patient order, exactly like the cohort itself (weights all 1), so that a
    resample that draws each patient once equals the estimate bit for bit and counts as a tie
    (half below, half above). The BCa arithmetic is scipy's (Efron & Tibshirani 1993, 14.3).

    Returns
    -------
    low, high : float
    method : str
        ``"BCa"``, or ``"percentile"`` where BCa is degenerate (every resample on one side).
    """
    estimate = float(statistic(np.ones((1, n)))[0])
    theta = statistic(resample_weights(seed, n, n_resamples))
    alpha = (1.0 - confidence) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        # bias: the share of resamples below the estimate, ties counted half
        below = (np.count_nonzero(theta < estimate) + np.count_nonzero(theta <= estimate)) / 2
        z0 = special.ndtri(below / n_resamples)
        # acceleration, from the jackknife (each patient left out once)
        jack = statistic(1.0 - np.eye(n))
        u = (n - 1) * (jack.mean() - jack)
        accel = np.sum(u**3) / n**3 / (6.0 * (np.sum(u**2) / n**2) ** 1.5)
        z = special.ndtri(np.array([alpha, 1.0 - alpha]))
        levels = special.ndtr(z0 + (z0 + z) / (1.0 - accel * (z0 + z)))
    method = "BCa"
    if not np.isfinite(levels).all():  # degenerate: percentiles
        levels, method = np.array([alpha, 1.0 - alpha]), "percentile"
    lo, hi = np.quantile(theta, levels)
    return float(lo), float(hi), method


def studentized_interval(
    values: tuple[FloatArray, ...],
    linearised: Callable[..., tuple[FloatArray, FloatArray]],
    confidence: float,
    seed: int,
    n_resamples: int,
) -> tuple[float, float]:
    """The studentized (bootstrap-t) interval over patients resampled with replacement.

    ``linearised(w, *values)`` gives the statistic and its se per row of weights ``w``. The
    interval is ``[r - q_hi se, r - q_lo se]`` with ``q`` the quantiles of ``(r* - r) / se*``;
    resamples whose se is 0 (one patient drawn n times) have no t and are left out.
    """
    n = values[0].size
    r, se = linearised(np.ones((1, n)), *values)
    r_star, se_star = linearised(resample_weights(seed, n, n_resamples), *values)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_star = (r_star - r[0]) / se_star
    t_star = t_star[np.isfinite(t_star)]
    alpha = (1.0 - confidence) / 2.0
    q_lo, q_hi = np.quantile(t_star, [alpha, 1.0 - alpha])
    return float(r[0] - q_hi * se[0]), float(r[0] - q_lo * se[0])
