"""An on-line estimator of J run over recorded arrays, sample by sample (:func:`replay`), and
what it produced (:class:`JacobianTrack`). The estimators are those of
:mod:`fulcrum_analysis.core.jacobian`. Pure numpy: no files, no plotting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.jacobian import JacobianEstimator, Structure
from fulcrum_analysis.errors import InvalidInputError

__all__ = ["JacobianTrack", "replay"]

_FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class JacobianTrack:
    """What an estimator produced over a recording (:func:`replay`).

    Attributes
    ----------
    estimate : (n, 3, 3) float64
        J after each sample (dimensionless).
    updated : (n,) bool
        Whether the sample passed the guard and changed the estimator's information.
    covariance : (n, p, p) float64 or None
        Covariance of the unknown entries after each sample, for estimators that have one.
    structure : {"diagonal", "full"}
        The estimator's structure.
    name : str
        The estimator's name.
    """

    estimate: _FloatArray
    updated: npt.NDArray[np.bool_]
    covariance: _FloatArray | None
    structure: Structure
    name: str

    @property
    def params(self) -> _FloatArray:
        """(n, p) the unknown entries after each sample."""
        if self.structure == "diagonal":
            return self.estimate[:, [0, 2], [0, 2]]
        return self.estimate[:, [0, 0, 2, 2], [0, 2, 0, 2]]


@fill_doc
def replay(
    estimator: JacobianEstimator,
    wrist_mm: npt.ArrayLike,
    tip_mm: npt.ArrayLike,
    *,
    reset: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> JacobianTrack:
    """Run ``estimator`` over a recording, sample by sample.

    Parameters
    ----------
    estimator
        Any :class:`JacobianEstimator`; it is modified (left in its final state).
    wrist_mm : (n, 3) float
        Wrist centres W, mm, in time order.
    %(tip_mm)s
    reset
        Start from the estimator's initial state (default) rather than where it is.
    progress
        Called as ``progress(done, total)`` every few thousand samples and at the end.

    Returns
    -------
    JacobianTrack
        The estimate (and covariance) after each sample.
    """
    w = np.asarray(wrist_mm, dtype=np.float64)
    t = np.asarray(tip_mm, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 3:
        raise InvalidInputError(f"wrist_mm has shape {w.shape}, expected (n, 3)")
    if t.shape != w.shape:
        raise InvalidInputError(f"tip_mm has shape {t.shape}, expected {w.shape} like wrist_mm")
    for name, arr in (("wrist_mm", w), ("tip_mm", t)):
        bad = ~np.isfinite(arr).all(axis=1)
        if bad.any():
            raise InvalidInputError(
                f"{name} is not finite (NaN or Inf) at row {int(np.flatnonzero(bad)[0])} "
                f"of {arr.shape[0]}: drop or repair those samples first"
            )
    n = w.shape[0]
    if reset:
        estimator.reset()
    est = np.empty((n, 3, 3))
    upd = np.zeros(n, dtype=bool)
    first_cov = estimator.covariance
    cov = None if first_cov is None else np.empty((n, *first_cov.shape))
    every = 5000
    for k in range(n):
        estimator.update(w[k], t[k])
        est[k] = estimator.estimate
        upd[k] = estimator.last_updated
        if cov is not None:
            c = estimator.covariance
            assert c is not None
            cov[k] = c
        if progress is not None and (k + 1) % every == 0:
            progress(k + 1, n)
    if progress is not None:
        progress(n, n)
    return JacobianTrack(
        estimate=est,
        updated=upd,
        covariance=cov,
        structure=estimator.structure,
        name=estimator.name,
    )
