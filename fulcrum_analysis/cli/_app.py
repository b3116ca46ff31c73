"""The typer application object and what every command shares.

Each command lives in its own module of this package and registers itself on :data:`app`;
``fulcrum_analysis.cli`` imports them all. Commands parse, call one public function, print, and
turn errors into exit codes (DESIGN.md §4): 0 success, 1 bad data (one line on stderr), 2 usage.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
)

from fulcrum_analysis import __version__
from fulcrum_analysis.errors import FulcrumAnalysisError

app = typer.Typer(
    name="fulcrum-analysis",
    help=(
        "How wrong is the fixed-fulcrum lever model for a probe through an orifice? "
        "Load MCAP sessions, fit the fulcrum, compute tip errors, simulate, report."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

F = TypeVar("F", bound=Callable[..., Any])


def fail(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr and return the exit to raise (code 1)."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=1)


def handle_errors(func: F) -> F:
    """Turn the package's errors (and unreadable files) into one line on stderr and exit 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except FulcrumAnalysisError as err:
            raise fail(str(err)) from None
        except OSError as err:  # missing file, permission, disk full: no traceback either
            where = f"{err.filename}: " if err.filename else ""
            raise fail(f"{where}{err.strerror or err}") from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(code=130) from None

    return wrapper  # type: ignore[return-value]


def refuse_overwriting_input(out: str | Path | None, *inputs: Path) -> None:
    """Exit 1 if the output ``out`` is one of the input files: inputs are never modified."""
    if out is None or str(out) == "-" or not Path(out).exists():
        return
    for path in inputs:
        if path.exists() and os.path.samefile(out, path):
            raise fail(
                f"{out}: is the input file; choose another output (inputs are never modified)"
            )


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"fulcrum-analysis {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            callback=_version_callback,
            is_eager=True,
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
    """How wrong is the fixed-fulcrum lever model for a probe through an orifice?"""


PoseTopic = Annotated[
    str,
    typer.Option("--pose-topic", help="Topic of the probe pose (geometry_msgs/msg/PoseStamped)."),
]
TipTopic = Annotated[
    str,
    typer.Option("--tip-topic", help="Topic of the measured tip (geometry_msgs/msg/PointStamped)."),
]
EventsTopic = Annotated[
    str,
    typer.Option(
        "--events-topic", help="Topic of the biopsy events (fulcrum_msgs/msg/BiopsyEvent)."
    ),
]


def stderr_is_tty() -> bool:
    """Whether to draw progress bars (only on an interactive terminal)."""
    return sys.stderr.isatty()


def console(*, stderr: bool = False) -> Console:
    """A rich console for tables; into a pipe or a file it is 120 columns wide rather than
    rich's 80, so that a table of six estimators or eight columns is not cut."""
    stream = sys.stderr if stderr else sys.stdout
    return Console(
        stderr=stderr, highlight=False, soft_wrap=True, width=None if stream.isatty() else 120
    )


class ProgressHook:
    """The ``progress(done, total)`` callback the library takes, drawing one rich task."""

    def __init__(self, bar: Progress, task: TaskID) -> None:
        self._bar, self._task = bar, task

    def __call__(self, done: int, total: int) -> None:
        self._bar.update(self._task, completed=done, total=total)

    def stage(self, description: str) -> None:
        """Start a new stage of the work under another description."""
        self._bar.update(self._task, description=description, completed=0, total=None)


@contextmanager
def progress_bar(description: str) -> Iterator[ProgressHook]:
    """A progress bar on stderr, drawn only on a terminal (never into a pipe or a log file)."""
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
        disable=not stderr_is_tty(),
    ) as bar:
        yield ProgressHook(bar, bar.add_task(description, total=None))
