"""Leave-one-core-out fulcrum: A for each core fitted without the samples around that core.

The in-sample tip error at a core uses an A fitted on every sample, including the core's own
poses. The out-of-sample error at core i uses ``A_(-i)``, fitted on every sample except those
within ``exclude_s`` of core i's stamp and, given ``spans_s``, those of core i's span (its locked
hold: a core is taken at 50-85 % of a 20-45 s hold, so a window of +-15 s alone leaves about 10 s
of the core's own still poses in the fit). Times are compared in integer nanoseconds (the stamps
as recorded), so a sample exactly ``exclude_s`` from the core is always left out. With the normal
equations of :mod:`fulcrum_analysis.core.fulcrum`::

    S = sum_j P_j,    b = sum_j P_j (W_j - ref),    P_j = I - u_j u_j^T

each fold only subtracts the excluded window's contribution, read off running (prefix) sums of
``u_j u_j^T``, ``W_j - ref`` and ``u_j (u_j . (W_j - ref))`` in time order::

    S_(-i) = S - (n_w I - sum_w u u^T),    b_(-i) = b - (sum_w (W - ref) - sum_w u (u . (W - ref)))

so all k folds cost one O(n) pass plus k 3x3 solves, not k refits over n samples. ``ref`` is the
mean wrist, so the running sums are of centred numbers and lose no digits on long sessions.

A fold is refused (:class:`~fulcrum_analysis.errors.IllConditionedError`) as a whole fit would be:
fewer than :data:`~fulcrum_analysis.core.fulcrum.MIN_LINES` lines left, or a condition number of
``S_(-i)`` above :data:`~fulcrum_analysis.core.fulcrum.MAX_CONDITION`. The covariance of each
``A_(-i)`` is not computed (it would need running sums of the residuals' lag products too).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core import checks
from fulcrum_analysis.core.checks import NON_NEGATIVE, check_option
from fulcrum_analysis.core.fulcrum import MAX_CONDITION, MIN_LINES
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

__all__ = ["DEFAULT_EXCLUDE_S", "LeaveOneOut", "leave_one_out_fulcrum"]

#: Default half-width of the window of samples left out around each core, s.
DEFAULT_EXCLUDE_S = 15.0


@dataclass(frozen=True, eq=False)
class LeaveOneOut:
    """The leave-one-core-out fulcra.

    Attributes
    ----------
    fulcrum_mm : (k, 3) float64
        ``A_(-i)`` for each core, mm.
    n_samples : (k,) int64
        Samples each fold was fitted on.
    n_excluded : (k,) int64
        Samples each fold left out.
    condition_number : (k,) float64
        Condition number of each fold's ``S_(-i)``.
    exclude_s : float
        Half-width of the excluded window, s.
    """

    fulcrum_mm: npt.NDArray[np.float64]
    n_samples: npt.NDArray[np.int64]
    n_excluded: npt.NDArray[np.int64]
    condition_number: npt.NDArray[np.float64]
    exclude_s: float


@fill_doc
def leave_one_out_fulcrum(
    t_s: npt.ArrayLike,
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    event_t_s: npt.ArrayLike,
    *,
    exclude_s: float = DEFAULT_EXCLUDE_S,
    spans_s: npt.ArrayLike | None = None,
    max_condition: float = MAX_CONDITION,
    trusted: bool = False,
) -> LeaveOneOut:
    """Least-squares fulcrum of all samples except those near each event (and in its span).

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, non-decreasing.
    %(wrist_mm)s
    %(axis)s
    event_t_s : (k,) array_like
        Core times, s.
    exclude_s : float
        Samples with ``|t - t_event| <= exclude_s`` are left out of that core's fit, s (>= 0);
        compared in integer nanoseconds.
    spans_s : (k, 2) array_like, optional
        A span per core (start, end, s), e.g. the locked hold containing it, NaN for none: the
        fold then leaves out every sample from ``min(start, t_event - exclude_s)`` to
        ``max(end, t_event + exclude_s)`` (the union of the two when the span contains the core).
    max_condition : float
        Refuse a fold whose condition number exceeds this.
    %(trusted)s

    Returns
    -------
    LeaveOneOut

    Raises
    ------
    InvalidInputError
        Wrong shapes, non-finite values, unordered times, negative ``exclude_s``.
    IllConditionedError
        A fold with too few lines left or (nearly) parallel axes; the message names the core.
    """
    wrist, u = checks.lines(wrist_mm, axis, trusted=trusted)
    n = wrist.shape[0]
    t = checks.times("t_s", t_s, n, trusted=trusted)
    ev = np.asarray(event_t_s, dtype=np.float64).reshape(-1)
    checks.finite("event_t_s", ev)
    if not trusted and n > 1 and (np.diff(t) < 0).any():
        raise InvalidInputError("t_s must be non-decreasing (samples in time order)")
    check_option("exclude_s", exclude_s, NON_NEGATIVE)
    t_ns, ev_ns, half_ns = checks.to_ns(t), checks.to_ns(ev), int(checks.to_ns(exclude_s))
    first, last = ev_ns - half_ns, ev_ns + half_ns
    has: npt.NDArray[np.bool_] = np.zeros(ev.size, dtype=bool)
    if spans_s is not None:
        spans = np.asarray(spans_s, dtype=np.float64)
        if spans.shape != (ev.size, 2):
            raise InvalidInputError(f"spans_s has shape {spans.shape}, expected ({ev.size}, 2)")
        has = np.asarray(np.isfinite(spans).all(axis=1), dtype=bool)
        span_ns = checks.to_ns(np.where(has[:, None], spans, 0.0))
        first = np.where(has, np.minimum(first, span_ns[:, 0]), first)
        last = np.where(has, np.maximum(last, span_ns[:, 1]), last)
    ref = (np.ones(n) @ wrist) / max(n, 1)
    lo = np.searchsorted(t_ns, first, side="left")
    hi = np.searchsorted(t_ns, last, side="right")
    at = _running_sums_at(wrist, u, ref, np.concatenate([lo, hi, [n]]))
    k = ev.size
    kept = at[-1][None, :] - (at[k : 2 * k] - at[:k])  # (k, 12): sums over the kept samples
    n_kept = n - (hi - lo)
    iu, ju = np.triu_indices(3)
    uu = np.zeros((ev.size, 3, 3))
    uu[:, iu, ju] = kept[:, :6]
    uu[:, ju, iu] = kept[:, :6]
    s_mat = n_kept[:, None, None] * np.eye(3)[None] - uu
    b = kept[:, 6:9] - kept[:, 9:12]
    cond = np.full(k, np.inf)
    fulcrum = np.zeros((k, 3))
    if k:
        evals, evecs = np.linalg.eigh(s_mat)
        with np.errstate(divide="ignore", invalid="ignore"):
            cond = np.where(evals[:, 0] > 0, evals[:, 2] / evals[:, 0], np.inf)
        bad = (n_kept < MIN_LINES) | ~(cond <= max_condition)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            what = (
                f"only {int(n_kept[i])} samples are left"
                if n_kept[i] < MIN_LINES
                else f"the remaining axes are (nearly) parallel (condition number {cond[i]:.3g})"
            )
            raise IllConditionedError(
                f"leave-one-core-out fit of core {i + 1} at {ev[i]:.1f} s: {what} after leaving "
                f"out the samples within {exclude_s:g} s"
                + (" and its hold" if has[i] else "")
                + "; use a smaller --cross-exclude-s"
            )
        inv = np.einsum("kij,kj,klj->kil", evecs, 1.0 / evals, evecs)
        fulcrum = ref + np.einsum("kij,kj->ki", inv, b)
    return LeaveOneOut(
        fulcrum_mm=fulcrum,
        n_samples=n_kept.astype(np.int64),
        n_excluded=(hi - lo).astype(np.int64),
        condition_number=cond.astype(np.float64),
        exclude_s=float(exclude_s),
    )


#: Samples whose running sums :func:`leave_one_out_fulcrum` adds at once.
BLOCK_SAMPLES = 1 << 12


def _running_sums_at(
    wrist: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    ref: npt.NDArray[np.float64],
    rows: npt.NDArray[np.intp],
) -> npt.NDArray[np.float64]:
    """(len(rows), 12) running sums over the samples ``0 .. r - 1`` for each ``r`` of ``rows``.

    Columns: the 6 distinct entries of ``u u^T``, ``W - ref``, ``u (u . (W - ref))``. Added block
    by block (a carry row, then ``cumsum``): the same additions in the same order as one
    ``cumsum`` of all the samples, without its (n + 1, 12) array.
    """
    n = wrist.shape[0]
    iu, ju = np.triu_indices(3)
    out = np.zeros((rows.size, 12))  # row 0: nothing summed yet
    block = np.empty((min(BLOCK_SAMPLES, n) + 1, 12))
    carry = np.zeros(12)
    for a in range(0, n, BLOCK_SAMPLES):
        b = min(a + BLOCK_SAMPLES, n)
        ub = u[a:b]
        d = wrist[a:b] - ref
        along = np.einsum("ij,ij->i", ub, d)
        cs = block[: b - a + 1]
        cs[0] = carry
        cs[1:, :6] = ub[:, iu] * ub[:, ju]
        cs[1:, 6:9] = d
        cs[1:, 9:12] = ub * along[:, None]
        np.cumsum(cs, axis=0, out=cs)
        here = (rows > a) & (rows <= b)  # cs[j] is the sum over samples 0 .. a + j - 1
        out[here] = cs[rows[here] - a]
        carry = cs[-1].copy()
    return out
