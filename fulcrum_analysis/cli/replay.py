"""``replay``: the on-line estimators of J run off line on a recorded session (issue 6).

The question the paper leaves open for clinical data: would a J learnt on line have predicted the
tip's motion better than the fixed-fulcrum lever model? See :mod:`fulcrum_analysis.replay`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, cast

import typer

from fulcrum_analysis._atomic import write_text_atomic
from fulcrum_analysis.cli._app import (
    app,
    console,
    handle_errors,
    loading_options,
    option_inputs,
    refuse_events_csv,
    refuse_overwriting_input,
    require_input,
    say_notes,
)
from fulcrum_analysis.cli._options import NON_NEGATIVE, POSITIVE, checked, choices
from fulcrum_analysis.core.jacobian import STRUCTURES
from fulcrum_analysis.io import LoadOptions

if TYPE_CHECKING:
    from fulcrum_analysis.core.jacobian import Structure

__all__ = ["replay"]


@app.command("replay")
@handle_errors
@loading_options
def replay(
    file: Annotated[
        Path,
        typer.Argument(
            help="A session (MCAP, rosbag2, ROS 1 bag, CSV of poses; clinical, synthetic or lab)."
        ),
    ],
    horizon_s: Annotated[
        float,
        typer.Option("--horizon-s", callback=checked(POSITIVE), help="Prediction horizon, s."),
    ] = 0.3,
    structure: Annotated[
        str,
        typer.Option(
            "--structure",
            **choices(STRUCTURES),
            help="J with four free entries (Eq. 1) or diagonal.",
        ),
    ] = "full",
    min_motion_mm: Annotated[
        float,
        typer.Option(
            "--min-motion-mm",
            callback=checked(NON_NEGATIVE),
            help="Score only where the wrist moves more.",
        ),
    ] = 1.0,
    csv: Annotated[
        str | None,
        typer.Option("--csv", metavar="OUT", help="Also write the scores as CSV ('-': stdout)."),
    ] = None,
    *,
    load: LoadOptions,
) -> None:
    """How well each estimator of J, run causally over the recording, predicts the tip's motion.

    For every sample where the wrist moves, each predictor forecasts T(k+h) - T(k) from
    W(k+h) - W(k); the fixed-fulcrum lever model about the session's least-squares fulcrum is the
    baseline. 'relative' is the RMS error over the RMS of the tip's motion itself.
    """
    refuse_overwriting_input(csv, file, *option_inputs(load))
    refuse_events_csv(load, file)
    require_input(file)
    from rich.markup import escape
    from rich.table import Table

    from fulcrum_analysis.io import read_session
    from fulcrum_analysis.replay import replay_session
    from fulcrum_analysis.report.tables import csv_text

    session = read_session(file, options=load)
    say_notes(session)
    result = replay_session(
        session,
        structure=cast("Structure", structure),
        horizon_s=horizon_s,
        min_motion_mm=min_motion_mm,
    )
    text = csv_text(result.to_frame(), float_format="%.6g")  # the patient id may be a formula
    if csv == "-":
        typer.echo(text, nl=False)
        return
    if csv is not None:  # before printing: a failed write must not follow a table
        write_text_atomic(csv, text)
    table = Table(
        title=(
            f"{escape(result.patient_id)}: tip motion predicted {result.horizon_s:.2f} s ahead "
            f"at {result.n_motion} samples (tip motion RMS {result.tip_motion_rms_mm:.2f} mm)"
        )
    )
    for name, justify in (("predictor", "left"), ("RMS (mm)", "right"),
                          ("median (mm)", "right"), ("p95 (mm)", "right"),
                          ("relative", "right")):  # fmt: skip
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for s in result.scores:
        table.add_row(escape(s.label), f"{s.rms_mm:.3f}", f"{s.median_mm:.3f}",
                      f"{s.p95_mm:.3f}", f"{s.relative:.3f}")  # fmt: skip
    console().print(table)
    typer.echo(f"best predictor: {result.score(result.best).label}")
    if csv is not None:
        typer.echo(f"wrote {csv}")
