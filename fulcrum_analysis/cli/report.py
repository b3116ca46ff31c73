"""``report`` and ``demo``: the cohort report, and the whole job on the default synthetic cohort."""

from __future__ import annotations

import os
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from fulcrum_analysis._atomic import work_directory
from fulcrum_analysis._pool import local_process_pool, shut_down_after
from fulcrum_analysis.cli._app import (
    app,
    fail,
    handle_errors,
    loading_options,
    option_inputs,
    progress_bar,
    refuse_events_csv,
    refuse_overwriting_input,
    say,
)
from fulcrum_analysis.cli._cluster import Scheduler, on_cluster
from fulcrum_analysis.cli._options import (
    AT_LEAST_ONE,
    SEED,
    WindowS,
    checked,
    choices,
    estimator_help,
)
from fulcrum_analysis.core.fulcrum import DEFAULT_FULCRUM_ESTIMATOR, FULCRUM_ESTIMATORS
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import LoadOptions

if TYPE_CHECKING:  # the report (matplotlib, pandas) is imported by the command that writes one
    from fulcrum_analysis.report.cohort import CohortReport

__all__ = ["demo", "report"]

DEFAULT_DEMO_DIR = Path("fulcrum-demo")
#: The bar's description after the last session is analysed (the figures and files follow).
WRITING = "drawing the figures, writing the report"


def _command_line(ctx: typer.Context) -> str:
    """The command for the report's provenance: as typed when run as the ``fulcrum-analysis``
    script; rebuilt from the parsed parameters when the app is called from Python (tests,
    notebooks), where ``sys.argv`` belongs to another program."""
    if Path(sys.argv[0]).name == "fulcrum-analysis":
        return shlex.join(["fulcrum-analysis", *sys.argv[1:]])
    params = " ".join(f"{name}={value!r}" for name, value in ctx.params.items())
    return f"{ctx.command_path} ({params})"


def _finish(rep: CohortReport, start: float, timed: str, strict: bool, *, none: str) -> None:
    """The end of ``report``: with no session analysed, each failure and then ``none`` as the
    error; else the summary (``timed`` as for :func:`_print_summary`), and exit 1 under
    ``--strict`` if a session failed."""
    if not rep.results:
        for f in rep.failed:
            say(f"error: {f.error}", err=True)
        raise fail(none)
    _print_summary(rep, time.perf_counter() - start, timed)
    if strict and rep.failed:
        raise typer.Exit(code=1)


def _print_summary(rep: CohortReport, elapsed_s: float, timed: str) -> None:
    """The closing lines; ``timed`` says what ``elapsed_s`` covers (printed before it)."""
    n_ok, n_bad = len(rep.results), len(rep.failed)
    for f in rep.failed:
        say(f"warning: skipped {f.error}", err=True)
    for r in rep.results:  # a core outside a locked hold: a late stamp, or taken while moving
        for note in r.notes:
            if "not inside a locked hold" in note:
                say(f"warning: {r.file_name or r.patient_id}: {note}", err=True)
    n_sites = int(rep.metric("n_sites"))
    errors = (
        f"mean |eps| at the biopsy sites {rep.metric('mean_error_mm'):.2f} mm over {n_sites} cores"
        if n_sites
        else "no biopsy event in any session"
    )
    say(f"{n_ok} session(s) analysed, {n_bad} failed; {errors}")
    say(f"{timed} {elapsed_s:.1f} s")
    say(f"report: {rep.index_html}")


Force = Annotated[
    bool,
    typer.Option(
        "--force",
        help="Replace an earlier report even if it holds files it did not write (your notes, "
        "notebooks): they are deleted with it.",
    ),
]
Workers = Annotated[
    int | None,
    typer.Option(
        "--workers",
        "-j",
        callback=checked(AT_LEAST_ONE),
        help="Worker processes (default: one per CPU).",
    ),
]


def _formats(text: str | None) -> str | None:
    if text is None:
        return None
    from fulcrum_analysis.report.cohort_figures import check_formats

    try:
        return ",".join(check_formats(text.split(",")))
    except InvalidInputError as err:
        raise typer.BadParameter(str(err).removeprefix("formats: ")) from None


Formats = Annotated[
    str | None,
    typer.Option(
        "--formats",
        metavar="png[,svg]",
        callback=_formats,
        help="Figure files to write, comma-separated (default: png). The HTML embeds PNG "
        "images in any case; each figure is rendered once per format.",
        show_default=False,
    ),
]


Estimator = Annotated[
    str,
    typer.Option(
        "--estimator",
        **choices(FULCRUM_ESTIMATORS),
        help="The fulcrum fit. " + estimator_help() + ".",
    ),
]


@app.command("report")
@handle_errors
@loading_options
def report(
    ctx: typer.Context,
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Report directory to write (replaced).")
    ],
    cohort_dir: Annotated[
        Path | None,
        typer.Argument(
            help="Directory of sessions, one per patient (MCAP, rosbag2 folders, ROS 1 bags, "
            "CSVs of poses, PLUS .mha), or one recording: the report of that session. With "
            "--from-results: the recordings to check the records' SHA-256 against (optional).",
            show_default=False,
        ),
    ] = None,
    workers: Workers = None,
    scheduler: Scheduler = None,
    estimator: Estimator = DEFAULT_FULCRUM_ESTIMATOR,
    window_s: WindowS = 60.0,
    strict: Annotated[
        bool, typer.Option("--strict", help="Exit 1 if any session could not be analysed.")
    ] = False,
    force: Force = False,
    formats: Formats = None,
    kinematic_sd: Annotated[
        Path | None,
        typer.Option(
            "--kinematic-sd",
            metavar="FILE",
            help="With --robot: add the kinematic error budget of every session (a YAML or "
            "JSON file of sd, as for analyze).",
            show_default=False,
        ),
    ] = None,
    from_results: Annotated[
        Path | None,
        typer.Option(
            "--from-results",
            metavar="OUT_DIR",
            help="Redraw the report OUT_DIR from its result records (results/*.json) into "
            "--output, reading no recording; with COHORT_DIR, refuse if a recording's SHA-256 "
            "is not the one recorded.",
            show_default=False,
        ),
    ] = None,
    *,
    load: LoadOptions,
) -> None:
    """Analyse every session of COHORT_DIR and write figures, tables, summary.json, index.html.

    COHORT_DIR may be one recording (a file or a rosbag2 folder): its report alone, with no
    interval over patients.

    A session that cannot be read or analysed is listed in the report with its error (and on
    stderr); the others are still reported. Exit 0 when at least one session was analysed
    (1 with --strict if any failed), 1 when none was. With --scheduler the sessions are
    analysed (and their figures drawn) on a Dask cluster; the report is written here.

    With --from-results OUT_DIR the report OUT_DIR is drawn again from its result records,
    with the same numbers, without reading or analysing a recording (restyle, other
    --formats).
    """
    from fulcrum_analysis.report.cohort import check_sessions_outside

    if from_results is not None:
        _refuse_analysis_options(ctx)
        refuse_overwriting_input(output, from_results, cohort=cohort_dir)
        if cohort_dir is not None:
            check_sessions_outside(cohort_dir, output)
        with on_cluster(scheduler, workers) as cluster:
            _redraw(ctx, from_results, cohort_dir, output, workers, cluster, strict, force,
                    formats)  # fmt: skip
        return
    if cohort_dir is None:
        raise typer.BadParameter(
            "missing: give the sessions' directory, or --from-results OUT_DIR",
            param_hint="COHORT_DIR",
        )
    check_sessions_outside(cohort_dir, output)  # names the session the report would delete
    refuse_overwriting_input(output, *option_inputs(load), kinematic_sd, cohort=cohort_dir)
    refuse_events_csv(load, cohort_dir)
    with on_cluster(scheduler, workers) as cluster:
        _report(ctx, cohort_dir, output, workers, cluster, estimator, window_s, strict, force,
                formats, kinematic_sd, load)  # fmt: skip


#: The options of the analysis, which --from-results does not run (the records hold its results).
_ANALYSIS_OPTIONS = (("estimator", "--estimator"), ("window_s", "--window-s"),
                     ("kinematic_sd", "--kinematic-sd"))  # fmt: skip


def _refuse_analysis_options(ctx: typer.Context) -> None:
    for name, flag in _ANALYSIS_OPTIONS:  # by name: the enum is click's, or typer's copy of it
        if getattr(ctx.get_parameter_source(name), "name", None) == "COMMANDLINE":
            raise typer.BadParameter(
                "not with --from-results: the sessions are not analysed again, the records' "
                "analysis is redrawn",
                param_hint=flag,
            )


def _redraw(
    ctx: typer.Context,
    from_results: Path,
    cohort_dir: Path | None,
    output: Path,
    workers: int | None,
    cluster: Any,
    strict: bool,
    force: bool,
    formats: str | None,
) -> None:
    from fulcrum_analysis.report.cohort import find_sessions, redraw_report
    from fulcrum_analysis.report.cohort_figures import DEFAULT_FORMATS

    recordings = None if cohort_dir is None else find_sessions(cohort_dir)
    start = time.perf_counter()
    with progress_bar("drawing sessions", then="drawing the cohort, writing the report") as update:
        rep = redraw_report(
            from_results, output, recordings=recordings, executor=cluster, workers=workers,
            command_line=_command_line(ctx), force=force, progress=update,
            formats=DEFAULT_FORMATS if formats is None else formats.split(","),
        )  # fmt: skip
    none = f"{from_results}: no session was analysed (report written to {output})"
    _finish(rep, start, "reading the records and drawing took", strict, none=none)


def _report(
    ctx: typer.Context,
    cohort_dir: Path,
    output: Path,
    workers: int | None,
    cluster: Any,
    estimator: str,
    window_s: float | None,
    strict: bool,
    force: bool,
    formats: str | None,
    kinematic_sd: Path | None,
    load: LoadOptions,
) -> None:
    from fulcrum_analysis.report.cohort import report_cohort
    from fulcrum_analysis.report.cohort_figures import DEFAULT_FORMATS
    from fulcrum_analysis.report.patient import PatientOptions

    if cluster is not None:  # the workers' working directories are not ours
        cohort_dir = cohort_dir.absolute()
    if kinematic_sd is not None:
        from fulcrum_analysis.io.robot import load_robot, read_kinematic_sd

        if load.robot is None:
            raise typer.BadParameter(
                "needs --robot (the budget is of the robot's kinematics)",
                param_hint="--kinematic-sd",
            )
        read_kinematic_sd(kinematic_sd, load_robot(load.robot).chain)  # a bad file: fail now
    # the kinematic budget, if asked, is computed by each session's task, from its one read
    options = PatientOptions(
        estimator=estimator,
        window_s=window_s,
        load=load,
        kinematic_sd=None if kinematic_sd is None else os.fspath(kinematic_sd),
    )
    start = time.perf_counter()
    with progress_bar("analysing sessions", then=WRITING) as update:
        rep = report_cohort(
            cohort_dir, output, executor=cluster, workers=workers, options=options,
            command_line=_command_line(ctx), force=force, progress=update,
            formats=DEFAULT_FORMATS if formats is None else formats.split(","),
        )  # fmt: skip
    none = f"{cohort_dir}: no session could be analysed (report written to {output})"
    _finish(rep, start, "reading, analysing and drawing took", strict, none=none)


@app.command("demo")
@handle_errors
def demo(
    ctx: typer.Context,
    output: Annotated[
        Path, typer.Option("--output", "-o", help="Report directory to write (replaced).")
    ] = DEFAULT_DEMO_DIR,
    patients: Annotated[
        int,
        typer.Option("--patients", callback=checked(AT_LEAST_ONE), help="Patients to simulate."),
    ] = 9,
    seed: Annotated[int, typer.Option("--seed", callback=checked(SEED), help="Cohort seed.")] = 0,
    workers: Workers = None,
    control: Annotated[
        bool,
        typer.Option("--control/--no-control", help="Also run the control study (Table 1)."),
    ] = True,
    force: Force = False,
) -> None:
    """Simulate the default synthetic cohort, report it, and print where the report is.

    The report (index.html, figures, tables, summary.json) and the simulated sessions
    (sessions/) are written to OUTPUT, with the control study of Table 1 unless --no-control.
    """
    from fulcrum_analysis.report.cohort import check_output_dir, report_cohort
    from fulcrum_analysis.report.control_section import control_section, control_summary
    from fulcrum_analysis.report.reproduce import demo_inputs

    check_output_dir(output, force=force)  # before minutes of simulation, not after
    if (output / "summary.json").is_file():
        say(
            f"note: {output} holds an earlier report: the cohort is simulated again and the "
            "report replaced",
            err=True,
        )
    start = time.perf_counter()
    with work_directory(output.resolve(), "sessions") as sessions:
        with (
            progress_bar("simulating") as update,
            shut_down_after(
                local_process_pool(workers or min(patients, os.cpu_count() or 1))
            ) as pool,
        ):
            inputs = demo_inputs(
                sessions, patients, seed, executor=pool, control=control, progress=update
            )
        typer.echo(
            f"simulated {patients} patient(s) (seed {seed}); the simulation took "
            f"{time.perf_counter() - start:.1f} s"
        )
        sections, extra = [], {}
        result, _ = inputs.control_results()
        if result is not None:
            sections.append(control_section(result))
            extra["control"] = control_summary(result)
            means = result.mean_error_mm()
            typer.echo(
                "control study: mean step error "
                + ", ".join(f"{k} {v:.2f} mm" for k, v in means.items())
            )
        with progress_bar("analysing sessions", then=WRITING) as update:
            rep = report_cohort(
                sessions, output, workers=workers, command_line=_command_line(ctx),
                title=f"Fixed-fulcrum tip error: synthetic cohort, {patients} patients, "
                f"seed {seed}",
                sections=sections, extra_summary=extra, copy_inputs=True, force=force,
                progress=update,
            )  # fmt: skip
    timed = "the whole demo (simulation" + (", control study" if control else "")
    _print_summary(rep, time.perf_counter() - start, timed + ", analysis, report) took")
    page = (Path(output) / "index.html").resolve().as_uri()
    typer.echo(f"open it with: python -m webbrowser {page}")
