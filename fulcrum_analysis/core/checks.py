"""The checks of every layer: option values (one wording for the library and the command line)
and the core's arrays (shapes, finiteness, unit axes, weights).

The core functions with a ``trusted`` parameter check the session's arrays they are given
(:func:`points`, :func:`unit_axes`, the times' shape and order) unless called with
``trusted=True``: the arrays are then those of a :class:`~fulcrum_analysis.session.Session`,
checked where it was built, and the function skips those checks but none of its computations
(the axes are still normalised, by :func:`normalised`, the same operations as
:func:`unit_axes`), so that what it returns is the same, bit for bit. The analysis
(:func:`fulcrum_analysis.analysis.analyze_session`) calls them so.

:func:`check_option` raises with ``"name: expected ..., got ..."`` (after MNE-Python's
``_check_option``); :func:`option_problem` gives the ``"expected ..., got ..."`` part alone (the
command line prefixes the option's flag). ``allowed`` is a :class:`Range` of numbers or a
collection of the allowed values.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError

__all__ = [
    "AT_LEAST_ONE",
    "MIN_AXIS_NORM",
    "NON_NEGATIVE",
    "POSITIVE",
    "SEED",
    "Range",
    "check_option",
    "finite",
    "lines",
    "normalised",
    "option_problem",
    "points",
    "times",
    "to_ns",
    "unit_axes",
    "vector3",
    "weights",
]

T = TypeVar("T")


@dataclass(frozen=True)
class Range:
    """The allowed values of a numeric parameter: finite, above ``low``, at most ``high``.

    Attributes
    ----------
    low, high : float or None
        Bounds (None: unbounded on that side).
    low_open : bool
        ``low`` itself is refused (``> low`` rather than ``>= low``).
    integer : bool
        Worded as an integer (the value's type is the caller's).
    words : tuple of str
        Words accepted besides the numbers (e.g. ``"off"``), for the wording only.
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    integer: bool = False
    words: tuple[str, ...] = ()

    def __str__(self) -> str:
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.low_open else '>='} {self.low:g}")
        if self.high is not None:
            bounds.append(f"<= {self.high:g}")
        text = ("an integer " if self.integer else "a number ") + " and ".join(bounds)
        return " or ".join([text.strip(), *(repr(w) for w in self.words)])

    def admits(self, value: float) -> bool:
        """Whether ``value`` is finite and within the bounds."""
        if not math.isfinite(value):
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or value <= self.high


#: A strictly positive finite number (a duration, a length).
POSITIVE = Range(low=0.0, low_open=True)
#: Zero or more (a margin, a threshold).
NON_NEGATIVE = Range(low=0.0)
#: Counts of things (patients, worker processes).
AT_LEAST_ONE = Range(low=1, integer=True)
#: Seeds of numpy's generators, and indices.
SEED = Range(low=0, integer=True)


def option_problem(value: object, allowed: Range | Collection[object]) -> str | None:
    """What is wrong with ``value`` (``"expected ..., got ..."``), or None if it is allowed.

    ``allowed`` is a :class:`Range` for numbers, or the collection of the allowed values.
    """
    if isinstance(allowed, Range):
        kinds = (int, np.integer) if allowed.integer else (int, float, np.integer, np.floating)
        ok = (
            isinstance(value, kinds)
            and not isinstance(value, bool)
            and allowed.admits(float(value))
        )
        return None if ok else f"expected {allowed}, got {value!r}"
    try:  # the allowed values are names and numbers: a list or an array is none of them
        hash(value)
    except TypeError:
        pass
    else:
        if value in allowed:
            return None
    return f"expected one of {', '.join(repr(a) for a in allowed)}, got {value!r}"


def check_option(
    name: str,
    value: T,
    allowed: Range | Collection[object],
    *,
    error: type[FulcrumAnalysisError] = InvalidInputError,
) -> T:
    """Return ``value`` if ``allowed``; else raise ``error`` (a one-line message naming ``name``).

    The one wording of every argument check (after MNE-Python's ``_check_option``):
    ``"window_s: expected a number > 0, got nan"``,
    ``"structure: expected one of 'diagonal', 'full', got 'ful'"``.
    """
    problem = option_problem(value, allowed)
    if problem is not None:
        raise error(f"{name}: {problem}")
    return value


# -- the core's array checks: each raises InvalidInputError naming the parameter, what was
# expected and what was found ------------------------------------------------------------------

#: Smallest norm an axis may have before it is refused rather than normalised.
MIN_AXIS_NORM = 1e-9


def points(
    name: str, value: npt.ArrayLike, n: int | None = None, *, trusted: bool = False
) -> npt.NDArray[np.float64]:
    """Return ``value`` as a finite float64 array of shape (n, 3) (``trusted``: a Session's,
    the module docstring: not checked)."""
    arr = np.asarray(value, dtype=np.float64)
    if trusted:
        return arr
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
    norm = _row_norms(arr)
    if (norm < MIN_AXIS_NORM).any():
        i = int(np.argmin(norm))
        raise InvalidInputError(
            f"{name} has a zero-length direction at row {i} (norm {norm[i]:.3g}): "
            "every probe axis must be a non-zero vector"
        )
    return arr / norm[:, None]


def normalised(axis: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """``axis`` (n, 3) divided by its rows' norms: :func:`unit_axes` without its checks.

    The same operations, so the same bits, for axes that pass them; for a ``trusted`` caller
    (the module docstring), whose axes were checked where the session was built.
    """
    arr = np.asarray(axis, dtype=np.float64)
    return arr / _row_norms(arr)[:, None]


def lines(
    wrist_mm: npt.ArrayLike, axis: npt.ArrayLike, *, trusted: bool = False
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The lines ``(W_i, u_i)`` as the core fits them: the wrists (n, 3) and unit axes (n, 3),
    checked by :func:`points` and :func:`unit_axes`; ``trusted`` (a Session's arrays, the module
    docstring): not checked, the axes normalised all the same (:func:`normalised`)."""
    if trusted:
        return points("wrist_mm", wrist_mm, trusted=True), normalised(axis)
    wrist = points("wrist_mm", wrist_mm)
    return wrist, unit_axes("axis", axis, wrist.shape[0])


def times(
    name: str, value: npt.ArrayLike, n: int, *, trusted: bool = False
) -> npt.NDArray[np.float64]:
    """Return ``value`` as a finite float64 array of shape (n,), times in s (``trusted``: a
    Session's, not checked); their order is the caller's to check (its own words)."""
    t = np.asarray(value, dtype=np.float64)
    if not trusted:
        if t.shape != (n,):
            raise InvalidInputError(f"{name} has shape {t.shape}, expected ({n},)")
        finite(name, t)
    return t


def _row_norms(arr: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return np.sqrt(np.einsum("ij,ij->i", arr, arr))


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
