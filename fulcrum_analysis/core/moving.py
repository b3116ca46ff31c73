"""The moving fulcrum: the least-squares fulcrum of a sliding window of samples, in O(n).

Every window's normal equations (docs/models/fulcrum.md) are sums over its samples::

    S = sum P_i = n_w I - sum u_i u_i^T      b = sum P_i (W_i - c)      q = sum |P_i (W_i - c)|^2

so with prefix (running) sums of ``u u^T``, ``P (W - c)`` and ``|P (W - c)|^2`` each window costs
O(1) whatever its length, and the whole trajectory O(n). The fulcrum of the window is
``A = c + S^-1 b``, its residual sum of squares ``q - (A - c) . b`` and its covariance
``sigma^2 S^-1`` with ``sigma^2 = rss / (2 n_w - 3)``, exactly as :func:`~.fulcrum.fit_fulcrum`.

Serial correlation: the residual vectors ``r_i = P_i (A - W_i)`` of successive samples are nearly
equal in a real recording, so ``sigma^2 S^-1`` (which treats them as independent) is far too
small. Each window also gets the lag-1 autocorrelation of its residual vectors and the covariance
with an AR(1) effective sample size (:func:`~.fulcrum.effective_lines`, the same formula as
:attr:`~.fulcrum.FulcrumFit.cov_serial_mm2`). With ``x = A - c`` and ``p_i = P_i (W_i - c)``,
``r_i = P_i x - p_i`` and the sum over a window's successive pairs is::

    sum r_i . r_(i+1) = x^T M x - x . v + s
    M = sum sym(P_i P_(i+1))    v = sum (P_i p_(i+1) + P_(i+1) p_i)    s = sum p_i . p_(i+1)

so it costs ten more running sums (over pairs) and stays O(n).

Lateral and axial motion: a probe pivoting by a few degrees determines A badly along its own
axis, so a window's estimate wanders along it by centimetres. The travel and span of the moving
fulcrum are therefore reported in the plane perpendicular to the session's mean probe axis
(``lateral_travel_mm``, ``lateral_span_mm``: the primary numbers), with the along-axis extent
apart (``axial_span_mm``); ``travel_mm`` and ``span_mm`` are the 3D ones, which mostly measure the
along-axis wander.

Cancellation: a difference of two prefix sums loses about ``eps * |prefix|``. Two things keep that
small: the reference point ``c`` is the session's own fulcrum (so ``P_i (W_i - c)`` is the line's
offset from the fulcrum, millimetres, not the wrist's distance from the robot base), and the prefix
sums restart at every chunk of a few windows' length, so they never grow with the session's
length. The result equals refitting every window independently to far better than 1e-6 mm (the
test suite checks it); chunking also bounds the memory and drives the progress callback.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core import checks
from fulcrum_analysis.core.checks import AT_LEAST_ONE, POSITIVE, Range, check_option
from fulcrum_analysis.core.fulcrum import MAX_CONDITION, MIN_LINES, effective_lines, fit_fulcrum
from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError

__all__ = [
    "DEFAULT_MIN_SPREAD_DEG",
    "FulcrumTrajectory",
    "diameter_mm",
    "mean_axis",
    "track_fulcrum",
    "track_fulcrum_forgetting",
]

# upper-triangle entries of u u^T, in this order: xx xy xz yy yz zz
_IU = np.triu_indices(3)
_IDENTITY6 = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 1.0])

#: Default least RMS angular spread of the axes of a window, degrees (see :func:`track_fulcrum`).
DEFAULT_MIN_SPREAD_DEG = 1.0


def _spread2(min_spread_deg: float) -> float:
    """``sin^2`` of the least spread; ``lambda_min / n`` is the mean ``sin^2`` about the axis."""
    check_option("min_spread_deg", min_spread_deg, Range(0.0, 90.0))
    return float(np.sin(np.radians(min_spread_deg)) ** 2)


def _sym3_inverse(s6: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(k, 3, 3) inverses of symmetric 3x3 matrices given as (k, 6) upper triangles.

    The adjugate over the determinant, vectorised: a batched LAPACK call costs far more per
    3x3 matrix than these few elementwise products. Its relative error grows like
    ``eps * condition``, i.e. below 1e-8 up to the condition limit.
    """
    a, b, c, d, e, f = s6.T
    c11 = d * f - e * e
    c12 = c * e - b * f
    c13 = b * e - c * d
    det = a * c11 + b * c12 + c * c13
    out = np.empty((s6.shape[0], 3, 3))
    out[:, 0, 0] = c11
    out[:, 0, 1] = out[:, 1, 0] = c12
    out[:, 0, 2] = out[:, 2, 0] = c13
    out[:, 1, 1] = a * f - c * c
    out[:, 1, 2] = out[:, 2, 1] = b * c - a * e
    out[:, 2, 2] = a * d - b * b
    out /= det[:, None, None]
    return out


def _full3(f: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(k, 3, 3) matrices from (k, 6) symmetric upper triangles; (k, 3, 3) as they are."""
    if f.ndim == 3:
        return f
    out = np.empty((f.shape[0], 3, 3))
    out[:, _IU[0], _IU[1]] = f
    out[:, _IU[1], _IU[0]] = f
    return out


def _sym3_extreme_eigenvalues(
    s6: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Smallest and largest eigenvalues of symmetric 3x3 matrices ((k, 6) upper triangles).

    Closed form (trigonometric solution of the characteristic cubic), then two Newton steps on
    the cubic for the smallest one. Near a repeated eigenvalue the trigonometric form is only
    accurate to about ``sqrt(eps)`` (1e-8 relative); the Newton steps bring the smallest,
    which is simple whenever the matrix is badly conditioned, to about ``eps * condition``
    relative. 1e-8 on a condition number is far below what the validity test can notice.
    """
    a, b, c, d, e, f = s6.T
    q = (a + d + f) / 3.0
    off = b * b + c * c + e * e
    p = np.sqrt(((a - q) ** 2 + (d - q) ** 2 + (f - q) ** 2 + 2.0 * off) / 6.0)
    safe = np.where(p > 0, p, 1.0)
    ba, bd, bf = (a - q) / safe, (d - q) / safe, (f - q) / safe
    bb, bc, be = b / safe, c / safe, e / safe
    det_b = ba * (bd * bf - be * be) - bb * (bb * bf - be * bc) + bc * (bb * be - bd * bc)
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    hi = np.where(p > 0, q + 2.0 * p * np.cos(phi), q)
    lo = np.where(p > 0, q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0), q)
    # characteristic polynomial l^3 - tr l^2 + c2 l - det
    tr = 3.0 * q
    c2 = (a * d - b * b) + (a * f - c * c) + (d * f - e * e)
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    for _ in range(2):
        val = ((lo - tr) * lo + c2) * lo - det
        slope = (3.0 * lo - 2.0 * tr) * lo + c2
        ok = slope > 1e-12 * hi * hi  # a simple root: Newton is safe
        lo = np.where(ok, lo - val / np.where(ok, slope, 1.0), lo)
    return lo, hi


@dataclass(frozen=True, eq=False)
class FulcrumTrajectory:
    """Fulcrum of a sliding window along a session.

    One row per window, in time order; only complete windows are reported (the first one ends
    ``window_s`` after the first sample, or at sample ``window_n - 1``).

    Attributes
    ----------
    t_s : (m,) float64
        Time of each window's last sample, s (when the estimate becomes available on line).
    t_mid_s : (m,) float64
        Mean time of each window's samples, s (where a centred estimate belongs).
    end_index : (m,) intp
        Index of each window's last sample.
    n_lines : (m,) intp
        Samples in each window.
    fulcrum_mm : (m, 3) float64
        Window fulcrum, mm (NaN where not ``valid``).
    cov_mm2 : (m, 3, 3) float64
        Its covariance for independent line noise, ``sigma^2 S^-1``, mm^2 (NaN where not
        ``valid``). Far too small when the residuals are serially correlated (any recording at
        a high sample rate): see ``cov_serial_mm2``. Built from ``cov_factor`` on first use.
    cov_serial_mm2 : (m, 3, 3) float64
        Its covariance allowing for serially correlated residuals (AR(1) effective sample
        size, see the module docstring), mm^2 (NaN where not ``valid``). The honest one.
        Built from ``cov_factor`` on first use.
    cov_factor : (m, 6) or (m, 3, 3) float64
        What the two covariances share, ``S^-1`` (the sandwich for
        :func:`track_fulcrum_forgetting`), per unit line variance; (m, 6) holds a symmetric
        matrix as its upper triangle (xx xy xz yy yz zz). Stored once instead of two (m, 3, 3)
        covariances: ``cov_mm2 = sigma2_mm2 * cov_factor``, ``cov_serial_mm2 =
        sigma2_serial_mm2 * cov_factor``.
    sigma2_mm2, sigma2_serial_mm2 : (m,) float64
        Line variance of each window, iid and allowing for serial correlation, mm^2 (NaN where
        not ``valid``).
    lag1_autocorrelation : (m,) float64
        Lag-1 autocorrelation of each window's residual vectors, clipped to [0, 1] (NaN where
        not ``valid``).
    n_effective : (m,) float64
        Effective number of independent lines of each window, ``n (1 - rho) / (1 + rho)``
        clipped to [2, n] (NaN where not ``valid``).
    sigma_mm : (m,) float64
        Per-component line noise estimated in each window, mm (``sqrt(sigma2_mm2)``).
    condition_number : (m,) float64
        ``lambda_max / lambda_min`` of each window's ``sum P_i``.
    valid : (m,) bool
        Windows with at least 3 lines, a condition number below the limit, and axes that spread
        by at least ``min_spread_deg`` (see :func:`track_fulcrum`).
    window_s : float or None
        Window length in time, s (if the window was given in time).
    window_n : int or None
        Window length in samples (if the window was given in samples).
    step : int
        A window was evaluated every ``step`` samples.
    mean_axis : (3,) float64
        Unit mean probe axis of the session: the direction that separates the axial from the
        lateral motion of the fulcrum.
    time_constant_s : float or None
        Forgetting time constant, s, for :func:`track_fulcrum_forgetting` (then ``n_lines`` counts
        every sample so far, and ``t_mid_s`` is the weighted mean time).
    min_spread_deg : float
        The least angular spread of the axes for a valid window, degrees.
    """

    t_s: npt.NDArray[np.float64]
    t_mid_s: npt.NDArray[np.float64]
    end_index: npt.NDArray[np.intp]
    n_lines: npt.NDArray[np.intp]
    fulcrum_mm: npt.NDArray[np.float64]
    cov_factor: npt.NDArray[np.float64]
    sigma2_mm2: npt.NDArray[np.float64]
    sigma2_serial_mm2: npt.NDArray[np.float64]
    condition_number: npt.NDArray[np.float64]
    valid: npt.NDArray[np.bool_]
    window_s: float | None
    window_n: int | None
    step: int
    lag1_autocorrelation: npt.NDArray[np.float64]
    n_effective: npt.NDArray[np.float64]
    mean_axis: npt.NDArray[np.float64]
    time_constant_s: float | None = None
    min_spread_deg: float = DEFAULT_MIN_SPREAD_DEG

    @property
    def m(self) -> int:
        """Number of windows."""
        return int(self.t_s.shape[0])

    @property
    def sigma_mm(self) -> npt.NDArray[np.float64]:
        """(m,) per-component line noise of each window, mm (NaN where not ``valid``)."""
        return np.sqrt(self.sigma2_mm2)

    @functools.cached_property
    def cov_mm2(self) -> npt.NDArray[np.float64]:
        """(m, 3, 3) covariance for independent line noise, mm^2 (see the class docstring)."""
        return self.sigma2_mm2[:, None, None] * _full3(self.cov_factor)

    @functools.cached_property
    def cov_serial_mm2(self) -> npt.NDArray[np.float64]:
        """(m, 3, 3) covariance allowing for serial correlation, mm^2 (class docstring)."""
        return self.sigma2_serial_mm2[:, None, None] * _full3(self.cov_factor)

    @property
    def sd_serial_mm(self) -> npt.NDArray[np.float64]:
        """(m, 3) standard deviation of each coordinate from ``cov_serial_mm2``, mm."""
        f = self.cov_factor
        out = np.empty((f.shape[0], 3))
        for j, c in enumerate((0, 3, 5)):  # the diagonal, without copying it first
            diag = f[:, c] if f.ndim == 2 else f[:, j, j]
            np.multiply(self.sigma2_serial_mm2, diag, out=out[:, j])
        np.clip(out, 0.0, None, out=out)
        return np.sqrt(out, out=out)

    @property
    def determined(self) -> bool:
        """True when at least two valid estimates lie one window apart.

        Otherwise the fulcrum's motion was not determined and every travel and span below is
        NaN (not 0: no window saying the fulcrum stood still).
        """
        return bool(self._spaced().shape[0] >= 2)

    @property
    def travel_mm(self) -> float:
        """3D path length of the fulcrum, mm, through estimates one window apart.

        Consecutive overlapping windows differ by noise only; summing their steps would add up
        that noise, so the path is taken through windows that do not overlap. Mostly the
        wander along the probe axis, which the windows determine badly: see
        :attr:`lateral_travel_mm`.
        """
        return _path_length(self._spaced())

    @property
    def span_mm(self) -> float:
        """3D largest distance between two estimates one window apart or more, mm.

        Includes the along-axis wander; see :attr:`lateral_span_mm` and :attr:`axial_span_mm`.
        """
        pts = self._spaced()
        return diameter_mm(pts) if pts.shape[0] >= 2 else float("nan")

    @property
    def lateral_travel_mm(self) -> float:
        """Path length as :attr:`travel_mm`, perpendicular to ``mean_axis``, mm."""
        return _path_length(self._lateral(self._spaced()))

    @property
    def lateral_span_mm(self) -> float:
        """Largest distance as :attr:`span_mm`, perpendicular to ``mean_axis``, mm.

        The well-determined part of the fulcrum's motion: how far it moved sideways.
        """
        pts = self._spaced()
        return diameter_mm(self._lateral(pts)) if pts.shape[0] >= 2 else float("nan")

    @property
    def axial_span_mm(self) -> float:
        """Range of the estimates (one window apart) along ``mean_axis``, mm.

        The direction a pivoting probe determines worst: mostly estimation wander.
        """
        along = self._spaced() @ self.mean_axis
        return float(along.max() - along.min()) if along.size > 1 else float("nan")

    def _lateral(self, pts: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        m = self.mean_axis
        return pts - np.outer(pts @ m, m)

    def _spaced(self) -> npt.NDArray[np.float64]:
        """Valid estimates about one window length apart (so their noise is independent)."""
        idx = np.flatnonzero(self.valid)
        if idx.size == 0:
            return np.zeros((0, 3))
        ends = self.end_index[idx]
        if self.time_constant_s is not None:  # weights fall to 5% in three time constants
            dt = float(np.median(np.diff(self.t_s))) / self.step if self.m > 1 else 1.0
            width = max(1, round(3.0 * self.time_constant_s / dt))
        else:
            width = int(np.median(self.n_lines[idx]))
        # first valid window, then the first valid window ending >= one width later, and so on
        picks = [0]
        target = ends[0] + width
        while True:
            k = int(np.searchsorted(ends, target))
            if k >= idx.size:
                break
            picks.append(k)
            target = ends[k] + width
        return self.fulcrum_mm[idx[np.asarray(picks)]]


def _path_length(pts: npt.NDArray[np.float64]) -> float:
    if pts.shape[0] < 2:
        return float("nan")  # not determined
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


#: Points :func:`diameter_mm` compares pairwise (plus the extreme point of each coordinate).
DIAMETER_POINTS = 2000


def diameter_mm(points_mm: npt.ArrayLike) -> float:
    """Largest distance between two points of a path (its diameter), mm.

    Parameters
    ----------
    points_mm : (m, 3) float
        A path (a fulcrum trajectory), mm.

    Exact pairwise distances on at most :data:`DIAMETER_POINTS` evenly spread points plus the
    extreme point of each coordinate, so a slow, smooth path loses nothing to the subsampling
    and the cost stays bounded on a million-sample trajectory. The pairs are compared by
    :func:`scipy.spatial.distance.pdist` (no (m, m, 3) temporary: a tenth of the time of
    broadcasting), and the few within 1e-9 of the largest are measured again by the
    difference of their coordinates, so that the result is the same to the last bit whichever
    way the library sums the squares.
    """
    pts = np.asarray(points_mm, dtype=np.float64)
    m = pts.shape[0]
    if m < 2:
        return 0.0
    idx = np.linspace(0, m - 1, min(m, DIAMETER_POINTS)).astype(np.intp)
    extremes = np.concatenate([np.argmin(pts, axis=0), np.argmax(pts, axis=0)])
    sub = pts[np.unique(np.concatenate([idx, extremes]))]
    from scipy.spatial.distance import pdist  # on first use: not on the CLI's start-up path

    d2 = pdist(sub, "sqeuclidean")
    largest = float(d2.max())
    if not largest > 0.0:  # every point the same (0), or NaN among them (NaN)
        return float(np.sqrt(largest))
    i, j = _condensed_pairs(np.flatnonzero(d2 >= largest * (1.0 - 1e-9)), sub.shape[0])
    diff = sub[i] - sub[j]
    return float(np.sqrt(np.einsum("ij,ij->i", diff, diff).max()))


def _condensed_pairs(
    k: npt.NDArray[np.intp], n: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """The pairs ``(i, j)``, ``i < j``, at positions ``k`` of a condensed distance matrix of
    ``n`` points (the order of :func:`scipy.spatial.distance.pdist`)."""
    kk = np.asarray(k, dtype=np.int64)
    i = n - 2 - np.floor(np.sqrt(-8 * kk + 4 * n * (n - 1) - 7) / 2.0 - 0.5).astype(np.int64)
    j = kk + i + 1 - n * (n - 1) // 2 + (n - i) * ((n - i) - 1) // 2
    return i, j


def mean_axis(axis: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """(3,) unit mean of (n, 3) unit probe axes: the direction of a session's probe."""
    m = np.asarray(axis, dtype=np.float64).mean(axis=0)
    norm = float(np.linalg.norm(m))
    return m / norm if norm > 0 else np.array([0.0, 0.0, 1.0])


def _pair_terms(
    u: npt.NDArray[np.float64], p: npt.NDArray[np.float64], out: npt.NDArray[np.float64]
) -> None:
    """Write into ``out`` (k - 1, 10) the terms of successive pairs of the k samples:
    sym(P_i P_(i+1)) (6), P_i p_(i+1) + P_(i+1) p_i (3), p_i . p_(i+1).

    ``P_i P_(i+1) = I - u_i u_i^T - u_(i+1) u_(i+1)^T + (u_i . u_(i+1)) u_i u_(i+1)^T``, entry by
    entry of the upper triangle (no (k, 3, 3) temporaries).
    """
    a, b = u[:-1], u[1:]
    pa, pb = p[:-1], p[1:]
    half_c = 0.5 * np.einsum("ij,ij->i", a, b)
    ai, aj, bi, bj = a[:, _IU[0]], a[:, _IU[1]], b[:, _IU[0]], b[:, _IU[1]]
    out[:, 0:6] = ((_IDENTITY6 - ai * aj) - bi * bj) + half_c[:, None] * (ai * bj + bi * aj)
    out[:, 6:9] = (
        pb
        - a * np.einsum("ij,ij->i", a, pb)[:, None]
        + pa
        - b * np.einsum("ij,ij->i", b, pa)[:, None]
    )
    out[:, 9] = np.einsum("ij,ij->i", pa, pb)


def _lag1_sum(pair: npt.NDArray[np.float64], x: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``sum r_i . r_(i+1) = x^T M x - x . v + s`` from the (k, 10) summed pair terms."""
    m6 = pair[:, 0:6]
    xmx = (
        m6[:, 0] * x[:, 0] ** 2
        + m6[:, 3] * x[:, 1] ** 2
        + m6[:, 5] * x[:, 2] ** 2
        + 2.0
        * (
            m6[:, 1] * x[:, 0] * x[:, 1]
            + m6[:, 2] * x[:, 0] * x[:, 2]
            + m6[:, 4] * x[:, 1] * x[:, 2]
        )
    )
    return xmx - np.einsum("ki,ki->k", x, pair[:, 6:9]) + pair[:, 9]


def _first_end(t_s: npt.NDArray[np.float64], window_s: float | None, window_n: int | None) -> int:
    """Index of the last sample of the first complete window."""
    if window_n is not None:
        return window_n - 1
    assert window_s is not None
    return int(np.searchsorted(_ns_from_start(t_s), checks.to_ns(window_s), side="left"))


def _window_starts(
    t_s: npt.NDArray[np.float64],
    ends: npt.NDArray[np.intp],
    window_s: float | None,
    window_n: int | None,
) -> npt.NDArray[np.intp]:
    """Start index of the window ending at each of ``ends``."""
    if window_n is not None:
        return np.maximum(ends - window_n + 1, 0)
    assert window_s is not None
    # samples with t_end - window_s < t <= t_end, in integer ns as the stamps were recorded
    t_ns = _ns_from_start(t_s)
    return np.searchsorted(t_ns, t_ns[ends] - checks.to_ns(window_s), side="right").astype(np.intp)


def _ns_from_start(t_s: npt.NDArray[np.float64]) -> npt.NDArray[np.int64]:
    """The times since the first, in integer ns: a window's edge compares stamps, not the
    seconds they round to (a sample exactly one window from another is inside it, whatever
    float arithmetic would make of ``t_end - window_s``)."""
    return checks.to_ns(t_s - t_s[0])


#: Samples whose running sums the sliding tracker adds at once, and windows it solves at once
#: (at most; a session shorter than 16 blocks gets blocks of a sixteenth of it, at least
#: :data:`LEAST_BLOCK`, so that what a block holds follows the session's length).
BLOCK_SAMPLES = 1 << 11
BLOCK_WINDOWS = 1 << 12
LEAST_BLOCK = 1 << 8


class _RunningSums:
    """Running sums of one chunk's per-sample and per-pair terms, computed block by block.

    Row ``r`` (a sample index, ``lo <= r``) holds the sums over the samples ``lo .. r - 1``
    of the 11 sample terms (``u u^T`` (6), ``p`` (3), ``|p|^2``, ``t - t0``) and over the
    pairs ``(i, i + 1)``, ``lo <= i < r``, of the 10 pair terms (:func:`_pair_terms`). Only the
    rows the next windows need are kept: a window's length plus a block, not the whole chunk,
    in one buffer of ``capacity`` rows (the rows still needed are moved to its start; it grows
    only if a call needs more). The rows are the running (prefix) sums of the whole chunk,
    added in the same order (one carry row, then ``cumsum``), so the window sums do not depend
    on the block size.

    ``axis`` is the caller's (not normalised) axes: a block of them is normalised as
    :func:`~.checks.unit_axes` does (the same operations, row by row), so that the tracker
    holds no normalised copy of every axis.
    """

    def __init__(
        self,
        t: npt.NDArray[np.float64],
        wrist: npt.NDArray[np.float64],
        axis: npt.NDArray[np.float64],
        ref: npt.NDArray[np.float64],
        t0: float,
        lo: int,
        end: int,
        block: int,
        capacity: int,
    ) -> None:
        self.t, self.wrist, self.axis, self.ref, self.t0 = t, wrist, axis, ref, t0
        self.first = self.last = lo  # rows held: first .. last
        self.end = end  # the last row the chunk needs
        self.block = block
        self.buf = np.zeros((max(capacity, 1), 21))  # row lo: nothing summed yet
        self.off = 0  # where row ``first`` is in ``buf``
        self.rows = self.buf[:1]

    def upto(self, first: int, last: int) -> npt.NDArray[np.float64]:
        """Rows ``first .. last`` (``first`` >= the previous call's, ``last`` too) as a view
        (valid until the next call)."""
        while self.last < last:
            self._extend(first, min(self.last + self.block, self.end))
        return self.rows[first - self.first : last - self.first + 1]

    def _extend(self, first: int, last: int) -> None:
        """Add the rows ``self.last + 1 .. last``; drop those before ``first``."""
        a, n = self.last, self.t.shape[0]
        hi = min(last + 1, n)  # one sample more for the pair (last - 1, last)
        raw = self.axis[a:hi]
        uu = checks.normalised(raw)
        d = self.wrist[a:hi] - self.ref
        p = d - uu * np.einsum("ij,ij->i", uu, d)[:, None]
        k = last - a
        first = min(first, last)  # rows before ``first`` are not needed; ``last`` is the carry
        keep = first if first <= a else a  # the held rows still needed: keep .. a (>= the carry)
        src, j = self.off + keep - self.first, a - keep + 1
        buf = self.buf
        if j + k > buf.shape[0] or 0 < 64 * src < j:  # too small, or a long move of a few rows
            buf = np.empty((max(j + k, buf.shape[0]), 21))
            buf[:j] = self.buf[src : src + j]
        else:
            for i in range(0, j if src else 0, max(src, 1)):  # to the start, never overlapping
                w = min(src, j - i)
                buf[i : i + w] = buf[src + i : src + i + w]
        new = buf[j - 1 : j + k]  # row a, then the rows a + 1 .. last
        new[1:, 0:6] = uu[:k, _IU[0]] * uu[:k, _IU[1]]
        new[1:, 6:9] = p[:k]
        new[1:, 9] = np.einsum("ij,ij->i", p[:k], p[:k])
        new[1:, 10] = self.t[a:last] - self.t0
        new[hi - a :, 11:] = 0.0  # no pair past the last sample (never used)
        _pair_terms(uu, p, new[1 : hi - a, 11:])
        np.cumsum(new, axis=0, out=new)
        self.buf = buf
        self.off = first - keep  # 0, or row ``first`` past the carry row a
        self.rows = buf[self.off : j + k]
        self.first, self.last = first, last


@fill_doc
def track_fulcrum(
    t_s: npt.ArrayLike,
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    *,
    window_s: float | None = None,
    window_n: int | None = None,
    step: int = 1,
    max_condition: float = MAX_CONDITION,
    min_spread_deg: float = DEFAULT_MIN_SPREAD_DEG,
    progress: Callable[[int, int], None] | None = None,
    trusted: bool = False,
) -> FulcrumTrajectory:
    """Least-squares fulcrum of a trailing window ending at every ``step``-th sample, in O(n).

    Parameters
    ----------
    %(times_s)s
    %(wrist_mm)s
    %(axis)s
    window_s : float, optional
        Window length in time, s: the window ending at sample k holds the samples with
        ``t_k - window_s < t <= t_k``. Give exactly one of ``window_s`` and ``window_n``.
    window_n : int, optional
        Window length in samples (>= 3).
    step : int
        Evaluate a window every ``step`` samples (1: at every sample).
    max_condition : float
        Windows whose ``sum P_i`` has a larger condition number are marked invalid.
    min_spread_deg : float
        Windows whose axes spread less than this are marked invalid: the RMS angle of the axes
        about their weakest direction, ``asin(sqrt(lambda_min / n))``, must reach it. A probe
        held still (locked for a core) spans almost a single line; its "fulcrum" is then set by
        sub-millimetre tissue drift along the probe and wanders by centimetres, with a small
        covariance because the model fits such data well. 1 degree keeps every window in which
        the probe really pivots. 0 disables the test.
    progress : callable, optional
        Called as ``progress(done, total)`` in samples as the chunks are processed.
    %(trusted)s

    Returns
    -------
    FulcrumTrajectory

    Raises
    ------
    InvalidInputError
        Bad shapes, NaN, unordered times, a bad window, or a window longer than the data.
    """
    u_in = np.asarray(axis, dtype=np.float64)
    wrist, u = checks.lines(wrist_mm, u_in, trusted=trusted)
    n = wrist.shape[0]
    t = checks.times("t_s", t_s, n, trusted=trusted)
    if not trusted:
        if n > 1 and (np.diff(t) <= 0).any():
            i = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            raise InvalidInputError(f"t_s is not strictly increasing at sample {i}")
    if (window_s is None) == (window_n is None):
        raise InvalidInputError("track_fulcrum: give exactly one of window_s and window_n")
    if window_n is not None:
        check_option("window_n", window_n, Range(MIN_LINES, integer=True))
    if window_s is not None:
        check_option("window_s", window_s, POSITIVE)
    check_option("step", step, AT_LEAST_ONE)
    min_spread2 = _spread2(min_spread_deg)
    wn = None if window_n is None else int(window_n)
    ws = None if window_s is None else float(window_s)
    first = _first_end(t, ws, wn) if n else 0
    if n == 0 or first >= n:
        dur = float(t[-1] - t[0]) if n else 0.0
        what = f"window_s={ws:g} s" if ws is not None else f"window_n={wn}"
        raise InvalidInputError(
            f"{what} is longer than the data ({n} samples over {dur:.6g} s): "
            "choose a shorter window"
        )
    ends = np.arange(first, n, int(step), dtype=np.intp)
    m = ends.size

    try:  # reference point: the session's fulcrum (keeps the sums small), else the mean wrist;
        # the arrays are checked above (or trusted): only the fit's normalisation of u remains
        ref = fit_fulcrum(wrist, u, max_condition=max_condition, trusted=True).fulcrum_mm
    except FulcrumAnalysisError:
        ref = wrist.mean(axis=0)
    t0 = float(t[0])
    session_axis = mean_axis(u)
    del u  # the blocks normalise their own axes (_RunningSums)

    # every output is written once, block by block, into its final storage
    fulcrum = np.full((m, 3), np.nan)
    factor = np.empty((m, 6))
    sigma2 = np.full(m, np.nan)
    sigma2_serial = np.full(m, np.nan)
    rho = np.full(m, np.nan)
    n_eff = np.full(m, np.nan)
    cond = np.full(m, np.inf)
    valid = np.zeros(m, dtype=bool)
    n_lines = ends - _window_starts(t, ends, ws, wn) + 1
    t_mid = np.empty(m)

    def solve(k0: int, k1: int, sums: _RunningSums) -> None:
        """The windows ``k0 .. k1 - 1``, written into the outputs."""
        e = ends[k0:k1]
        s = e - n_lines[k0:k1] + 1
        lo = int(s[0])
        rows = sums.upto(lo, int(e[-1]) + 1)
        win = rows[e - lo + 1, :11] - rows[s - lo, :11]  # (k, 11): sums over each window
        pwin = rows[e - lo, 11:] - rows[s - lo, 11:]  # a window [s, e] holds pairs s .. e - 1
        cnt = n_lines[k0:k1].astype(np.float64)
        # S = cnt I - sum u u^T, as its 6 upper-triangle entries (xx xy xz yy yz zz)
        s6 = -win[:, 0:6]
        s6[:, 0] += cnt
        s6[:, 3] += cnt
        s6[:, 5] += cnt
        b = win[:, 6:9]
        lo_ev, hi_ev = _sym3_extreme_eigenvalues(s6)
        ok = (
            (cnt >= MIN_LINES)
            & (lo_ev * max_condition >= hi_ev)
            & (hi_ev > 0)
            & (lo_ev >= min_spread2 * cnt)
        )
        inv = _sym3_inverse(np.where(ok[:, None], s6, _IDENTITY6))
        x = np.einsum("kij,kj->ki", inv, b)
        rss = np.clip(win[:, 9] - np.einsum("ki,ki->k", x, b), 0.0, None)
        s2 = rss / np.maximum(2.0 * cnt - 3.0, 1.0)
        r1, ne = effective_lines(_lag1_sum(pwin, x), rss, cnt)
        s2_serial = rss / np.maximum(2.0 * ne - 3.0, 1.0)
        sl = slice(k0, k1)
        fulcrum[sl] = np.where(ok[:, None], ref + x, np.nan)
        factor[sl] = inv[:, _IU[0], _IU[1]]
        sigma2[sl] = np.where(ok, s2, np.nan)
        sigma2_serial[sl] = np.where(ok, s2_serial, np.nan)
        rho[sl] = np.where(ok, r1, np.nan)
        n_eff[sl] = np.where(ok, ne, np.nan)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond[sl] = np.where(lo_ev > 0, hi_ev / lo_ev, np.inf)
        valid[sl] = ok
        t_mid[sl] = t0 + win[:, 10] / cnt

    longest = int(n_lines.max())
    per_chunk = max(max(8 * longest, 1 << 16) // int(step), 1)  # the running sums restart
    short = max(n // 16, LEAST_BLOCK)  # blocks in proportion to a short session
    samples, windows = min(BLOCK_SAMPLES, short), min(BLOCK_WINDOWS, short)
    per_block = max(windows // int(step), 1)
    # rows one block of windows needs: its first window, the ends of the others, one block
    held = longest + per_block * int(step) + samples + 2
    for c0 in range(0, m, per_chunk):
        c1 = min(c0 + per_chunk, m)
        start, end = int(ends[c0] - n_lines[c0] + 1), int(ends[c1 - 1]) + 1
        sums = _RunningSums(
            t, wrist, u_in, ref, t0, start, end, samples, min(held, end - start + 1)
        )
        for k0 in range(c0, c1, per_block):
            solve(k0, min(k0 + per_block, c1), sums)
        del sums
        if progress is not None:
            progress(int(ends[c1 - 1]) + 1, n)
    return FulcrumTrajectory(
        t_s=t[ends],
        t_mid_s=t_mid,
        end_index=ends,
        n_lines=n_lines,
        fulcrum_mm=fulcrum,
        cov_factor=factor,
        sigma2_mm2=sigma2,
        sigma2_serial_mm2=sigma2_serial,
        condition_number=cond,
        valid=valid,
        window_s=ws,
        window_n=wn,
        step=int(step),
        lag1_autocorrelation=rho,
        n_effective=n_eff,
        mean_axis=session_axis,
        min_spread_deg=float(min_spread_deg),
    )


@fill_doc
def track_fulcrum_forgetting(
    t_s: npt.ArrayLike,
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    *,
    time_constant_s: float,
    step: int = 1,
    max_condition: float = MAX_CONDITION,
    min_spread_deg: float = DEFAULT_MIN_SPREAD_DEG,
    progress: Callable[[int, int], None] | None = None,
) -> FulcrumTrajectory:
    """Fulcrum with exponential forgetting: sample j weighs ``exp(-(t_k - t_j) / tau)`` at k.

    The on-line counterpart of the sliding window (and of the forgetting of the paper's
    ``J_k = (1 - lambda) J_(k-1) + lambda J_inst``), for any sampling, in O(n): the weighted sums
    are prefix sums of ``exp((t_j - t_a) / tau) X_j`` within chunks short enough (300 tau) for the
    exponentials to stay in range, carried from chunk to chunk.

    With iid line noise the estimate's covariance is the sandwich
    ``sigma^2 S1^-1 S2 S1^-1`` (``S1 = sum w P``, ``S2 = sum w^2 P``), and
    ``sigma^2 = sum w d^2 / (2 sum w - tr(S1^-1 S2))`` is unbiased (it is ``2n - 3`` without
    forgetting). ``cov_serial_mm2`` inflates it by ``f = n_w / n_eff`` for serially correlated
    residuals: ``n_w = (sum w)^2 / sum w^2`` (Kish's effective count of the weights), ``n_eff``
    from the weighted lag-1 autocorrelation (pairs weighted by ``sqrt(w_i w_(i+1))``) as in
    :func:`track_fulcrum`, and the degrees of freedom ``2 sum w - f tr(S1^-1 S2)``.

    Parameters
    ----------
    %(times_s)s
    %(wrist_mm)s
    %(axis)s
    time_constant_s : float
        Forgetting time constant tau, s; at least twice the median sample period.
    step : int
        Report every ``step``-th sample.
    max_condition : float
        Estimates whose ``sum w P`` has a larger condition number are marked invalid.
    min_spread_deg : float
        As in :func:`track_fulcrum`, with the weighted count ``sum w`` for n.
    progress : callable, optional
        Called as ``progress(done, total)`` in samples.

    Returns
    -------
    FulcrumTrajectory
        From the first sample one time constant after the start; ``time_constant_s`` set.
    """
    wrist, u = checks.lines(wrist_mm, axis)
    n = wrist.shape[0]
    t = checks.times("t_s", t_s, n)
    if n < 2:
        raise InvalidInputError(f"track_fulcrum_forgetting needs at least 2 samples, got {n}")
    dt = np.diff(t)
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise InvalidInputError(f"t_s is not strictly increasing at sample {i}")
    tau = float(time_constant_s)
    period = float(np.median(dt))
    if not (np.isfinite(tau) and tau >= 2.0 * period):
        raise InvalidInputError(
            f"time_constant_s must be at least twice the median sample period "
            f"({2.0 * period:.3g} s), got {time_constant_s!r}"
        )
    check_option("step", step, AT_LEAST_ONE)
    first = int(np.searchsorted(_ns_from_start(t), checks.to_ns(tau), side="left"))
    if first >= n:
        raise InvalidInputError(
            f"time_constant_s={tau:g} s is longer than the data ({n} samples over "
            f"{t[-1] - t[0]:.6g} s): choose a shorter time constant"
        )
    try:  # the arrays are checked above
        ref = fit_fulcrum(wrist, u, max_condition=max_condition, trusted=True).fulcrum_mm
    except FulcrumAnalysisError:
        ref = wrist.mean(axis=0)
    t0 = float(t[0])

    # per-sample terms: u u^T (6), P (W - c) (3), |P (W - c)|^2, 1, t; and u u^T, 1 for w^2
    d = wrist - ref
    p = d - u * np.einsum("ij,ij->i", u, d)[:, None]
    # and the pair terms of (i - 1, i) at sample i, times exp(-dt / 2 tau): weight sqrt(w w)
    terms = np.zeros((n, 22))
    terms[:, 0:6] = (u[:, :, None] * u[:, None, :])[:, _IU[0], _IU[1]]
    terms[:, 6:9] = p
    terms[:, 9] = np.einsum("ij,ij->i", p, p)
    terms[:, 10] = 1.0
    terms[:, 11] = t - t0
    _pair_terms(u, p, terms[1:, 12:22])
    terms[1:, 12:22] *= np.exp(-0.5 * dt / tau)[:, None]
    sums1 = np.empty((n, 22))  # sums weighted by w
    sums2 = np.empty((n, 7))  # u u^T and count weighted by w^2
    carry1 = np.zeros(22)
    carry2 = np.zeros(7)
    t_prev = t0
    lo = 0
    while lo < n:
        hi = int(np.searchsorted(t, t[lo] + 300.0 * tau, side="right"))  # exp(2*300) < 1e261
        hi = max(hi, lo + 1)
        rel = (t[lo:hi] - t[lo]) / tau
        grow1 = np.exp(rel)[:, None]
        grow2 = np.exp(2.0 * rel)[:, None]
        c1 = np.cumsum(terms[lo:hi] * grow1, axis=0)
        c2 = np.cumsum(terms[lo:hi, [0, 1, 2, 3, 4, 5, 10]] * grow2, axis=0)
        back = (t[lo:hi] - t_prev) / tau  # decay of what came before the chunk
        sums1[lo:hi] = c1 / grow1 + np.exp(-back)[:, None] * carry1
        sums2[lo:hi] = c2 / grow2 + np.exp(-2.0 * back)[:, None] * carry2
        carry1, carry2, t_prev = sums1[hi - 1].copy(), sums2[hi - 1].copy(), float(t[hi - 1])
        lo = hi
        if progress is not None:
            progress(hi, n)

    ends = np.arange(first, n, int(step), dtype=np.intp)
    w1 = sums1[ends]
    w2 = sums2[ends]
    cnt1, cnt2 = w1[:, 10], w2[:, 6]
    s6 = -w1[:, 0:6]
    s6[:, [0, 3, 5]] += cnt1[:, None]
    q6 = -w2[:, 0:6]
    q6[:, [0, 3, 5]] += cnt2[:, None]
    b = w1[:, 6:9]
    lo_ev, hi_ev = _sym3_extreme_eigenvalues(s6)
    ok = (
        (ends + 1 >= MIN_LINES)
        & (lo_ev * max_condition >= hi_ev)
        & (hi_ev > 0)
        & (lo_ev >= _spread2(min_spread_deg) * cnt1)
    )
    inv = _sym3_inverse(np.where(ok[:, None], s6, _IDENTITY6))
    x = np.einsum("kij,kj->ki", inv, b)
    rss = np.clip(w1[:, 9] - np.einsum("ki,ki->k", x, b), 0.0, None)
    s2mat = np.empty((ends.size, 3, 3))
    s2mat[:, _IU[0], _IU[1]] = q6
    s2mat[:, _IU[1], _IU[0]] = q6
    sandwich = inv @ s2mat @ inv
    dof = 2.0 * cnt1 - np.einsum("kij,kji->k", inv, s2mat)
    s2 = rss / np.maximum(dof, 1e-300)
    # serial correlation: AR(1) inflation of the sandwich, counted in Kish's effective lines
    n_w = cnt1 * cnt1 / cnt2
    rho, n_eff = effective_lines(_lag1_sum(w1[:, 12:22], x), rss, n_w)
    inflate = n_w / n_eff
    dof_serial = 2.0 * cnt1 - inflate * np.einsum("kij,kji->k", inv, s2mat)
    s2_serial = inflate * rss / np.maximum(dof_serial, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(lo_ev > 0, hi_ev / lo_ev, np.inf)
    return FulcrumTrajectory(
        t_s=t[ends],
        t_mid_s=t0 + w1[:, 11] / cnt1,
        end_index=ends,
        n_lines=(ends + 1).astype(np.intp),
        fulcrum_mm=np.where(ok[:, None], ref + x, np.nan),
        cov_factor=sandwich,
        sigma2_mm2=np.where(ok, s2, np.nan),
        sigma2_serial_mm2=np.where(ok, s2_serial, np.nan),
        condition_number=cond,
        valid=ok,
        window_s=None,
        window_n=None,
        step=int(step),
        lag1_autocorrelation=np.where(ok, rho, np.nan),
        n_effective=np.where(ok, n_eff, np.nan),
        mean_axis=mean_axis(u),
        time_constant_s=tau,
        min_spread_deg=float(min_spread_deg),
    )
