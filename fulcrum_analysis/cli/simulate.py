"""``simulate``: synthetic sessions (``simulate cohort``; ``simulate control`` is elsewhere).

Other modules add their commands to :data:`simulate_app` (``from fulcrum_analysis.cli.simulate
import simulate_app``); importing this module registers the group on the root app.
"""

from __future__ import annotations

import concurrent.futures
import os
import time
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from fulcrum_analysis._pool import SerialThreadExecutor, local_process_pool, shut_down_after
from fulcrum_analysis.cli._app import app, handle_errors, progress_bar, say
from fulcrum_analysis.cli._cluster import Scheduler, on_cluster
from fulcrum_analysis.cli._options import AT_LEAST_ONE, SEED, Range, checked

__all__ = ["LogKind", "cohort", "simulate_app"]


class LogKind(str, Enum):
    """``--log`` choices."""

    poses = "poses"
    joints = "joints"


simulate_app = typer.Typer(
    help="Simulate synthetic sessions: a patient cohort, or the closed-loop control study.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
app.add_typer(
    simulate_app,
    name="simulate",
    help="Simulate synthetic sessions: a patient cohort, or the closed-loop control study.",
)


@simulate_app.command("cohort")
@handle_errors
def cohort(
    out_dir: Annotated[
        Path,
        typer.Argument(
            help="Directory to write patient-01.mcap ... into (created; refused if it already "
            "holds .mcap files, unless --force)."
        ),
    ],
    patients: Annotated[
        int, typer.Option("--patients", "-n", callback=checked(AT_LEAST_ONE), help="Patients.")
    ] = 9,
    seed: Annotated[int, typer.Option("--seed", callback=checked(SEED), help="Cohort seed.")] = 0,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            "-j",
            callback=checked(AT_LEAST_ONE),
            help="Worker processes (default: one per CPU).",
        ),
    ] = None,
    scheduler: Scheduler = None,
    rate_hz: Annotated[
        float,
        typer.Option("--rate-hz", callback=checked(Range(low=1.0)), help="Pose sample rate, Hz."),
    ] = 150.0,
    log: Annotated[
        LogKind,
        typer.Option(
            "--log",
            help="What the files log: the probe pose and tip (poses), or the joints of the "
            "example robot free-wrist.urdf (joints; read them back with --robot free-wrist).",
        ),
    ] = LogKind.poses,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Write into an OUT_DIR that already holds .mcap files: replace its "
            "patient-NN.mcap files and remove those of an earlier, larger run (other files are "
            "kept; a patient-NN.mcap this command did not write is refused).",
        ),
    ] = False,
) -> None:
    """Simulate PATIENTS synthetic biopsy sessions (seeded) and write them as MCAP files.

    Patient i depends only on (SEED, i): the same seed gives the same files whatever the
    number of workers. Each file holds the probe pose and tip, the biopsy events, the ground
    truth under /truth/..., and every generating parameter in its metadata. An OUT_DIR that
    already holds .mcap files is refused unless --force is given. With --scheduler the
    patients are simulated on a Dask cluster, whose workers write the files into OUT_DIR (a
    folder they share, at the same path): the same bytes as a local run.
    """
    from fulcrum_analysis.sim.cohort import simulate_cohort
    from fulcrum_analysis.sim.procedure import ProcedureParams

    procedure = ProcedureParams(rate_hz=rate_hz)
    start = time.perf_counter()
    executor: concurrent.futures.Executor
    removed: list[Path] = []
    with on_cluster(scheduler, workers) as cluster:
        if isinstance(cluster, concurrent.futures.Executor):  # its workers write the files
            executor = cluster
            out_dir = out_dir.absolute()  # the workers' working directories are not ours
        elif workers == 1:
            executor = SerialThreadExecutor()
        else:
            # not a plain fork: the progress bar's refresh thread runs while the pool starts
            executor = local_process_pool(workers or min(patients, os.cpu_count() or 1))
        with shut_down_after(executor), progress_bar("simulating") as progress:
            paths = simulate_cohort(
                out_dir,
                n_patients=patients,
                seed=seed,
                procedure=procedure,
                executor=executor,
                progress=progress,
                overwrite=force,
                on_remove=removed.append,
                log=log.value,
            )
    elapsed = time.perf_counter() - start
    for p in paths:
        typer.echo(str(p))
    for p in removed:
        typer.echo(f"removed {p} (left by an earlier, larger run)")
    typer.echo(f"wrote {len(paths)} session(s) (seed {seed}) to {out_dir} in {elapsed:.1f} s")
    layout = Path(out_dir) / "foxglove-layout.json"  # sim.cohort writes it beside a pose log
    if log.value == "poses" and layout.is_file():
        typer.echo(f"to replay a session in Foxglove, open it with the layout {layout}")
    # --force keeps .mcap files that are not the simulator's: `report` would mix them in
    written = set(paths)
    others = sorted(
        p.name
        for p in out_dir.iterdir()
        if p.suffix.lower() == ".mcap" and p.is_file() and p not in written
    )
    if others:  # names found in the directory: shown escaped
        say(
            f"note: {out_dir} also holds {len(others)} .mcap file(s) not written by this run "
            f"({', '.join(others)}): `fulcrum-analysis report {out_dir}` would include them",
            err=True,
        )
