"""Algebraic one-step pivot calibration, and the lines it turns tool poses into.

A tracked tool pivots about a fixed point. With the tool-to-tracker pose ``(R_i, t_i)`` of every
sample, the tip offset ``p`` (tool frame) and the pivot point ``q`` (tracker frame) satisfy
``R_i p + t_i = q``, i.e. the stacked linear least-squares problem::

    [R_i | -I] [p; q] = -t_i          (3n equations, 6 unknowns)

This is how a probe's wrist-to-tip offset is calibrated. Once ``p`` is known, every pose gives a
line through the tool origin ``t_i`` with direction ``R_i p / |p|`` that passes (up to noise)
through the pivot: recorded data with a published answer on which the fulcrum fit can be checked.

The RMS residual is the one scikit-surgery reports (``sksurgerycore.algorithms.pivot``): the root
mean square of the 3n entries of ``[R_i | -I] x + t_i``, that is
``sqrt(sum_i |R_i p + t_i - q|^2 / (3n))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.core import checks
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

__all__ = [
    "MIN_SINGULAR_RATIO",
    "PivotCalibration",
    "ToolLines",
    "pivot_calibration",
    "pivot_calibration_from_matrices",
    "pivot_lines",
    "rotations_from_quaternions",
]

#: Smallest accepted ratio of the smallest to the largest singular value of the stacked system;
#: below it the tool did not rotate enough (about two independent axes) to separate p from q.
MIN_SINGULAR_RATIO = 1e-6


@dataclass(frozen=True, eq=False)
class PivotCalibration:
    """Result of a pivot calibration.

    Attributes
    ----------
    tip_offset_mm : (3,) float64
        Tip offset p in the tool frame, mm.
    pivot_mm : (3,) float64
        Pivot point q in the tracker frame, mm.
    residuals_mm : (n, 3) float64
        ``R_i p + t_i - q`` per pose (the tip's scatter about the pivot), mm.
    rms_mm : float
        ``sqrt(sum |residual|^2 / (3n))`` (scikit-surgery's definition), mm.
    singular_values : (6,) float64
        Of the stacked (3n, 6) system, descending.
    n : int
        Number of poses.
    """

    tip_offset_mm: npt.NDArray[np.float64]
    pivot_mm: npt.NDArray[np.float64]
    residuals_mm: npt.NDArray[np.float64]
    rms_mm: float
    singular_values: npt.NDArray[np.float64]
    n: int

    @property
    def residual_norms_mm(self) -> npt.NDArray[np.float64]:
        """(n,) distance of each pose's tip from the pivot, mm."""
        return np.linalg.norm(self.residuals_mm, axis=1)


@dataclass(frozen=True, eq=False)
class ToolLines:
    """One line per tool pose, from the tool origin toward the calibrated tip.

    Attributes
    ----------
    origin_mm : (n, 3) float64
        Tool origin ``t_i``, mm (the "wrist" of the fulcrum fit).
    direction : (n, 3) float64
        Unit direction ``R_i p / |p|``.
    """

    origin_mm: npt.NDArray[np.float64]
    direction: npt.NDArray[np.float64]


def _poses(
    rotations: npt.ArrayLike, translations_mm: npt.ArrayLike
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    rot = np.asarray(rotations, dtype=np.float64)
    if rot.ndim != 3 or rot.shape[1:] != (3, 3):
        raise InvalidInputError(f"rotations has shape {rot.shape}, expected (n, 3, 3)")
    checks.finite("rotations", rot)
    trans = checks.points("translations_mm", translations_mm, rot.shape[0])
    return rot, trans


def pivot_calibration(rotations: npt.ArrayLike, translations_mm: npt.ArrayLike) -> PivotCalibration:
    """Algebraic one-step pivot calibration (least squares on the stacked system).

    Parameters
    ----------
    rotations : (n, 3, 3) array_like
        Tool-to-tracker rotations R_i.
    translations_mm : (n, 3) array_like
        Tool origin in the tracker frame t_i, mm.

    Returns
    -------
    PivotCalibration

    Raises
    ------
    InvalidInputError
        Bad shapes or NaN.
    IllConditionedError
        Fewer than 2 poses, or the tool did not rotate enough (see :data:`MIN_SINGULAR_RATIO`).
    """
    rot, trans = _poses(rotations, translations_mm)
    n = rot.shape[0]
    if n < 2:
        raise IllConditionedError(f"pivot calibration needs at least 2 poses, got {n}")
    blocks = np.empty((n, 3, 6))
    blocks[:, :, :3] = rot
    blocks[:, :, 3:] = -np.eye(3)
    a = blocks.reshape(3 * n, 6)
    b = -trans.reshape(3 * n)
    sol, _, _, sing = np.linalg.lstsq(a, b, rcond=None)
    x = np.asarray(sol, dtype=np.float64)
    sv = np.asarray(sing, dtype=np.float64)
    if sv[-1] < MIN_SINGULAR_RATIO * sv[0]:
        raise IllConditionedError(
            f"pivot calibration is ill-conditioned: singular values of the stacked system range "
            f"from {sv[0]:.3g} to {sv[-1]:.3g} (ratio below {MIN_SINGULAR_RATIO:g}) "
            f"over {n} poses: "
            "the tool must rotate about the pivot in more than one direction"
        )
    p, q = x[:3], x[3:]
    res = np.einsum("nij,j->ni", rot, p) + trans - q
    return PivotCalibration(
        tip_offset_mm=p,
        pivot_mm=q,
        residuals_mm=res,
        rms_mm=float(np.sqrt(np.einsum("ij,ij->", res, res) / (3 * n))),
        singular_values=sv,
        n=n,
    )


def pivot_calibration_from_matrices(matrices: npt.ArrayLike) -> PivotCalibration:
    """:func:`pivot_calibration` from homogeneous tool-to-tracker matrices.

    Parameters
    ----------
    matrices : (n, 4, 4) array_like
        Poses; rotation in ``[:3, :3]``, translation (mm) in ``[:3, 3]``.
    """
    m = np.asarray(matrices, dtype=np.float64)
    if m.ndim != 3 or m.shape[1:] != (4, 4):
        raise InvalidInputError(f"matrices has shape {m.shape}, expected (n, 4, 4)")
    return pivot_calibration(m[:, :3, :3], m[:, :3, 3])


def pivot_lines(
    rotations: npt.ArrayLike, translations_mm: npt.ArrayLike, tip_offset_mm: npt.ArrayLike
) -> ToolLines:
    """Lines from each tool origin toward its tip, for a fulcrum fit.

    Parameters
    ----------
    rotations : (n, 3, 3) array_like
        Tool-to-tracker rotations R_i.
    translations_mm : (n, 3) array_like
        Tool origins t_i, mm.
    tip_offset_mm : (3,) array_like
        Tip offset p in the tool frame, mm (non-zero).

    Returns
    -------
    ToolLines
    """
    rot, trans = _poses(rotations, translations_mm)
    p = checks.vector3("tip_offset_mm", tip_offset_mm)
    norm = float(np.linalg.norm(p))
    if norm < checks.MIN_AXIS_NORM:
        raise InvalidInputError("tip_offset_mm is zero: the lines have no direction")
    return ToolLines(origin_mm=trans.copy(), direction=np.einsum("nij,j->ni", rot, p / norm))


def rotations_from_quaternions(quat_xyzw: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Rotation matrices from quaternions ``(x, y, z, w)`` (scalar last, as ROS and LSQRRecipes).

    Parameters
    ----------
    quat_xyzw : (n, 4) array_like
        Quaternions; normalised here (zero-norm ones are refused).

    Returns
    -------
    (n, 3, 3) float64
    """
    q = np.asarray(quat_xyzw, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise InvalidInputError(f"quat_xyzw has shape {q.shape}, expected (n, 4)")
    checks.finite("quat_xyzw", q)
    norm = np.linalg.norm(q, axis=1)
    if (norm < checks.MIN_AXIS_NORM).any():
        i = int(np.argmin(norm))
        raise InvalidInputError(f"quat_xyzw has a zero-norm quaternion at row {i}")
    x, y, z, w = (q / norm[:, None]).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
