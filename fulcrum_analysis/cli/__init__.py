"""The ``fulcrum-analysis`` command line (typer). See ``fulcrum-analysis --help``."""

from __future__ import annotations

from fulcrum_analysis.cli._app import app

# Each module registers its commands on ``app`` when imported; the order is the order of --help.
from fulcrum_analysis.cli import info as _info  # noqa: E402,F401
from fulcrum_analysis.cli import analyze as _analyze  # noqa: E402,F401
from fulcrum_analysis.cli import report as _report  # noqa: E402,F401
from fulcrum_analysis.cli import simulate as _simulate  # noqa: E402,F401
from fulcrum_analysis.cli import simulate_control as _simulate_control  # noqa: E402,F401

__all__ = ["app", "main"]


def main() -> None:
    """Entry point of the ``fulcrum-analysis`` script."""
    app()
