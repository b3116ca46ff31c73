"""The typer application object and what every command shares.

Each command lives in its own module of this package and registers itself on :data:`app`;
``fulcrum_analysis.cli`` imports them all. Commands parse, call one public function, print, and
turn errors into exit codes (docs/design/cli.md): 0 success, 1 bad data (one line on stderr),
2 usage.
"""

from __future__ import annotations

import functools
import inspect
import math
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, TypeVar

import typer

from fulcrum_analysis._text import printable
from fulcrum_analysis.cli._help import plain_help
from fulcrum_analysis.cli._options import POSITIVE, checked, choices
from fulcrum_analysis.errors import FulcrumAnalysisError, MissingFileError

# the option types and defaults only: the readers, the analysis and the report are imported by
# the command that runs (``fulcrum-analysis --help`` or a one-line error takes a fraction of a
# second, benchmarks/bench_cli_start.py)
from fulcrum_analysis.io import (
    AXIS_OFFSET_NOTE_DEG,
    CSV_TIME_UNITS,
    CSV_UNITS,
    JOINTS_TOPIC,
    LOAD_SOURCES,
    LOAD_TIMES,
    LoadOptions,
    SessionTopics,
    probe_axis_vector,
)

if TYPE_CHECKING:
    from rich.console import Console
    from rich.progress import Progress, TaskID

    from fulcrum_analysis.session import Session

plain_help()
app = typer.Typer(
    name="fulcrum-analysis",
    help=(
        "How wrong is the fixed-fulcrum lever model for a probe through an orifice? "
        "Load recordings (MCAP, rosbag2, ROS 1 bags, joint logs), fit the fulcrum, "
        "compute tip errors, simulate, report."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

F = TypeVar("F", bound=Callable[..., Any])

#: ``--robot free-wrist``: the example robot bundled with the package (io.robot.free_wrist_urdf).
BUNDLED_ROBOT = "free-wrist"


def say(text: object, *, err: bool = False) -> None:
    """Print one line (stdout, or stderr with ``err``), file-derived text in it made safe.

    Every line a command prints that may hold text from a file (a patient id, a topic name, a
    file name, an error message quoting them) goes through here, :func:`fail` or
    :func:`console`: one sanitiser, :func:`fulcrum_analysis._text.printable`, so that an escape
    sequence in a file never reaches the terminal and a line stays one line.
    """
    typer.echo(printable(text), err=err)


def fail(message: str) -> typer.Exit:
    """Print ``error: message`` on stderr (one line, made safe) and return the exit to raise."""
    say(f"error: {message}", err=True)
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


#: How many members of an input folder are compared with an output (a rosbag2 folder holds a
#: few; a folder of thousands is not a recording, and its members are not all read).
_MAX_MEMBERS = 10_000


def _identity(path: Path) -> tuple[int, int] | None:
    """``(st_dev, st_ino)`` of the file ``path`` names (symlinks followed), None if none."""
    try:
        st = path.stat()
    except (OSError, ValueError):
        return None
    return st.st_dev, st.st_ino


def _members(folder: Path) -> list[Path]:
    """The files and folders under ``folder`` (at most :data:`_MAX_MEMBERS`)."""
    found: list[Path] = []
    for root, dirs, files in os.walk(folder):
        found += [Path(root, name) for name in (*dirs, *files)]
        if len(found) >= _MAX_MEMBERS:
            break
    return found[:_MAX_MEMBERS]


def refuse_overwriting_input(
    out: str | Path | None, *inputs: Path | str | None, cohort: Path | None = None
) -> None:
    """Exit 1 if writing the output ``out`` would replace or enter one of the ``inputs``.

    An input is every file a command reads: a recording file or folder (each member of a
    rosbag2 folder is an input), a URDF, an events CSV, a budget file. ``out`` is refused if
    it is an input or a member of an input folder under any name (its resolved path, or the same
    ``(st_dev, st_ino)``: a symlink or a hard link), if it lies inside an input folder (a new
    file in a recording's folder is read as part of it, or changes it), or if an input lies
    inside it (an output directory is replaced). A ``cohort`` directory is a folder of inputs
    that ``out`` may be written into (a report beside the sessions) but may not be or hold.
    Inputs are never modified.
    """
    if out is None or str(out) == "-":
        return
    target = Path(out)
    try:
        real = target.resolve()
    except (OSError, RuntimeError, ValueError):  # a symlink loop: the write fails on its own
        return
    out_id = _identity(target)
    # the folders out would be written into, by their identity (a bind mount, a second name)
    above = {i for i in map(_identity, [real, *real.parents]) if i is not None}
    for given in (*inputs, cohort):
        if given is None:
            continue
        path = Path(given)
        ident = _identity(path)
        if ident is None:
            continue
        root = path.resolve()
        is_folder = path.is_dir()
        if real == root or (out_id is not None and out_id == ident):
            what = "input folder" if is_folder else "input file"
            shown = "" if str(path) == str(out) else f" {path}"
            raise fail(
                f"{out}: is the {what}{shown}; choose another output (inputs are never modified)"
            )
        if is_folder and given is not cohort and (root in real.parents or ident in above):
            raise fail(
                f"{out}: is inside the input folder {path}; choose an output outside it "
                "(inputs are never modified)"
            )
        if real in root.parents:
            raise fail(
                f"{out}: holds the input {path}; choose an output that does not contain it "
                "(inputs are never modified)"
            )
        if is_folder and given is not cohort and out_id is not None:
            for member in _members(path):
                if _identity(member) == out_id:
                    raise fail(
                        f"{out}: is the input file {member} (the same file under another "
                        "name); choose another output (inputs are never modified)"
                    )


def require_input(path: Path) -> None:
    """Exit 1 with the readers' own line (``error: FILE: does not exist``) if the input ``path``
    does not exist, checked before the command imports its readers and its analysis: a
    mistyped name is refused in a fraction of a second, not after the imports."""
    if not os.path.exists(path):
        raise fail(str(MissingFileError("does not exist", path=path)))


def option_inputs(load: LoadOptions) -> list[Path]:
    """The files the loading options name beside the recording (the robot model, the events
    CSV)."""
    named = [None if load.robot is None else load.robot.urdf, load.events_csv]
    return [Path(p) for p in named if p is not None]


def refuse_events_csv(load: LoadOptions, *recordings: Path) -> None:
    """A usage error (exit 2) if ``--events`` is given with a recording that is not a CSV."""
    if load.events_csv is not None:
        for path in recordings:
            if path.suffix.lower() != ".csv" or path.is_dir():
                raise typer.BadParameter(
                    f"applies to CSV input only, not {path}", param_hint="--events"
                )


def _version_callback(value: bool) -> None:
    if value:
        from fulcrum_analysis._version import __version__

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


def _probe_axis(text: str | None) -> str | None:
    if text is None:
        return None
    try:
        probe_axis_vector(text.strip())
    except FulcrumAnalysisError as err:
        raise typer.BadParameter(str(err), param_hint="--probe-axis") from None
    return text.strip()


def _tip_offset(text: str | None) -> tuple[float, float, float] | None:
    if text is None:
        return None
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise typer.BadParameter(
            f"expected three numbers X,Y,Z (mm), got {text!r}", param_hint="--tip-offset-mm"
        )
    return values[0], values[1], values[2]


#: The options of every command that loads sessions, defined once (name, annotation, default).
_LOADING: list[tuple[str, Any, Any]] = [
    (
        "pose_topic",
        Annotated[
            str,
            typer.Option(
                "--pose-topic",
                help="Topic of the probe pose (geometry_msgs PoseStamped): the frame of "
                "the instrument's shaft, not a tip frame after a bending wrist.",
            ),
        ],
        SessionTopics.pose,
    ),
    (
        "tip_topic",
        Annotated[
            str | None,
            typer.Option(
                "--tip-topic",
                help="Topic of the measured tip (geometry_msgs PointStamped); a topic "
                f"named here must exist.  [default: {SessionTopics.tip}, optional]",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "events_topic",
        Annotated[
            str | None,
            typer.Option(
                "--events-topic",
                help="Topic of the biopsy events (fulcrum_msgs BiopsyEvent); a topic named "
                f"here must exist.  [default: {SessionTopics.events}]",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "pose_frames",
        Annotated[
            tuple[str, str] | None,
            typer.Option(
                "--pose-frames",
                metavar="BASE PROBE",
                help="Take the probe pose from /tf + /tf_static: the chain of transforms from "
                "frame BASE to frame PROBE (instead of --pose-topic); PROBE is a frame of the "
                "instrument's shaft, not a tip frame after a bending wrist.",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "probe_axis",
        Annotated[
            str | None,
            typer.Option(
                "--probe-axis",
                metavar="AXIS",
                help="The probe axis, from W toward the tip, in the pose's frame: +z, -z, +x, "
                "-x, +y, -y or any direction X,Y,Z (normalised).  [default: the direction of "
                "--tip-offset-mm if given (not with --robot), else +z]",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "tip_offset_mm",
        Annotated[
            str | None,
            typer.Option(
                "--tip-offset-mm",
                metavar="X,Y,Z",
                help="The tip in the probe (pose) frame, mm (e.g. from pivot calibration); "
                "used when there is no tip topic. Without --probe-axis, its direction is the "
                "probe axis.",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "time_source",
        Annotated[
            str,
            typer.Option(
                "--time",
                **choices(LOAD_TIMES),
                help="Sample time: the header stamp or the log (receive) time.",
            ),
        ],
        LoadOptions.time,
    ),
    (
        "patient_id",
        Annotated[
            str | None,
            typer.Option(
                "--patient-id",
                help="Patient id (default: the metadata's, else the file or folder name).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "probe_length_mm",
        Annotated[
            float | None,
            typer.Option(
                "--probe-length-mm",
                help="Wrist-to-tip length, mm, for recordings without tip topic nor "
                "probe_length_m.",
                callback=checked(POSITIVE),
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "robot",
        Annotated[
            Path | None,
            typer.Option(
                "--robot",
                metavar="URDF",
                help="Compute W, u and T from a joint log (sensor_msgs JointState) by the "
                "forward kinematics of this robot model (URDF), instead of a pose topic; needs "
                f"--base-link and --probe-link. '{BUNDLED_ROBOT}' is the example robot of "
                "simulate cohort --log joints, bundled with the package (its links are the "
                "default).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "base_link",
        Annotated[
            str | None,
            typer.Option(
                "--base-link",
                help="--robot: the link of the session's base frame.",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "probe_link",
        Annotated[
            str | None,
            typer.Option(
                "--probe-link",
                help="--robot: the probe link (origin at the tip; --probe-axis is its probe axis).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "wrist_link",
        Annotated[
            str | None,
            typer.Option(
                "--wrist-link",
                help="--robot: the link whose origin is the wrist centre W (default: the centre of "
                "the chain's spherical wrist).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "joints_topic",
        Annotated[
            str,
            typer.Option(
                "--joints-topic",
                help="--robot: the joint log's topic (sensor_msgs JointState).",
            ),
        ],
        JOINTS_TOPIC,
    ),
    (
        "pose_transform",
        Annotated[
            str | None,
            typer.Option(
                "--pose-transform",
                metavar="NAME",
                help="PLUS sequence metafiles (.mha, .mhd): the transform that is the probe "
                "pose, e.g. ProbeToTracker (default: the only one in the file).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "salvage",
        Annotated[
            bool,
            typer.Option(
                "--salvage",
                help="Read the complete, CRC-valid chunks of a truncated or damaged recording "
                "and say what was recovered and lost, instead of refusing it.",
            ),
        ],
        False,
    ),
    (
        "session_source",
        Annotated[
            str | None,
            typer.Option(
                "--source",
                **choices(LOAD_SOURCES),
                help="What the recording is, over its metadata and the inference: clinical "
                "(biopsy events required, tip errors at the sites) or lab (no events needed: "
                "fulcrum, its uncertainty, moving fulcrum).  [default: the metadata's; without "
                "it, lab if there is no events topic]",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "events_csv",
        Annotated[
            Path | None,
            typer.Option(
                "--events",
                help="CSV input: a CSV of the biopsy cores (t, site).",
                show_default=False,
            ),
        ],
        None,
    ),
    (
        "csv_units",
        Annotated[
            str,
            typer.Option(
                "--units", **choices(CSV_UNITS), help="CSV input: unit of the position columns."
            ),
        ],
        LoadOptions.csv_units,
    ),
    (
        "csv_time_unit",
        Annotated[
            str,
            typer.Option(
                "--time-unit", **choices(CSV_TIME_UNITS), help="CSV input: unit of the t columns."
            ),
        ],
        LoadOptions.csv_time_unit,
    ),
]


def loading_options(func: F) -> F:
    """Give a command the loading options (``--pose-topic`` ... ``--probe-length-mm``).

    The command takes a keyword parameter ``load: LoadOptions`` instead; the options are
    declared here once, for every command that reads sessions.
    """
    sig = inspect.signature(func, eval_str=True)
    params = [p for p in sig.parameters.values() if p.name != "load"]
    extra = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=ann, default=default)
        for name, ann, default in _LOADING
    ]

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        values = {name: kwargs.pop(name) for name, _, _ in _LOADING}
        kwargs["load"] = load_options_from(**values)
        return func(*args, **kwargs)

    wrapper.__signature__ = sig.replace(parameters=params + extra)  # type: ignore[attr-defined]
    # typer reads the signature and the hints above, not the command's own
    wrapper.__annotations__ = {p.name: p.annotation for p in params + extra}
    del wrapper.__wrapped__
    return wrapper  # type: ignore[return-value]


def load_options_from(
    pose_topic: str = SessionTopics.pose,
    tip_topic: str | None = None,
    events_topic: str | None = None,
    pose_frames: tuple[str, str] | None = None,
    probe_axis: str | None = None,
    tip_offset_mm: str | None = None,
    time_source: str = LoadOptions.time,
    patient_id: str | None = None,
    probe_length_mm: float | None = None,
    robot: Path | None = None,
    base_link: str | None = None,
    probe_link: str | None = None,
    wrist_link: str | None = None,
    joints_topic: str = JOINTS_TOPIC,
    pose_transform: str | None = None,
    salvage: bool = False,
    session_source: str | None = None,
    events_csv: Path | None = None,
    csv_units: str = LoadOptions.csv_units,
    csv_time_unit: str = LoadOptions.csv_time_unit,
) -> LoadOptions:
    """The :class:`LoadOptions` the loading options describe (usage errors exit 2)."""
    from fulcrum_analysis.io.robot import RobotSpec
    from fulcrum_analysis.session import patient_id_problem

    spec = None
    if robot is None:
        given = [f for f, v in (("--base-link", base_link), ("--probe-link", probe_link),
                                ("--wrist-link", wrist_link)) if v is not None]  # fmt: skip
        if given:
            raise typer.BadParameter(f"{given[0]} needs --robot URDF", param_hint=given[0])
    else:
        if os.fspath(robot) == BUNDLED_ROBOT and not os.path.exists(robot):
            from fulcrum_analysis.io.robot import free_wrist_urdf
            from fulcrum_analysis.sim.robot import FREE_WRIST_BASE, FREE_WRIST_PROBE

            robot = free_wrist_urdf()  # the example robot, wherever the package is installed
            base_link = base_link or FREE_WRIST_BASE
            probe_link = probe_link or FREE_WRIST_PROBE
        for flag, value in (("--base-link", base_link), ("--probe-link", probe_link)):
            if value is None:
                raise typer.BadParameter(f"--robot needs {flag}", param_hint=flag)
        if pose_frames is not None:
            raise typer.BadParameter(
                "--robot and --pose-frames both say where the pose comes from: give one",
                param_hint="--robot",
            )
        assert base_link is not None and probe_link is not None
        spec = RobotSpec(os.fspath(robot), base_link, probe_link, wrist_link, joints_topic)
    if patient_id is not None and patient_id_problem(patient_id) is not None:
        # the rule validate applies to the metadata's id: a blank one would be ignored
        raise typer.BadParameter(
            f"expected a pseudonym with a character that is not white space, got {patient_id!r}",
            param_hint="--patient-id",
        )
    named = frozenset(
        role for role, value in (("tip", tip_topic), ("events", events_topic)) if value
    )
    topics = SessionTopics(
        pose=pose_topic,
        tip=tip_topic or SessionTopics.tip,
        events=events_topic or SessionTopics.events,
        named=named,
    )
    offset = _tip_offset(tip_offset_mm)
    try:
        load = LoadOptions(
            topics=topics,
            pose_frames=pose_frames,
            probe_axis=_probe_axis(probe_axis),
            tip_offset_mm=offset,
            time=time_source,
            patient_id=patient_id,
            probe_length_mm=probe_length_mm,
            robot=spec,
            salvage=salvage,
            source=session_source,
            pose_transform=pose_transform,
            csv_units=csv_units,
            csv_time_unit=csv_time_unit,
            events_csv=None if events_csv is None else os.fspath(events_csv),
        )
    except FulcrumAnalysisError as err:  # a zero --tip-offset-mm without --probe-axis
        raise typer.BadParameter(str(err), param_hint="--tip-offset-mm") from None
    angle = load.axis_offset_angle_deg()
    if angle is not None and angle > AXIS_OFFSET_NOTE_DEG:
        say(
            f"note: --tip-offset-mm {tip_offset_mm} lies {angle:.2f} degrees off --probe-axis "
            f"{probe_axis}: the fulcrum is fitted on the axis you named, the tip (and its "
            "error) is W + R offset; omit --probe-axis to fit on the offset's direction",
            err=True,
        )
    return load


def say_notes(session: Session) -> None:
    """Print the reader's notes on the one session a command read (``note: ...``, stderr)."""
    for note in session.notes:
        say(f"note: {note}", err=True)


def stderr_is_tty() -> bool:
    """Whether to draw progress bars (only on an interactive terminal)."""
    return sys.stderr.isatty()


@functools.cache
def _safe_console_class() -> type[Console]:
    """A rich console that shows every string it renders through :func:`printable` (rich
    strips a few control characters, not ESC: an id's ``ESC[2J`` would clear the screen).
    Defined when first used: rich is imported by the commands that print tables."""
    from rich.console import Console
    from rich.text import Text

    class _SafeConsole(Console):
        def render_str(self, text: str, **kwargs: Any) -> Text:
            return super().render_str(printable(text), **kwargs)

    return _SafeConsole


def console(*, stderr: bool = False) -> Console:
    """A rich console for tables; into a pipe or a file it is 120 columns wide rather than
    rich's 80, so that a table of six estimators or eight columns is not cut. Every string it
    prints (table cells and titles included) is made safe (:func:`say`)."""
    stream = sys.stderr if stderr else sys.stdout
    return _safe_console_class()(
        stderr=stderr, highlight=False, soft_wrap=True, width=None if stream.isatty() else 120
    )


class ProgressHook:
    """The ``progress(done, total)`` callback the library takes, drawing one rich task.

    ``then``: the description once ``done`` reaches ``total`` (the work that follows the counted
    items, e.g. the report's writing after the last session), so that a full bar does not look
    stuck.
    """

    def __init__(self, bar: Progress, task: TaskID, then: str | None = None) -> None:
        self._bar, self._task, self._then = bar, task, then

    def __call__(self, done: int, total: int) -> None:
        self._bar.update(self._task, completed=done, total=total)
        if self._then is not None and done >= total:
            self._bar.update(self._task, description=self._then)

    def stage(self, description: str) -> None:
        """Start a new stage of the work under another description."""
        self._bar.update(self._task, description=description, completed=0, total=None)


@contextmanager
def progress_bar(description: str, then: str | None = None) -> Iterator[ProgressHook]:
    """A progress bar on stderr, drawn only on a terminal (never into a pipe or a log file);
    ``then`` as for :class:`ProgressHook`."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
        disable=not stderr_is_tty(),
    ) as bar:
        yield ProgressHook(bar, bar.add_task(description, total=None), then)
