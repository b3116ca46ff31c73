"""``analyze FILE``: fit the fixed fulcrum of one session and print the tip errors at its sites."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from fulcrum_analysis._atomic import write_text_atomic
from fulcrum_analysis.cli._app import (
    app,
    console,
    fail,
    handle_errors,
    loading_options,
    option_inputs,
    progress_bar,
    refuse_events_csv,
    refuse_overwriting_input,
    require_input,
    say,
    say_notes,
)
from fulcrum_analysis.cli._options import (
    NON_NEGATIVE,
    SEED,
    WindowS,
    checked,
    choices,
    estimator_help,
)
from fulcrum_analysis.core.budget import COVERS, NOT_COVERED
from fulcrum_analysis.core.crossval import DEFAULT_EXCLUDE_S
from fulcrum_analysis.core.definitions import DEFAULT_DEFINITION, DEFINITIONS
from fulcrum_analysis.core.fulcrum import DEFAULT_FULCRUM_ESTIMATOR, FULCRUM_ESTIMATORS
from fulcrum_analysis.io import LoadOptions

if TYPE_CHECKING:  # the analysis (scipy, pandas) is imported when the command runs
    from rich.console import Console

    from fulcrum_analysis.analysis import SessionAnalysis
    from fulcrum_analysis.core.budget import KinematicBudget

__all__ = ["analyze", "write_json_atomic"]


def write_json_atomic(doc: dict[str, Any], out: str) -> None:
    """Write ``doc`` as JSON to ``out`` (``-``: stdout) through a temporary name and a rename."""
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    if out == "-":
        typer.echo(text, nl=False)
        return
    write_text_atomic(out, text)


def _vec(a: np.ndarray, digits: int = 2) -> str:
    return "(" + ", ".join(f"{x:.{digits}f}" for x in a) + ")"


def _print_summary(res: SessionAnalysis, console: Console) -> None:
    from rich.markup import escape
    from rich.table import Table

    fit = res.fit
    console.print(f"[bold]{escape(res.source_path or res.patient_id)}[/bold]")
    events = "lab recording (no biopsy sites)" if res.is_lab else f"{len(res.sites)} biopsy events"
    console.print(
        f"patient {escape(res.patient_id)}: {res.n_samples} samples over {res.duration_s:.1f} s, "
        f"{events}, estimator {res.estimator}, fulcrum from {res.fulcrum_from}"
    )
    which = " (from all samples: cross has one A per core)" if res.fulcrum_from == "cross" else ""
    console.print(f"fulcrum A      {_vec(fit.fulcrum_mm)} mm{which}")
    console.print(
        f"sd of A        {_vec(fit.sd_serial_mm)} mm, serially correlated residuals (lag-1 "
        f"autocorrelation {fit.lag1_autocorrelation:.4f}: {fit.n} samples worth "
        f"{fit.n_effective:.1f} independent lines); {_vec(fit.sd_mm)} mm for independent "
        "noise, a lower bound"
    )
    ev = fit.eigenvalues
    console.print(
        f"conditioning   eigenvalues of sum P_i ({ev[0]:.4g}, {ev[1]:.4g}, {ev[2]:.4g}), "
        f"condition number {fit.condition_number:.3g}"
    )
    console.print(
        f"line fit       rms distance {fit.rms_mm:.3f} mm over {fit.n} lines "
        f"(noise sigma {fit.sigma_mm:.3f} mm)"
    )
    if res.robust is not None:
        console.print(
            f"robust         {res.robust.n_outliers} outliers rejected of {res.n_samples} "
            f"(scale {res.robust.scale_mm:.3f} mm"
            + ("" if res.robust.converged else ", IRLS did not converge")
            + ")"
        )
    if res.behind_wrist_note is not None:
        console.print(f"[yellow]warning: {res.behind_wrist_note}[/yellow]")
    if res.is_lab:
        _print_moving(res, console)
        return
    e = res.errors
    console.print(
        f"tip error |eps| over all samples: mean {e.mean_norm_mm:.2f}, "
        f"median {e.median_norm_mm:.2f}, max {e.max_norm_mm:.2f} mm"
    )
    if res.sites:
        stats = res.error_statistics()
        console.print(
            f"tip error |eps| at the {len(res.sites)} sites: "
            + ", ".join(f"{name} {_mm(value)}" for name, value in stats.items())
            + " mm (sd: n - 1)"
        )
        table = Table(title="lever-model tip error at each biopsy site (eps = T - T_r, mm)")
        # the sd of |eps| that A's own (serial) uncertainty explains
        for name in ("site", "kind", "t (s)", "ex", "ey", "ez", "|eps|", "sd of |eps| from A"):
            table.add_column(name, justify="left" if name in ("site", "kind") else "right")
        for s in res.sites:
            table.add_row(
                escape(s.site),
                s.kind,
                f"{s.t_s:.1f}",
                *(f"{x:.2f}" for x in s.error_mm),
                f"{s.error_norm_mm:.2f}",
                f"{s.error_norm_sd_serial_mm:.2f}",
            )
        console.print(table)
    if res.holds is not None:
        h = res.holds
        if h.determined:
            console.print(
                f"locked holds   {h.n} detected, {float(h.durations_s.sum()):.1f} s in all "
                f"(still, without tremor; noise {h.noise_mm:.3f} mm, still runs under "
                f"{h.min_resolvable_s:.1f} s left undecided: {h.unresolved_s:.1f} s)"
            )
        else:
            console.print(escape(f"locked holds   undetermined: {h.reason}"))
    if res.definitions:
        table = Table(title="mean tip error |eps| at the sites under each fulcrum definition")
        for name in ("definition", "samples", "mean |eps| (mm)", "A (mm)"):
            table.add_column(name, justify="left" if name == "definition" else "right")
        for name, d in res.definitions.items():
            mean = d.mean_error_norm_mm
            table.add_row(
                name + (" (primary)" if name == res.fulcrum_from else ""),
                str(d.n_samples),
                "-" if mean is None else f"{mean:.2f}",
                _vec(d.fit.fulcrum_mm, 1)
                if d.fit is not None
                else ("one per core" if d.computed else escape(f"not computed: {d.reason}")),
            )
        console.print(table)
    _print_moving(res, console)


def _print_moving(res: SessionAnalysis, console: Console) -> None:
    if res.moving is None:
        if res.is_lab:
            console.print("moving fulcrum not tracked: --window-s S tracks it (report: 60 s)")
        return
    mv = res.moving
    head = (
        f"moving fulcrum ({mv.window_s:g} s window): {int(mv.valid.sum())} of {mv.m} "
        "windows determined; "
    )
    if not mv.determined:
        console.print(
            head + "motion not determined (fewer than two valid windows one window apart)"
        )
    else:
        console.print(
            head + f"sideways (perpendicular to the mean probe axis) travel "
            f"{mv.lateral_travel_mm:.1f} mm, span {mv.lateral_span_mm:.1f} mm; along the "
            f"axis (poorly determined) span {mv.axial_span_mm:.1f} mm"
        )


def _print_budget(budget: KinematicBudget, labels: list[str], console: Console) -> None:
    from rich.markup import escape
    from rich.table import Table

    console.print(
        f"kinematic budget: mean |eps| {budget.mean_error_norm_mm:.2f} mm (fixed-fulcrum model "
        f"error) against a kinematic part of {budget.rms_kinematic_sd_mm:.3f} mm rms, per-sample "
        f"encoder noise {budget.rms_encoder_noise_sd_mm:.3f} mm rms of it "
        f"({100 * budget.kinematic_share:.2g} % of the mean squared error); A moves by "
        f"{float(np.sqrt(np.trace(budget.fulcrum_cov_mm2))):.3f} mm rms"
    )
    console.print(
        f"the budget covers {', '.join(COVERS)}, as the sd file states them; not "
        f"{', '.join(NOT_COVERED)}"
    )
    table = Table(title="tip error and the part the kinematic uncertainty explains (mm)")
    for name in ("site", "|eps|", "kinematic sd", "of it: constants", "of it: noise",
                 "sd of |eps|"):  # fmt: skip
        table.add_column(name, justify="left" if name == "site" else "right")
    for label, s in zip(labels, budget.sites, strict=True):
        table.add_row(
            escape(label),
            f"{s.error_norm_mm:.2f}",
            f"{s.kinematic_sd_mm:.3f}",
            f"{s.parameter_sd_mm:.3f}",
            f"{s.encoder_noise_sd_mm:.3f}",
            f"{s.kinematic_norm_sd_mm:.3f}",
        )
    console.print(table)


@app.command()
@handle_errors
@loading_options
def analyze(
    file: Annotated[
        Path,
        typer.Argument(
            help="A session: MCAP file, rosbag2 folder (sqlite3 or mcap), ROS 1 bag, PLUS "
            "sequence metafile (.mha, .mhd) or CSV of poses (columns in data_schema/README.md).",
            show_default=False,
        ),
    ],
    json_out: Annotated[
        str | None,
        typer.Option(
            "--json",
            metavar="OUT",
            help="Also write the result as JSON to this file ('-': stdout).",
        ),
    ] = None,
    estimator: Annotated[
        str,
        typer.Option(**choices(FULCRUM_ESTIMATORS), help=estimator_help() + "."),
    ] = DEFAULT_FULCRUM_ESTIMATOR,
    window_s: WindowS = None,
    seed: Annotated[
        int, typer.Option(callback=checked(SEED), help="Seed of the robust fit's random pairs.")
    ] = 0,
    fulcrum_from: Annotated[
        str,
        typer.Option(
            "--fulcrum-from",
            **choices(DEFINITIONS),
            help="Which samples the primary A is fitted on: "
            + ", ".join(f"{d.name} ({d.summary})" for d in DEFINITIONS.values())
            + ". Every definition is computed and written to the JSON.",
        ),
    ] = DEFAULT_DEFINITION,
    cross_exclude_s: Annotated[
        float,
        typer.Option(
            "--cross-exclude-s",
            callback=checked(NON_NEGATIVE),
            help="cross: leave out the core's detected hold and the samples within this of "
            "its stamp, s.",
        ),
    ] = DEFAULT_EXCLUDE_S,
    kinematic_sd: Annotated[
        Path | None,
        typer.Option(
            "--kinematic-sd",
            metavar="FILE",
            help="With --robot: the kinematic error budget. A YAML or JSON file of standard "
            "deviations (encoder_offset_sd_deg, prismatic_offset_sd_mm, link_length_sd_mm, and "
            "per-sample encoder_noise_sd_deg, prismatic_noise_sd_mm: a number, or {joint: sd}); "
            "propagated to A and to eps at each site, beside |eps|.",
            show_default=False,
        ),
    ] = None,
    *,
    load: LoadOptions,
) -> None:
    """Fit the fixed fulcrum A of one session and compute the tip error at every biopsy site."""
    if kinematic_sd is not None and load.robot is None:
        raise typer.BadParameter(
            "needs --robot (the budget is of the robot's kinematics)", param_hint="--kinematic-sd"
        )

    refuse_overwriting_input(json_out, file, *option_inputs(load), kinematic_sd)
    refuse_events_csv(load, file)
    if json_out not in (None, "-") and not Path(json_out).parent.is_dir():
        raise fail(
            f"{json_out}: cannot write the JSON output: no directory {Path(json_out).parent}"
        )
    require_input(file)
    from fulcrum_analysis.analysis import analyze_session
    from fulcrum_analysis.io.session_io import load_joint_session, session_kinematic_budget

    # with --json -, stdout carries the JSON only and the summary goes to stderr
    out = console(stderr=json_out == "-")
    with progress_bar("reading") as progress:
        # the joint log kept for the budget: the file is read once (issue 23)
        (session, _, _), joints = load_joint_session(file, options=load, progress=progress)
        progress.stage("analysing")
        res = analyze_session(
            session,
            estimator=estimator,
            window_s=window_s,
            seed=seed,
            fulcrum_from=fulcrum_from,
            cross_exclude_s=cross_exclude_s,
            progress=progress,
        )
        budget = None
        if kinematic_sd is not None:
            progress.stage("kinematic budget")
            budget = session_kinematic_budget(session, load, kinematic_sd, joints)
    if json_out is not None:  # before the summary: a failed write leaves one error line only
        doc = {**res.to_json_dict(), "loading": load.to_json_dict()}
        if budget is not None:
            doc["kinematic_budget"] = budget.to_json_dict([e.site for e in session.events])
        write_json_atomic(doc, json_out)
    say_notes(session)
    if not res.sites and not res.is_lab:  # a mistyped --events-topic must not pass unnoticed
        say(
            f"warning: {file}: no biopsy event on {load.topics.events}: mean_error_norm_mm is the "
            "mean over all samples",
            err=True,
        )
    for s in res.sites_outside_holds:
        say(
            f"warning: {file}: core {s.site} at {s.t_s:.1f} s is not inside a locked hold "
            "(a late event stamp, or a core taken while the probe moved)",
            err=True,
        )
    if session.salvage is not None:  # what was recovered and lost, before the results
        say(f"salvage: {file}: {session.salvage.summary()}", err=True)
    _print_summary(res, out)
    if budget is not None:
        _print_budget(budget, [e.site for e in session.events], out)


def _mm(value: float) -> str:
    """A statistic in mm to 0.01, or "undetermined" (an sd of one site)."""
    return f"{value:.2f}" if np.isfinite(value) else "undetermined"
