"""``simulate control``: the closed-loop control study of the paper's §3 (Table 1, Fig. 11-13)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer

from fulcrum_analysis.cli._app import console, handle_errors, progress_bar
from fulcrum_analysis.cli._options import SEED, checked, choices
from fulcrum_analysis.cli.simulate import simulate_app
from fulcrum_analysis.core.jacobian import STRUCTURES, study_estimators

if TYPE_CHECKING:
    from rich.table import Table

__all__ = ["control", "parse_seeds"]

DEFAULT_OUT_DIR = Path("control-study")


def parse_seeds(text: str) -> list[int]:
    """``"A-B"`` (inclusive) or ``"N"`` as a list of seeds; :class:`typer.BadParameter` else."""
    parts = text.split("-")
    try:
        if len(parts) == 1:
            lo = hi = int(parts[0])
        elif len(parts) == 2:
            lo, hi = int(parts[0]), int(parts[1])
        else:
            raise ValueError(text)
    except ValueError:
        raise typer.BadParameter(f"expected A-B or N (seeds >= 0), got {text!r}") from None
    if lo < 0 or hi < lo:
        raise typer.BadParameter(f"expected 0 <= A <= B, got {text!r}")
    return list(range(lo, hi + 1))


def _check_seeds(value: str | None) -> str | None:
    if value is not None:
        parse_seeds(value)  # a usage error (exit 2) naming --seeds, before anything runs
    return value


def _table1_seeds(seeds: object) -> Table:
    from rich.table import Table

    from fulcrum_analysis.sim.control import ControlSeeds

    assert isinstance(seeds, ControlSeeds)
    s = seeds.seeds
    table = Table(
        title=f"Table 1 over seeds {s[0]}-{s[-1]} ({len(s)} lab plants drawn, one per seed): "
        "achieved displacement for 10 mm steps, mean ± sd over seeds",
        title_justify="left",
    )
    table.add_column("step")
    for e in seeds.estimators:
        table.add_column(e, justify="right")
    frame = seeds.table()
    for row in frame.to_dict(orient="records"):
        if row["step"] == "mean":
            table.add_section()
            table.add_row(
                "mean error",
                *(f"{row[f'{e}_displacement_norm_error_mm']:.2f} ± "
                  f"{row[f'{e}_displacement_norm_error_sd_mm']:.2f} mm"
                  for e in seeds.estimators),
            )  # fmt: skip
        else:
            table.add_row(
                f"{row['step']} {row['direction']}",
                *(f"{row[f'{e}_displacement_mm']:.2f} ± {row[f'{e}_displacement_sd_mm']:.2f}"
                  for e in seeds.estimators),
            )  # fmt: skip
    return table


def _table1(study: object) -> Table:
    from rich.table import Table

    from fulcrum_analysis.core.jacobian import estimator_label
    from fulcrum_analysis.sim.control import ControlStudy

    assert isinstance(study, ControlStudy)
    table = Table(
        title=f"Table 1: achieved tip displacement for 10 mm steps (seed {study.seed}, "
        f"{study.structure} J)",
        title_justify="left",
    )
    table.add_column("step")
    for run in study.runs:
        table.add_column(run.estimator, justify="right")
    for i, step in enumerate(study.runs[0].steps):
        table.add_row(
            f"{i + 1} {step.label}", *(f"{r.steps[i].displacement_mm:.2f} mm" for r in study.runs)
        )
    table.add_section()
    table.add_row("mean error", *(f"{r.mean_error_mm:.2f} mm" for r in study.runs))
    table.add_row("", *(f"{r.mean_error_pct:.1f} %" for r in study.runs))
    table.caption = (
        "; ".join(f"{r.estimator}: {estimator_label(r.estimator)}" for r in study.runs)
        + ". Error: |10 mm - displacement norm|. The constant J is tuned to the paper by "
        "construction, the others are not (OUT_DIR/table1.txt)."
    )
    table.caption_justify = "left"
    return table


@simulate_app.command("control")
@handle_errors
def control(
    out_dir: Annotated[
        Path,
        typer.Option("--out-dir", "-o", help="Directory for table1.csv, figures and sessions."),
    ] = DEFAULT_OUT_DIR,
    seed: Annotated[
        int,
        typer.Option(
            "--seed",
            callback=checked(SEED),
            help="Seed of the fulcrum measurement and the noise.",
        ),
    ] = 0,
    estimators: Annotated[
        str,
        typer.Option(
            "--estimators",
            help=f"Comma-separated estimators: {', '.join(study_estimators())} (default: all).",
        ),
    ] = "",
    structure: Annotated[
        str,
        typer.Option(
            "--structure",
            **choices(STRUCTURES),
            help="J model: diagonal (the lab set-up) or full (Eq. 1).",
        ),
    ] = "diagonal",
    law: Annotated[
        str,
        typer.Option(
            "--law",
            callback=checked(("rate", "step")),
            help="Set-point law: rate (resolved rate) or step (re-resolved).",
        ),
    ] = "rate",
    sessions: Annotated[
        bool, typer.Option("--sessions/--no-sessions", help="Write an MCAP session per run.")
    ] = True,
    seeds: Annotated[
        str | None,
        typer.Option(
            "--seeds",
            metavar="A-B",
            callback=_check_seeds,
            help="Also run Table 1 once per seed A..B, each seed drawing its own lab plant "
            "(stiffnesses and support depths), and print it as mean ± sd over the seeds "
            "(OUT_DIR/table1-seeds.csv: one row per seed; table1-seeds-steps.csv: each step).",
        ),
    ] = None,
) -> None:
    """Run the cross experiment of the paper's lab set-up once per estimator of J.

    Prints Table 1 (achieved displacement of each 10 mm step, mean error in mm and %), writes
    it as OUT_DIR/table1.csv, the figures of Fig. 11-13 and Table 1 as PNG and SVG, and one
    MCAP session per run under OUT_DIR/sessions/. An OUT_DIR with content is refused unless it
    is the output of an earlier run (its table1.csv), whose files are then replaced.
    """
    from fulcrum_analysis.core.jacobian import Structure
    from fulcrum_analysis.errors import SimulationError
    from fulcrum_analysis.report.control_outputs import check_control_dir, write_control_study
    from fulcrum_analysis.sim.control import ESTIMATORS, ControlLaw, run_control_study

    names = [e.strip() for e in estimators.split(",") if e.strip()] or list(ESTIMATORS)
    if out_dir.exists() and not out_dir.is_dir():
        raise SimulationError(f"{out_dir}: exists and is not a directory; choose another -o")
    check_control_dir(out_dir)  # before the study runs: a user's directory is never written into
    seed_list = parse_seeds(seeds) if seeds is not None else None
    start = time.perf_counter()
    with progress_bar("control periods") as update:
        study = run_control_study(
            seed=seed,
            estimators=names,
            structure=cast(Structure, structure),
            law=cast(ControlLaw, law),
            progress=update,
        )
        update.stage("writing files")
        outputs = write_control_study(study, out_dir, sessions=sessions, progress=update)
    console().print(_table1(study))
    if seed_list is not None:
        from fulcrum_analysis.report.tables import write_csv
        from fulcrum_analysis.sim.control import run_control_seeds

        with progress_bar("seeds") as update:
            over = run_control_seeds(
                seed_list, names, structure=cast(Structure, structure),
                law=cast(ControlLaw, law), progress=update,
            )  # fmt: skip
        write_csv(over.seed_table(), out_dir / "table1-seeds.csv")
        write_csv(over.table(), out_dir / "table1-seeds-steps.csv", verbatim=("direction",))
        console().print(_table1_seeds(over))
    typer.echo(
        f"wrote {outputs.table_csv}, {len(outputs.figures)} figure files and "
        f"{len(outputs.sessions)} session(s) to {out_dir} in {time.perf_counter() - start:.1f} s"
    )
