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

This module holds names and words only (no arrays): the command line reads it without importing
the analysis.
"""

from __future__ import annotations

from dataclasses import dataclass

from fulcrum_analysis.core.checks import check_option
from fulcrum_analysis.core.crossval import DEFAULT_EXCLUDE_S

__all__ = ["DEFAULT_DEFINITION", "DEFINITIONS", "Definition", "definition"]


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
    """

    name: str
    summary: str
    description: str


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
        ),
        Definition(
            "holds",
            "the locked holds; in-sample: each core's own hold is in the fit",
            "the samples inside the locked holds (detected from the wrist's motion; in-sample: "
            "each core's own hold is in the fit)",
        ),
        Definition(
            "sites",
            "one pose per core; in-sample: each core's own line is in the fit",
            "the pose nearest each core (one line per core; in-sample: its own line is in the fit)",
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
