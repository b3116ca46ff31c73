"""The fulcrum definitions: which samples of a session the fulcrum A is fitted on.

One registry, :data:`DEFINITIONS`, in the order the tables and figures show them (the paper's
first). The analysis (:func:`fulcrum_analysis.analysis.analyze_session`) computes every one of
them, the command line's ``--fulcrum-from`` offers them, and the report's text and the README's
sensitivity table describe them, all from these entries. What each one fits A on:

``all``
    Every sample: the paper's fit, and in-sample (each core's own pose is in the fit).
``survey``
    The samples before the first core: A registered before any core is taken (the prospective
    question).
``holds``
    The samples inside the locked holds detected from the wrist's motion
    (:mod:`fulcrum_analysis.core.holds`).
``sites``
    The pose sample nearest each core, one line per core.
``cross``
    Leave one core out: core i's error with A fitted on every sample but those of the core's
    hold and those within ``cross_exclude_s`` of its stamp (:mod:`fulcrum_analysis.core.crossval`).

A definition that fits A on a subset of the samples (``survey``, ``holds``, ``sites``) says
which in its entry (:attr:`Definition.select`), so that another such definition is one more
entry; ``all`` (the analysis's own fit) and ``cross`` (one A per core) are computed by the
analysis itself. The module imports numpy only: the command line reads it without importing
the analysis.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.core.checks import check_option
from fulcrum_analysis.core.crossval import DEFAULT_EXCLUDE_S

if TYPE_CHECKING:
    from fulcrum_analysis.core.holds import Holds

__all__ = [
    "DEFAULT_DEFINITION",
    "DEFINITIONS",
    "Definition",
    "SampleChoice",
    "Samples",
    "definition",
]


@dataclass(frozen=True, eq=False)
class Samples:
    """What a definition chooses its samples from: one session's stamps, cores and holds.

    Attributes
    ----------
    stamp_ns : (n,) int64
        Sample stamps, ns, strictly increasing.
    event_stamp_ns : (k,) int64
        The biopsy cores' stamps, ns (k >= 1: a definition of a subset needs cores).
    event_indices : (k,) intp
        Index of the pose sample nearest each core.
    holds : Holds
        The locked holds detected from the wrist's motion.
    """

    stamp_ns: npt.NDArray[np.int64]
    event_stamp_ns: npt.NDArray[np.int64]
    event_indices: npt.NDArray[np.intp]
    holds: Holds


@dataclass(frozen=True, eq=False)
class SampleChoice:
    """The samples a definition fits A on, or why it cannot.

    Attributes
    ----------
    mask : (n,) bool
        The samples chosen.
    where : str
        Where they are, in words for a message (``"before the first core"``).
    reason : str or None
        Why A cannot be fitted on them whatever their number (None: it can be tried).
    """

    mask: npt.NDArray[np.bool_]
    where: str
    reason: str | None = None


def _survey(s: Samples) -> SampleChoice:
    return SampleChoice(s.stamp_ns < s.event_stamp_ns.min(), "before the first core")


def _holds(s: Samples) -> SampleChoice:
    reason = None if s.holds.determined else (s.holds.reason or "the holds are not determined")
    return SampleChoice(s.holds.mask, "inside the detected locked holds", reason)


def _sites(s: Samples) -> SampleChoice:
    mask = np.zeros(s.stamp_ns.size, dtype=bool)
    mask[s.event_indices] = True
    return SampleChoice(mask, "at the cores (one line per core)")


@dataclass(frozen=True)
class Definition:
    """One fulcrum definition, an entry of :data:`DEFINITIONS`.

    Attributes
    ----------
    name : str
        Its key: the ``--fulcrum-from`` of the command line, a key of ``definitions`` in
        ``analyze --json`` and the ``definition`` column of the report's tables.
    summary : str
        A few words on the samples it uses, as the command line's help and the report's text
        show them.
    description : str
        The samples it uses, in a sentence's words (the README's sensitivity table).
    select : callable or None
        ``select(samples) -> SampleChoice``: the subset of a session's samples (a
        :class:`Samples`) A is fitted on, with the analysis's estimator. None for ``all`` and
        ``cross``, which the analysis computes itself.
    """

    name: str
    summary: str
    description: str
    select: Callable[[Samples], SampleChoice] | None = None


#: Every fulcrum definition by name, the paper's first (the order of every table and figure).
DEFINITIONS: dict[str, Definition] = {
    d.name: d
    for d in (
        Definition(
            "all",
            "every sample, the paper's; in-sample",
            "every pose sample (the paper's; in-sample)",
        ),
        Definition(
            "survey",
            "before the first core: A known before any core",
            "the samples before the first core (A known before any core is taken)",
            _survey,
        ),
        Definition(
            "holds",
            "the locked holds; in-sample: each core's own hold is in the fit",
            "the samples inside the locked holds (detected from the wrist's motion; in-sample: "
            "each core's own hold is in the fit)",
            _holds,
        ),
        Definition(
            "sites",
            "one pose per core; in-sample: each core's own line is in the fit",
            "the pose nearest each core (one line per core; in-sample: its own line is in the fit)",
            _sites,
        ),
        Definition(
            "cross",
            "leave one core out: its hold and the samples near its stamp",
            "every sample except the core's hold and those within "
            f"{DEFAULT_EXCLUDE_S:g} s of it (leave one core out)",
        ),
    )
}
#: The paper's definition, the default everywhere.
DEFAULT_DEFINITION = "all"


def definition(name: str) -> Definition:
    """The definition ``name`` of :data:`DEFINITIONS`.

    The one check of a definition's name: anything else raises
    :class:`~fulcrum_analysis.errors.InvalidInputError`
    (``"fulcrum_from: expected one of 'all', 'survey', ..., got 'none'"``).
    """
    return DEFINITIONS[check_option("fulcrum_from", name, DEFINITIONS)]
