"""``convert IN -o OUT.mcap``: a CSV, a bag or a rosbag2 folder into the session format."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from fulcrum_analysis.cli._app import (
    app,
    fail,
    handle_errors,
    loading_options,
    option_inputs,
    refuse_events_csv,
    refuse_overwriting_input,
    require_input,
    say,
    say_notes,
)
from fulcrum_analysis.io import LoadOptions

__all__ = ["convert"]


@app.command()
@handle_errors
@loading_options
def convert(
    source: Annotated[
        Path,
        typer.Argument(
            help="A CSV of poses (columns in data_schema/README.md), an MCAP file, a rosbag2 "
            "folder, a ROS 1 bag or a PLUS sequence metafile (.mha, .mhd).",
            show_default=False,
        ),
    ],
    output: Annotated[Path, typer.Option("--output", "-o", help="The session MCAP file to write.")],
    *,
    load: LoadOptions,
) -> None:
    """Write a recording in the toolkit's session format (ROS 2 MCAP, opens in Foxglove).

    The recording is read and checked as analyze reads it; the metadata it cannot hold (the
    patient id, the source) is inferred and listed under 'inferred' in the output's record.
    """
    refuse_overwriting_input(output, source, *option_inputs(load))
    if not output.parent.is_dir():
        raise fail(f"{output}: cannot write the session: no directory {output.parent}")
    refuse_events_csv(load, source)
    require_input(source)
    from fulcrum_analysis.io import convert_recording

    session = convert_recording(source, output, options=load)
    say_notes(session)
    say(  # the patient id is the recording's text: shown escaped
        f"wrote {output}: {session.n_samples} samples over {session.duration_s:.1f} s, "
        f"{len(session.events)} biopsy events, patient {session.patient_id}"
    )
