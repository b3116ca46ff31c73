"""The one wording of every check of an option value, for every layer and the command line.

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

from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError

__all__ = [
    "AT_LEAST_ONE",
    "NON_NEGATIVE",
    "POSITIVE",
    "SEED",
    "Range",
    "check_option",
    "option_problem",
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
