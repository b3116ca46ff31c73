"""The one rule for output directories that a command replaces or writes into.

An output directory is accepted when it is absent, empty, or recognisably an earlier output of
the same command (``is_ours``); anything else is the user's and is never replaced or written
into. ``report``/``demo``, ``simulate control`` and the reproduction of ``reports/`` differ only
in how they recognise their own output.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from fulcrum_analysis._atomic import read_manifest
from fulcrum_analysis.errors import InvalidInputError

__all__ = ["GENERATOR", "check_replaceable_dir", "has_summary_by"]

#: What a cohort report's ``summary.json`` says in ``"generator"``: marks a directory that
#: ``report`` may replace, and that ``compare`` and ``--from-results`` read as a report.
GENERATOR = "fulcrum-analysis report"


def check_replaceable_dir(
    out_dir: str | os.PathLike[str],
    *,
    is_ours: Callable[[Path], bool],
    refusal: str,
    force: bool = False,
) -> None:
    """Raise :class:`InvalidInputError` unless ``out_dir`` is absent, empty or ``is_ours``.

    An earlier output that holds files it did not write itself (not in its list of files,
    :data:`~fulcrum_analysis._atomic.MANIFEST_NAME`: the user's notes, a notebook) is refused
    too, naming them, unless ``force``.

    Parameters
    ----------
    out_dir
        The output directory.
    is_ours
        Recognises an earlier output of the command; an ``OSError`` or a ``ValueError`` while
        it reads counts as "not ours".
    refusal
        The message of the error for a directory that is not ours (the path is prefixed).
    force
        Replace an earlier output even if it holds files of the user's (they are deleted).
    """
    out = Path(out_dir)
    if not out.exists():
        return
    if not out.is_dir():
        raise InvalidInputError(
            "exists and is not a directory: choose another output directory", path=out
        )
    if not any(out.iterdir()):
        return
    try:
        ours = is_ours(out)
    except (OSError, ValueError, AttributeError):  # UnicodeDecodeError is a ValueError
        ours = False
    if not ours:
        raise InvalidInputError(refusal, path=out)
    listed = read_manifest(out)
    if force or listed is None:  # no list: a report from before they had one
        return
    added = sorted(
        rel
        for p in out.rglob("*")
        if (p.is_symlink() or not p.is_dir())
        and (rel := p.relative_to(out).as_posix()) not in listed
    )
    if added:
        shown = ", ".join(added[:5]) + (f", ... ({len(added)} in all)" if len(added) > 5 else "")
        raise InvalidInputError(
            f"holds {len(added)} file(s) that fulcrum-analysis did not write ({shown}): "
            "replacing the directory would delete them; move them elsewhere, or pass "
            "force=True (--force) to delete them",
            path=out,
        )


def has_summary_by(generator: str) -> Callable[[Path], bool]:
    """``is_ours`` for outputs whose ``summary.json`` names ``generator``."""

    def check(out: Path) -> bool:
        doc = json.loads((out / "summary.json").read_text(encoding="utf-8"))
        return bool(doc.get("generator") == generator)

    return check
