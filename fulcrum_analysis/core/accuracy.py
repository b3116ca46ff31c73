"""The fixed-fulcrum lever model and its tip errors (paper §2.2, docs/models/fulcrum.md).

If the orifice were a fixed fulcrum A, the tip would lie on the line from the wrist W through A, at
the probe's wrist-to-tip length L::

    T_ri = W_i + L_i (A - W_i) / |A - W_i|          (lever model)
    eps_i = T_i - T_ri                               (tip error, the paper's sign)

The uncertainty of A propagates to the predicted tip through the Jacobian of ``T_r`` with respect
to A, with ``r = |A - W|`` and ``e = (A - W) / r``::

    dT_r / dA = (L / r) (I - e e^T)

so ``cov(T_r) = J cov(A) J^T``: the part of A's uncertainty along the probe does not move the
predicted tip, and the rest is scaled by the lever ratio L / r.

Arrays only (no pandas): :mod:`fulcrum_analysis.analysis` builds the tables.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core import checks
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

__all__ = [
    "ERROR_STATISTICS",
    "MIN_LEVER_ARM_MM",
    "TipErrors",
    "error_norm_sd_mm",
    "error_norm_statistics",
    "fulcrum_jacobian",
    "lever_tip_mm",
    "predicted_tip_cov_mm2",
    "tip_errors",
]

#: Smallest wrist-to-fulcrum distance for which the lever direction is defined, mm.
MIN_LEVER_ARM_MM = 1e-6


@dataclass(frozen=True, eq=False)
class TipErrors:
    """Lever-model prediction and tip error of every sample.

    Attributes
    ----------
    predicted_tip_mm : (n, 3) float64
        ``T_ri``, the tip the fixed-fulcrum model predicts, mm.
    error_mm : (n, 3) float64
        ``eps_i = T_i - T_ri``, mm.
    error_norm_mm : (n,) float64
        ``|eps_i|``, mm.
    length_mm : (n,) float64
        Wrist-to-tip length ``L_i`` used, mm.
    lever_arm_mm : (n,) float64
        Wrist-to-fulcrum distance ``|A - W_i|``, mm.
    """

    predicted_tip_mm: npt.NDArray[np.float64]
    error_mm: npt.NDArray[np.float64]
    error_norm_mm: npt.NDArray[np.float64]
    length_mm: npt.NDArray[np.float64]
    lever_arm_mm: npt.NDArray[np.float64]

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.error_norm_mm.shape[0])

    @property
    def mean_norm_mm(self) -> float:
        """Mean of ``|eps|``, mm."""
        return float(self.error_norm_mm.mean())

    @property
    def median_norm_mm(self) -> float:
        """Median of ``|eps|``, mm."""
        return float(np.median(self.error_norm_mm))

    @property
    def max_norm_mm(self) -> float:
        """Largest ``|eps|``, mm."""
        return float(self.error_norm_mm.max())

    @property
    def rms_norm_mm(self) -> float:
        """Root mean square of ``|eps|``, mm."""
        return float(np.sqrt(np.mean(self.error_norm_mm**2)))


def _lengths(length_mm: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    arr = np.asarray(length_mm, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InvalidInputError(f"length_mm has shape {arr.shape}, expected () or ({n},)")
    checks.finite("length_mm", arr)
    if (arr < 0).any():
        i = int(np.flatnonzero(arr < 0)[0])
        raise InvalidInputError(f"length_mm must be >= 0, found {arr[i]:.6g} at row {i}")
    return arr


def _lever(
    wrist: npt.NDArray[np.float64], fulcrum: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Unit direction W -> A of each sample and the distance |A - W|."""
    v = fulcrum - wrist
    r = np.sqrt(np.einsum("ij,ij->i", v, v))
    if (r < MIN_LEVER_ARM_MM).any():
        i = int(np.argmin(r))
        at = fulcrum if fulcrum.ndim == 1 else fulcrum[i]
        raise IllConditionedError(
            f"the fulcrum {np.array2string(at, precision=3)} mm coincides with the wrist at "
            f"sample {i} (distance {r[i]:.3g} mm): the lever direction is undefined there"
        )
    return v / r[:, None], r


@fill_doc
def lever_tip_mm(
    wrist_mm: npt.ArrayLike, fulcrum_mm: npt.ArrayLike, length_mm: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Tip predicted by the fixed-fulcrum lever model.

    Parameters
    ----------
    %(wrist_mm)s
    %(fulcrum_mm)s
    %(length_mm)s

    Returns
    -------
    (n, 3) float64
        ``T_r = W + L (A - W) / |A - W|``, mm.
    """
    wrist = checks.points("wrist_mm", wrist_mm)
    fulcrum = checks.vector3("fulcrum_mm", fulcrum_mm)
    length = _lengths(length_mm, wrist.shape[0])
    e, _ = _lever(wrist, fulcrum)
    return wrist + e * length[:, None]


@fill_doc
def tip_errors(
    wrist_mm: npt.ArrayLike,
    tip_mm: npt.ArrayLike,
    fulcrum_mm: npt.ArrayLike,
    *,
    length_mm: npt.ArrayLike | None = None,
    trusted: bool = False,
) -> TipErrors:
    """Lever-model tip and tip error ``eps = T - T_r`` of every sample.

    Parameters
    ----------
    %(wrist_mm)s
    %(tip_mm)s
    fulcrum_mm : (3,) or (n, 3) array_like
        Fulcrum A, mm; (n, 3): each sample its own A (a core's leave-one-out fulcrum).
    length_mm : float or (n,) array_like, optional
        Wrist-to-tip length L, mm; default ``|T_i - W_i|`` (docs/models/fulcrum.md).
    %(trusted)s

    Returns
    -------
    TipErrors
    """
    wrist = checks.points("wrist_mm", wrist_mm, trusted=trusted)
    tip = checks.points("tip_mm", tip_mm, wrist.shape[0], trusted=trusted)
    if np.ndim(fulcrum_mm) == 2:
        fulcrum = checks.points("fulcrum_mm", fulcrum_mm, wrist.shape[0])
    else:
        fulcrum = checks.vector3("fulcrum_mm", fulcrum_mm)
    if length_mm is None:
        length = np.linalg.norm(tip - wrist, axis=1)
    else:
        length = _lengths(length_mm, wrist.shape[0])
    e, r = _lever(wrist, fulcrum)
    predicted = wrist + e * length[:, None]
    eps = tip - predicted
    return TipErrors(
        predicted_tip_mm=predicted,
        error_mm=eps,
        error_norm_mm=np.sqrt(np.einsum("ij,ij->i", eps, eps)),
        length_mm=length,
        lever_arm_mm=r,
    )


@fill_doc
def fulcrum_jacobian(
    wrist_mm: npt.ArrayLike,
    fulcrum_mm: npt.ArrayLike,
    length_mm: npt.ArrayLike,
    *,
    trusted: bool = False,
) -> npt.NDArray[np.float64]:
    """Jacobian of the lever-model tip with respect to the fulcrum.

    Parameters
    ----------
    %(wrist_mm)s
    %(fulcrum_mm)s
    %(length_mm)s
    %(trusted)s

    Returns
    -------
    (n, 3, 3) float64
        ``dT_r / dA = (L / r) (I - e e^T)`` per sample (dimensionless).
    """
    wrist = checks.points("wrist_mm", wrist_mm, trusted=trusted)
    fulcrum = checks.vector3("fulcrum_mm", fulcrum_mm)
    length = _lengths(length_mm, wrist.shape[0])
    e, r = _lever(wrist, fulcrum)
    proj = np.eye(3)[None, :, :] - e[:, :, None] * e[:, None, :]
    return proj * (length / r)[:, None, None]


@fill_doc
def predicted_tip_cov_mm2(
    wrist_mm: npt.ArrayLike,
    fulcrum_mm: npt.ArrayLike,
    length_mm: npt.ArrayLike,
    fulcrum_cov_mm2: npt.ArrayLike,
    *,
    trusted: bool = False,
) -> npt.NDArray[np.float64]:
    """Covariance of the lever-model tip (hence of eps) due to the uncertainty of A.

    Parameters
    ----------
    %(wrist_mm)s
    %(fulcrum_mm)s
    %(length_mm)s
    fulcrum_cov_mm2 : (3, 3) array_like
        Covariance of A, mm^2.
    %(trusted)s

    Returns
    -------
    (n, 3, 3) float64
        ``J cov(A) J^T`` per sample, mm^2.
    """
    cov = np.asarray(fulcrum_cov_mm2, dtype=np.float64)
    if cov.shape != (3, 3):
        raise InvalidInputError(f"fulcrum_cov_mm2 has shape {cov.shape}, expected (3, 3)")
    checks.finite("fulcrum_cov_mm2", cov)
    jac = fulcrum_jacobian(wrist_mm, fulcrum_mm, length_mm, trusted=trusted)
    return np.einsum("nij,jk,nlk->nil", jac, cov, jac)


def error_norm_sd_mm(error_mm: npt.ArrayLike, cov_mm2: npt.ArrayLike) -> float:
    """First-order sd of ``|eps|`` when eps has covariance ``cov_mm2``: ``sqrt(u^T C u)``, mm.

    ``u = eps / |eps|``; at ``|eps| = 0``, where the norm has no direction, ``sqrt(trace C)``.
    """
    e = np.asarray(error_mm, dtype=np.float64)
    c = np.asarray(cov_mm2, dtype=np.float64)
    norm = float(np.sqrt(e @ e))
    if norm == 0.0:
        return float(np.sqrt(max(float(np.trace(c)), 0.0)))
    u = e / norm
    return float(np.sqrt(max(float(u @ c @ u), 0.0)))


#: The statistics of ``|eps|`` that :func:`error_norm_statistics` gives, in the order shown.
ERROR_STATISTICS = ("mean", "median", "rmse", "sd", "min", "max")


def error_norm_statistics(norms_mm: npt.ArrayLike) -> dict[str, float]:
    """The statistics of tip-error norms that trajectory-evaluation users expect (evo prints
    the same six): ``mean``, ``median``, ``rmse`` (root mean square), ``sd`` (the sample
    standard deviation, n - 1 in the denominator: NaN for fewer than two values), ``min`` and
    ``max``, mm; NaN for each when there is no value.
    """
    x = np.asarray(norms_mm, dtype=np.float64).ravel()
    if x.size == 0:
        return dict.fromkeys(ERROR_STATISTICS, float("nan"))
    return {
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "rmse": float(np.sqrt(np.mean(x * x))),
        "sd": float(x.std(ddof=1)) if x.size > 1 else float("nan"),
        "min": float(x.min()),
        "max": float(x.max()),
    }
