"""The ``fulcrum-analysis`` command line (typer). See ``fulcrum-analysis --help``."""

from __future__ import annotations

import sys

try:  # loading the commands takes seconds (matplotlib, pandas): Ctrl-C then is one line too
    from fulcrum_analysis.cli._app import app

    # Each module registers its commands on ``app`` when imported, and --help lists them in this
    # order (the order of the work: look at a file, analyse it, simulate, report), not
    # alphabetically.
    # isort: off
    from fulcrum_analysis.cli import info as _info  # noqa: F401
    from fulcrum_analysis.cli import analyze as _analyze  # noqa: F401
    from fulcrum_analysis.cli import replay as _replay  # noqa: F401
    from fulcrum_analysis.cli import convert as _convert  # noqa: F401
    from fulcrum_analysis.cli import simulate as _simulate  # noqa: F401
    from fulcrum_analysis.cli import simulate_control as _simulate_control  # noqa: F401
    from fulcrum_analysis.cli import report as _report  # noqa: F401
    from fulcrum_analysis.cli import compare as _compare  # noqa: F401

    # isort: on
    from fulcrum_analysis.cli._help import reflow_help

    reflow_help(app)
except KeyboardInterrupt:
    sys.stderr.write("interrupted\n")
    raise SystemExit(130) from None

__all__ = ["app", "main"]


def _interrupted(exit: SystemExit) -> bool:
    """Whether typer ended with 130 for a Ctrl-C it caught itself (while it parsed the
    arguments, before a command ran), which it does without a word."""
    seen = exit.__context__
    while seen is not None:
        if isinstance(seen, KeyboardInterrupt):
            return True
        seen = seen.__cause__ or (None if seen.__suppress_context__ else seen.__context__)
    return False


def main() -> None:
    """Entry point of the ``fulcrum-analysis`` script."""
    try:
        app()
    except KeyboardInterrupt:  # while typer builds the commands, before its own handling
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    except SystemExit as exit:
        if exit.code == 130 and _interrupted(exit):
            sys.stderr.write("interrupted\n")
        raise
