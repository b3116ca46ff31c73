"""The fixed fulcrum: the point nearest (in least squares) to a bundle of probe axes.

Each sample i gives a line through the wrist centre ``W_i`` with unit direction ``u_i``. The squared
distance of a point ``A`` to that line is ``(A - W_i)^T P_i (A - W_i)`` with the projector
``P_i = I - u_i u_i^T``, so the least-squares fulcrum solves the 3x3 system
(docs/models/fulcrum.md)::

    (sum_i w_i P_i) A = sum_i w_i P_i W_i

Both sums are formed with one pass of BLAS products over the samples (no Python loop), relative to a
reference point near the data so that a million lines far from the origin lose no digits.

Conditioning
------------
The eigenvalues ``lambda_1 <= lambda_2 <= lambda_3`` of ``S = sum w_i P_i`` say how well the lines
determine A. For lines that all have the same direction, ``lambda_1 = 0``: A is free along that
direction. For a cone of axes of half-angle ``theta`` about a mean direction,
``lambda_1 ~ n sin^2(theta) / 2`` and ``lambda_3 ~ n``. :func:`fit_fulcrum` refuses
(``IllConditionedError``) when the condition number ``lambda_3 / lambda_1`` exceeds
:data:`MAX_CONDITION` (1e8, i.e. an angular spread of the axes of about 1e-4 rad = 0.006 degree),
or when fewer than :data:`MIN_LINES` lines carry weight.
Between those limits the fit is returned and its covariance tells how (in)accurate it is.

Covariance
----------
With ``d_i`` the distance of A to line i, each line contributes a 2-d residual and A has 3 unknowns,
so ``sigma^2 = sum w_i d_i^2 / (2 n - 3)`` and ``cov(A) = sigma^2 S^-1`` (weights are relative
inverse variances; n counts the lines of non-zero weight). That is the covariance of independent
line noise (docs/models/fulcrum.md), and :attr:`FulcrumFit.cov_mm2` keeps it.

Serially correlated residuals
-----------------------------
Samples of a recording at 150-500 Hz are not independent: the lines' offsets from the fulcrum
(tissue drift, a fulcrum that is not a point) change smoothly, so successive residual vectors
``r_i = P_i (A - W_i)`` are nearly equal and ``n`` samples carry the information of far fewer.
:attr:`FulcrumFit.cov_serial_mm2` accounts for it with the effective sample size of an AR(1)
process. With the lag-1 autocorrelation of the residual vectors, in sample (time) order::

    rho = sum_i r_i . r_(i+1) / sum_i |r_i|^2       (clipped to [0, 1])
    n_eff = n (1 - rho) / (1 + rho)                  (clipped to [2, n])
    cov_serial = sum d_i^2 / (2 n_eff - 3) S^-1

i.e. the iid formula with the variance inflated by ``(1 + rho) / (1 - rho)`` (the sum of the
AR(1) autocorrelations) and the degrees of freedom counted in effective samples. Independent
noise gives ``rho ~ 0`` and the iid covariance; a negative ``rho`` is clipped to 0 (never a
covariance smaller than the iid one). The approximation assumes the geometry (the ``P_i``)
changes slowly over the correlation time of the residuals, as for a probe moved by hand.
Weighted fits use ``sqrt(w_i w_(i+1))`` on each pair and ``w_i`` on each square.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core import checks
from fulcrum_analysis.core.checks import AT_LEAST_ONE, POSITIVE, Range, check_option
from fulcrum_analysis.errors import IllConditionedError

__all__ = [
    "DEFAULT_FULCRUM_ESTIMATOR",
    "FULCRUM_ESTIMATORS",
    "MAX_CONDITION",
    "MIN_LINES",
    "FulcrumEstimator",
    "FulcrumFit",
    "RobustFulcrumFit",
    "effective_lines",
    "fit_fulcrum",
    "fit_fulcrum_robust",
    "fulcrum_estimator",
    "line_distances_mm",
]

#: Largest accepted condition number ``lambda_max / lambda_min`` of ``sum P_i``.
MAX_CONDITION = 1e8
#: Fewest lines (of non-zero weight) a fit accepts: two lines meet in a point but leave one
#: residual degree of freedom, too few to say anything about the fit's accuracy.
MIN_LINES = 3

#: Median of a Rayleigh variable over its scale: the distance of a point to a line whose two
#: perpendicular residual components are N(0, sigma^2) has median ``sigma * RAYLEIGH_MEDIAN``.
RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


@dataclass(frozen=True, eq=False)
class FulcrumFit:
    """Least-squares fulcrum of a bundle of lines.

    Attributes
    ----------
    fulcrum_mm : (3,) float64
        The fulcrum A, mm.
    cov_mm2 : (3, 3) float64
        Covariance of A, mm^2: ``sigma^2 (sum w_i P_i)^-1``, for independent line noise
        (docs/models/fulcrum.md). Far too small for a recording whose residuals are serially
        correlated; see ``cov_serial_mm2``.
    eigenvalues : (3,) float64
        Eigenvalues of ``sum w_i P_i``, ascending (dimensionless for unit weights).
    eigenvectors : (3, 3) float64
        Matching unit eigenvectors as columns; column 0 is the worst-determined direction.
    distances_mm : (n,) float64
        Distance of A to each line, mm (every input line, also those of zero weight).
    along_axis_mm : (n,) float64
        ``u_i . (A - W_i)``: where A projects on each line, mm from the wrist toward the tip.
    rms_mm : float
        Root mean square of ``distances_mm`` over the lines of non-zero weight, mm.
    sigma_mm : float
        Estimated per-component noise of the lines, ``sqrt(sum w d^2 / (2n - 3))``, mm.
    n : int
        Number of lines of non-zero weight.
    n_behind_wrist : int
        Lines on which A projects behind the wrist (``along_axis_mm <= 0``).
    lag1_autocorrelation : float
        Lag-1 autocorrelation ``rho`` of the residual vectors ``P_i (A - W_i)`` in sample order,
        clipped to [0, 1] (see the module docstring).
    n_effective : float
        Effective number of independent lines, ``n (1 - rho) / (1 + rho)`` clipped to [2, n].
    cov_serial_mm2 : (3, 3) float64
        Covariance of A allowing for serially correlated residuals, mm^2:
        ``sum w d^2 / (2 n_effective - 3) (sum w_i P_i)^-1``. Meaningful when the samples are
        in time order.
    weighted : bool
        Whether weights were given.
    """

    fulcrum_mm: npt.NDArray[np.float64]
    cov_mm2: npt.NDArray[np.float64]
    eigenvalues: npt.NDArray[np.float64]
    eigenvectors: npt.NDArray[np.float64]
    distances_mm: npt.NDArray[np.float64]
    along_axis_mm: npt.NDArray[np.float64]
    rms_mm: float
    sigma_mm: float
    n: int
    n_behind_wrist: int
    lag1_autocorrelation: float
    n_effective: float
    cov_serial_mm2: npt.NDArray[np.float64]
    weighted: bool = False

    @property
    def condition_number(self) -> float:
        """``lambda_max / lambda_min`` of ``sum w_i P_i`` (inf if singular)."""
        lo, hi = float(self.eigenvalues[0]), float(self.eigenvalues[-1])
        return hi / lo if lo > 0 else float("inf")

    @property
    def behind_wrist(self) -> bool:
        """True if A lies behind the wrist on any line (not a physical fulcrum for a probe)."""
        return self.n_behind_wrist > 0

    @property
    def sd_mm(self) -> npt.NDArray[np.float64]:
        """(3,) standard deviation of each coordinate of A, mm."""
        return np.sqrt(np.clip(np.diag(self.cov_mm2), 0.0, None))

    @property
    def sd_serial_mm(self) -> npt.NDArray[np.float64]:
        """(3,) standard deviation of each coordinate of A from ``cov_serial_mm2``, mm."""
        return np.sqrt(np.clip(np.diag(self.cov_serial_mm2), 0.0, None))


@dataclass(frozen=True, eq=False)
class RobustFulcrumFit:
    """Robust fulcrum: RANSAC on pairs of lines, then Tukey-biweight IRLS.

    Attributes
    ----------
    fit : FulcrumFit
        Plain least-squares fit on the inliers only (its covariance is the usual one; its
        ``distances_mm`` cover every input line, outliers included).
    inliers : (n,) bool
        Lines kept (Tukey weight > 0 at convergence).
    weights : (n,) float64
        Final Tukey biweights in [0, 1].
    scale_mm : float
        Robust noise scale used by the biweight (median distance / 1.1774), mm.
    tuning : float
        Biweight cut-off in units of ``scale_mm``; lines farther than ``tuning * scale_mm`` get
        weight 0.
    start_mm : (3,) float64
        The RANSAC (least-median-of-squares) starting point, mm.
    n_iter : int
        IRLS iterations run.
    converged : bool
        Whether IRLS moved less than the tolerance in its last step.
    """

    fit: FulcrumFit
    inliers: npt.NDArray[np.bool_]
    weights: npt.NDArray[np.float64]
    scale_mm: float
    tuning: float
    start_mm: npt.NDArray[np.float64]
    n_iter: int
    converged: bool

    @property
    def fulcrum_mm(self) -> npt.NDArray[np.float64]:
        """(3,) the robust fulcrum, mm (same as ``fit.fulcrum_mm``)."""
        return self.fit.fulcrum_mm

    @property
    def n_outliers(self) -> int:
        """Number of lines rejected."""
        return int(self.inliers.size - np.count_nonzero(self.inliers))


# -- helpers ------------------------------------------------------------------------------------


def effective_lines(
    lag1_sum: npt.ArrayLike, rss: npt.ArrayLike, n: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Lag-1 autocorrelation and effective sample size of residual vectors (AR(1) model).

    Parameters
    ----------
    lag1_sum : array_like
        ``sum_i r_i . r_(i+1)`` over successive pairs of residual vectors, mm^2.
    rss : array_like
        ``sum_i |r_i|^2``, mm^2.
    n : array_like
        Number of lines.

    Returns
    -------
    rho, n_eff : float64 arrays
        ``rho = lag1_sum / rss`` clipped to ``[0, 1]`` (0 where ``rss`` is 0), and
        ``n (1 - rho) / (1 + rho)`` clipped to ``[2, n]`` (at least 2: one residual degree of
        freedom left for ``sigma``).
    """
    lag = np.asarray(lag1_sum, dtype=np.float64)
    q = np.asarray(rss, dtype=np.float64)
    cnt = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(q > 0, lag / np.where(q > 0, q, 1.0), 0.0)
    rho = np.clip(np.nan_to_num(rho, nan=0.0), 0.0, 1.0)
    n_eff = np.clip(cnt * (1.0 - rho) / (1.0 + rho), np.minimum(2.0, cnt), cnt)
    return rho, n_eff


def _normal_equations(
    wrist: npt.NDArray[np.float64],
    axis: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64] | None,
    ref: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """``S = sum w P`` and ``b = sum w P (W - ref)``, vectorised (BLAS, no per-sample loop)."""
    d = wrist - ref
    along = np.einsum("ij,ij->i", axis, d)
    if w is None:
        s_mat = wrist.shape[0] * np.eye(3) - axis.T @ axis
        b = np.ones(wrist.shape[0]) @ d - axis.T @ along  # BLAS: faster than d.sum(axis=0)
    else:
        wu = axis * w[:, None]
        s_mat = w.sum() * np.eye(3) - axis.T @ wu
        b = w @ d - wu.T @ along
    return s_mat, b


def line_distances_mm(
    point_mm: npt.ArrayLike, wrist_mm: npt.ArrayLike, axis: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Distance of one point to each line.

    Parameters
    ----------
    point_mm : (3,) array_like
        The point, mm.
    wrist_mm : (n, 3) array_like
        A point of each line (the wrist centre), mm.
    axis : (n, 3) array_like
        Unit direction of each line.

    Returns
    -------
    (n,) float64
        Distances, mm.
    """
    p = np.asarray(point_mm, dtype=np.float64)
    r = p - np.asarray(wrist_mm, dtype=np.float64)
    u = np.asarray(axis, dtype=np.float64)
    along = np.einsum("ij,ij->i", u, r)
    perp = r - u * along[:, None]
    return np.sqrt(np.einsum("ij,ij->i", perp, perp))


def _weighted_point(
    wrist: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64],
    ref: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """The weighted least-squares point only (an IRLS step: no distances, no covariance).

    Conditioning is checked by the final :func:`_solve` on the inliers; a singular step here
    (all weight on parallel lines) keeps the previous point.
    """
    s_mat, b = _normal_equations(wrist, u, w, ref)
    try:
        return ref + np.linalg.solve(s_mat, b)
    except np.linalg.LinAlgError:
        return ref


def _solve(
    wrist: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    w: npt.NDArray[np.float64] | None,
    max_condition: float,
) -> FulcrumFit:
    n_all = wrist.shape[0]
    n = n_all if w is None else int(np.count_nonzero(w))
    if n < MIN_LINES:
        what = "lines" if w is None else "lines of non-zero weight"
        raise IllConditionedError(
            f"fulcrum fit needs at least {MIN_LINES} probe axes ({what}), got {n}: "
            "record more poses"
        )
    # reference point: the (weighted) mean wrist, so the sums are of centred numbers
    ref = (np.ones(n_all) @ wrist) / n_all if w is None else (w @ wrist) / w.sum()
    s_mat, b = _normal_equations(wrist, u, w, ref)
    evals, evecs = np.linalg.eigh(s_mat)
    scale = float(evals[-1])
    if not scale > 0 or evals[0] * max_condition < scale:
        cond = scale / evals[0] if evals[0] > 0 else float("inf")
        raise IllConditionedError(
            f"fulcrum fit is ill-conditioned: eigenvalues of sum P_i are "
            f"({evals[0]:.3g}, {evals[1]:.3g}, {evals[2]:.3g}) for {n} lines, condition number "
            f"{cond:.3g} exceeds {max_condition:.3g}: the probe axes are (nearly) parallel, so "
            "the fulcrum is not determined along them; use data where the probe pivots"
        )
    inv = (evecs / evals) @ evecs.T
    x = inv @ b
    fulcrum = ref + x
    r = fulcrum - wrist
    along = np.einsum("ij,ij->i", u, r)
    perp = r - u * along[:, None]
    d2 = np.einsum("ij,ij->i", perp, perp)
    if w is None:
        wd2 = float(d2.sum())
        rms = float(np.sqrt(d2.mean()))
        behind = int(np.count_nonzero(along <= 0))
    else:
        wd2 = float(w @ d2)
        used = w > 0
        rms = float(np.sqrt(d2[used].mean()))
        behind = int(np.count_nonzero((along <= 0) & used))
    sigma2 = wd2 / (2 * n - 3)
    # serial correlation of the residual vectors, in sample order (see the module docstring)
    if w is None:
        lag1 = float(np.einsum("ij,ij->", perp[:-1], perp[1:]))
    else:
        pair_w = np.sqrt(w[:-1] * w[1:])
        lag1 = float(pair_w @ np.einsum("ij,ij->i", perp[:-1], perp[1:]))
    rho, n_eff = effective_lines(lag1, wd2, n)
    sigma2_serial = wd2 / max(2.0 * float(n_eff) - 3.0, 1.0)
    return FulcrumFit(
        fulcrum_mm=fulcrum,
        cov_mm2=sigma2 * inv,
        eigenvalues=evals,
        eigenvectors=evecs,
        distances_mm=np.sqrt(d2),
        along_axis_mm=along,
        rms_mm=rms,
        sigma_mm=float(np.sqrt(sigma2)),
        n=n,
        n_behind_wrist=behind,
        lag1_autocorrelation=float(rho),
        n_effective=float(n_eff),
        cov_serial_mm2=sigma2_serial * inv,
        weighted=w is not None,
    )


# -- public API ---------------------------------------------------------------------------------


@fill_doc
def fit_fulcrum(
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    *,
    weights: npt.ArrayLike | None = None,
    max_condition: float = MAX_CONDITION,
    trusted: bool = False,
) -> FulcrumFit:
    """Least-squares fulcrum of the lines ``(W_i, u_i)`` (closed form, docs/models/fulcrum.md).

    Parameters
    ----------
    %(wrist_mm)s
    %(axis)s
    weights : (n,) array_like, optional
        Non-negative weights (relative inverse variances); lines of weight 0 are ignored.
    max_condition : float
        Refuse data whose ``lambda_max / lambda_min`` of ``sum w P`` exceeds this.
    %(trusted)s

    Returns
    -------
    FulcrumFit

    Raises
    ------
    InvalidInputError
        Wrong shapes, NaN/Inf, zero-length axes, negative weights.
    IllConditionedError
        Fewer than :data:`MIN_LINES` lines, or (nearly) parallel axes (see the module docstring).
    """
    wrist, u = checks.lines(wrist_mm, axis, trusted=trusted)
    w = checks.weights(weights, wrist.shape[0])
    check_option("max_condition", max_condition, Range(1.0, low_open=True))
    return _solve(wrist, u, w, max_condition)


def _pair_points(
    wrist: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    i: npt.NDArray[np.intp],
    j: npt.NDArray[np.intp],
    min_sin2: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Midpoint of the common perpendicular of lines i and j, and whether it is usable.

    Usable: the lines are not near-parallel and the point lies in front of both wrists.
    """
    u1, u2 = u[i], u[j]
    w0 = wrist[i] - wrist[j]
    b = np.einsum("ij,ij->i", u1, u2)
    d = np.einsum("ij,ij->i", u1, w0)
    e = np.einsum("ij,ij->i", u2, w0)
    den = 1.0 - b * b
    ok = den > min_sin2
    den = np.where(ok, den, 1.0)
    s = (b * e - d) / den
    t = (e - b * d) / den
    mid = 0.5 * (wrist[i] + u1 * s[:, None] + wrist[j] + u2 * t[:, None])
    return mid, ok & (s > 0) & (t > 0)


@fill_doc
def fit_fulcrum_robust(
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    *,
    rng: np.random.Generator | int = 0,
    n_trials: int = 256,
    score_lines: int = 2048,
    tuning: float = 4.685,
    max_iter: int = 100,
    tol_mm: float = 1e-9,
    max_condition: float = MAX_CONDITION,
    trusted: bool = False,
) -> RobustFulcrumFit:
    """Fulcrum that survives gross outliers (whole samples with a wrong pose).

    1. High-breakdown start: ``n_trials`` random pairs of lines, each giving the midpoint of their
       common perpendicular (pairs that are near-parallel, or whose point lies behind either wrist,
       are skipped); the candidate with the least median squared distance to (a random subset of
       ``score_lines``) lines wins (least median of squares, breakdown 50%).
    2. Tukey-biweight IRLS from there, with the scale re-estimated each step as
       ``median(d) / 1.1774`` (the median of a 2-d Gaussian residual's norm); lines farther than
       ``tuning * scale`` get weight 0.
    3. The returned ``fit`` is the plain least-squares fit on the lines of non-zero final weight.

    Parameters
    ----------
    %(wrist_mm)s
    %(axis)s
    rng : numpy.random.Generator or int
        Random generator, or a seed for one. Same seed, same answer.
    n_trials : int
        Random pairs tried. With an inlier fraction q, all trials fail with probability
        ``(1 - q^2)^n_trials`` (q = 0.7: 1e-74 for 256 trials).
    score_lines : int
        Lines used to score each candidate (all of them if n is smaller).
    tuning : float
        Tukey cut-off, in units of the robust scale (4.685: 95% efficiency for Gaussian noise).
    max_iter : int
        Most IRLS iterations.
    tol_mm : float
        IRLS stops when A moves less than this, mm.
    max_condition : float
        As in :func:`fit_fulcrum`.
    %(trusted)s

    Returns
    -------
    RobustFulcrumFit

    Raises
    ------
    InvalidInputError
        As :func:`fit_fulcrum`, or bad tuning parameters.
    IllConditionedError
        No usable pair of lines, or fewer than :data:`MIN_LINES` inliers, or parallel inliers.
    """
    wrist, u = checks.lines(wrist_mm, axis, trusted=trusted)
    n = wrist.shape[0]
    check_option("n_trials", n_trials, AT_LEAST_ONE)
    check_option("score_lines", score_lines, AT_LEAST_ONE)
    check_option("max_iter", max_iter, AT_LEAST_ONE)
    check_option("tuning", tuning, POSITIVE)
    if n < MIN_LINES:
        raise IllConditionedError(
            f"fulcrum fit needs at least {MIN_LINES} probe axes (lines), got {n}: record more poses"
        )
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

    # 1. least median of squares over random pairs
    i = gen.integers(0, n, size=n_trials)
    j = (i + gen.integers(1, n, size=n_trials)) % n  # j != i
    cand, ok = _pair_points(wrist, u, i, j, min_sin2=1e-8)
    if not ok.any():
        raise IllConditionedError(
            f"robust fulcrum fit: none of {n_trials} random pairs of the {n} probe axes meets in "
            "front of the wrists (axes parallel, or the fulcrum is behind the wrist)"
        )
    cand = cand[ok]
    sub = gen.choice(n, size=score_lines, replace=False) if n > score_lines else np.arange(n)
    ws, us = wrist[sub], u[sub]
    r = cand[:, None, :] - ws[None, :, :]  # (trials, m, 3)
    along = np.einsum("tmk,mk->tm", r, us)
    d2 = np.einsum("tmk,tmk->tm", r, r) - along * along
    score = np.median(d2, axis=1)
    start = cand[int(np.argmin(score))]

    # 2. Tukey biweight IRLS
    x = start
    weights = np.ones(n)
    scale = 0.0
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 - it is reported
        dist = line_distances_mm(x, wrist, u)
        scale = float(np.median(dist)) / RAYLEIGH_MEDIAN
        if scale <= 0:  # more than half of the lines pass exactly through x
            scale = float(np.finfo(np.float64).tiny)
        z = dist / (tuning * scale)
        weights = np.where(z < 1.0, (1.0 - z * z) ** 2, 0.0)
        if np.count_nonzero(weights) < MIN_LINES:
            break
        x_new = _weighted_point(wrist, u, weights, x)
        step = float(np.linalg.norm(x_new - x))
        x = x_new
        if step < tol_mm:
            converged = True
            break
    inliers = weights > 0
    if np.count_nonzero(inliers) < MIN_LINES:
        raise IllConditionedError(
            f"robust fulcrum fit: only {int(np.count_nonzero(inliers))} of {n} lines are "
            f"inliers (need {MIN_LINES}): the data have no common fulcrum"
        )
    fit = _solve(wrist, u, inliers.astype(np.float64), max_condition)
    fit = replace(fit, weighted=False)  # 0/1 inlier weights: an ordinary unweighted fit
    return RobustFulcrumFit(
        fit=fit,
        inliers=inliers,
        weights=weights,
        scale_mm=scale,
        tuning=float(tuning),
        start_mm=start,
        n_iter=it,
        converged=converged,
    )


# -- the fulcrum estimators: one registry -------------------------------------------------------


@dataclass(frozen=True)
class FulcrumEstimator:
    """One way of fitting a session's fixed fulcrum, an entry of :data:`FULCRUM_ESTIMATORS`.

    Attributes
    ----------
    name : str
        Its key in :data:`FULCRUM_ESTIMATORS`: the ``--estimator`` of the command line, the
        ``estimator`` of ``analyze --json`` and of a report's provenance.
    description : str
        One line on what it does, as the command line's help shows it.
    fit : callable
        ``fit(wrist_mm, axis, seed) -> (FulcrumFit, RobustFulcrumFit or None)``: the fit of A on
        the lines (for a robust estimator, the plain fit on its inliers) and the robust fit's
        details, if it has any. ``seed`` seeds any random draw of the estimator.
    fit_trusted : callable or None
        The same fit of a :class:`~fulcrum_analysis.session.Session`'s arrays, without checking
        them again (``trusted=True`` of the fits), the same bit for bit: what the analysis calls
        (:meth:`FulcrumEstimator.fit_session_lines`). None: the analysis calls ``fit``.
    """

    name: str
    description: str
    fit: Callable[[npt.ArrayLike, npt.ArrayLike, int], tuple[FulcrumFit, RobustFulcrumFit | None]]
    fit_trusted: (
        Callable[[npt.ArrayLike, npt.ArrayLike, int], tuple[FulcrumFit, RobustFulcrumFit | None]]
        | None
    ) = None

    def fit_session_lines(
        self, wrist_mm: npt.ArrayLike, axis: npt.ArrayLike, seed: int
    ) -> tuple[FulcrumFit, RobustFulcrumFit | None]:
        """``fit`` of a Session's wrists and axes (or rows of them): ``fit_trusted`` if the
        estimator has one, else ``fit``."""
        return (self.fit_trusted or self.fit)(wrist_mm, axis, seed)


def _least_squares(
    wrist_mm: npt.ArrayLike, axis: npt.ArrayLike, seed: int, trusted: bool = False
) -> tuple[FulcrumFit, None]:
    return fit_fulcrum(wrist_mm, axis, trusted=trusted), None


def _robust(
    wrist_mm: npt.ArrayLike, axis: npt.ArrayLike, seed: int, trusted: bool = False
) -> tuple[FulcrumFit, RobustFulcrumFit]:
    robust = fit_fulcrum_robust(wrist_mm, axis, rng=seed, trusted=trusted)
    return robust.fit, robust


#: Every fulcrum estimator by name, the paper's first. The one list: the analysis, the command
#: line's choices and help and a report's options read it, so that an estimator added here is
#: offered everywhere.
FULCRUM_ESTIMATORS: dict[str, FulcrumEstimator] = {
    e.name: e
    for e in (
        FulcrumEstimator(
            "lsq",
            "least squares over all samples (the paper)",
            _least_squares,
            partial(_least_squares, trusted=True),
        ),
        FulcrumEstimator(
            "robust",
            "reject samples with a wrong pose (RANSAC + Tukey)",
            _robust,
            partial(_robust, trusted=True),
        ),
    )
}
#: The estimator of the paper, the default everywhere.
DEFAULT_FULCRUM_ESTIMATOR = "lsq"


def fulcrum_estimator(name: str) -> FulcrumEstimator:
    """The estimator ``name`` of :data:`FULCRUM_ESTIMATORS`.

    The one check of an estimator's name: anything else raises
    :class:`~fulcrum_analysis.errors.InvalidInputError`
    (``"estimator: expected one of 'lsq', 'robust', got 'median'"``).
    """
    return FULCRUM_ESTIMATORS[check_option("estimator", name, FULCRUM_ESTIMATORS)]
