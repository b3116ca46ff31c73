"""Option values checked as usage errors: exit 2, naming the option, in one wording.

The wording is :func:`fulcrum_analysis.core.checks.option_problem`'s (the library's checks say the
same); typer prefixes it with the option, e.g.
``Invalid value for '--window-s': expected a number > 0 or 'off', got 'nan'``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Annotated, Any

import typer

from fulcrum_analysis.core.checks import (
    AT_LEAST_ONE,
    NON_NEGATIVE,
    POSITIVE,
    SEED,
    Range,
    option_problem,
)
from fulcrum_analysis.core.fulcrum import FULCRUM_ESTIMATORS

__all__ = [
    "AT_LEAST_ONE",
    "NON_NEGATIVE",
    "POSITIVE",
    "SEED",
    "WINDOW",
    "Range",
    "WindowS",
    "checked",
    "choices",
    "estimator_help",
]

#: ``--window-s`` of ``analyze`` and ``report``: one meaning, a window in s or no tracker.
WINDOW = Range(low=0.0, low_open=True, words=("off",))


def checked(allowed: Range | Collection[object]) -> Callable[[Any], Any]:
    """A typer ``callback``: a value outside ``allowed`` is a usage error naming the option."""

    def callback(value: Any) -> Any:
        problem = None if value is None else option_problem(value, allowed)
        if problem is not None:
            raise typer.BadParameter(problem)
        return value

    return callback


def choices(registry: Mapping[str, object] | Sequence[str]) -> dict[str, Any]:
    """``typer.Option`` arguments for a choice among the names of a registry (a mapping of name
    to entry, or a tuple of names): ``--help`` shows them as ``lsq|robust``, and a name outside
    the registry is a usage error in :func:`~fulcrum_analysis.core.checks.option_problem`'s
    words, the library's (``Invalid value for '--estimator': expected one of 'lsq', 'robust',
    got 'mean'``)."""
    return {"metavar": "|".join(registry), "callback": checked(registry)}


def estimator_help() -> str:
    """``--estimator``'s help: every fulcrum estimator of the registry with its description."""
    return "; ".join(f"{e.name}: {e.description}" for e in FULCRUM_ESTIMATORS.values())


def _window(text: str | float) -> float | None:
    if isinstance(text, float):  # the default
        return text
    if text.strip().lower() == "off":
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not WINDOW.admits(value):  # the words of option_problem, with the text as typed
        raise typer.BadParameter(f"expected {WINDOW}, got {text!r}")
    return value


WindowS = Annotated[
    float | None,
    typer.Option(
        "--window-s",
        parser=_window,
        metavar="S|off",
        help="Window of the moving-fulcrum tracker, s ('off': no tracker).",
    ),
]
