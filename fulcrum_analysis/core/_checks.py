"""Array checks shared by the core modules (shapes, finiteness, unit axes).

Every check raises :class:`~fulcrum_analysis.errors.InvalidInputError` with a one-line message that
names the parameter, what was expected and what was found. The checks of option values (numbers in
a range, one of a set of values) are :mod:`fulcrum_analysis.core.checks`, used by every layer.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import InvalidInputError

#: Smallest norm an axis may have before it is refused rather than normalised.
MIN_AXIS_NORM = 1e-9


def points(name: str, value: npt.ArrayLike, n: int | None = None) -> npt.NDArray[np.float64]:
    """Return ``value`` as a finite float64 array of shape (n, 3)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or (n is not None and arr.shape[0] != n):
        want = "(n, 3)" if n is None else f"({n}, 3)"
        raise InvalidInputError(f"{name} has shape {arr.shape}, expected {want}")
    finite(name, arr)
    return arr


def vector3(name: str, value: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Return ``value`` as a finite float64 array of shape (3,)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise InvalidInputError(f"{name} has shape {arr.shape}, expected (3,)")
    finite(name, arr)
    return arr


def finite(name: str, arr: npt.NDArray[np.float64]) -> None:
    """Raise if ``arr`` holds NaN or Inf, naming the first bad row."""
    ok = np.isfinite(arr)
    if not ok.all():
        bad = ~ok.reshape(arr.shape[0], -1).all(axis=1) if arr.ndim > 1 else ~ok
        idx = np.flatnonzero(bad)
        raise InvalidInputError(
            f"{name} is not finite (NaN or Inf) at row {int(idx[0])} of {arr.shape[0]} "
            f"({idx.size} such rows): drop or repair those samples first"
        )


def unit_axes(name: str, value: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    """Return ``value`` as (n, 3) unit vectors; refuse zero-length or non-finite axes."""
    arr = points(name, value, n)
    norm = np.sqrt(np.einsum("ij,ij->i", arr, arr))
    if (norm < MIN_AXIS_NORM).any():
        i = int(np.argmin(norm))
        raise InvalidInputError(
            f"{name} has a zero-length direction at row {i} (norm {norm[i]:.3g}): "
            "every probe axis must be a non-zero vector"
        )
    return arr / norm[:, None]


def weights(value: npt.ArrayLike | None, n: int) -> npt.NDArray[np.float64] | None:
    """Return ``value`` as (n,) finite non-negative weights, or None."""
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise InvalidInputError(f"weights has shape {arr.shape}, expected ({n},)")
    finite("weights", arr)
    if (arr < 0).any():
        i = int(np.flatnonzero(arr < 0)[0])
        raise InvalidInputError(f"weights must be >= 0, found {arr[i]:.6g} at row {i}")
    return arr


def to_ns(t_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Times in s as int64 nanoseconds, the integers a recording's stamps are.

    ``round(t * 1e9)``: exact for times computed as ``(stamp_ns - start_ns) * 1e-9`` (float64
    holds such a time to 1e-16 relative, under half a nanosecond for sessions shorter than 50
    days), so a window's edge compares stamps as recorded, not their rounded seconds.
    """
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)
