"""``info`` and ``validate``: describe any MCAP file, check session files against the format."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from fulcrum_analysis._text import printable
from fulcrum_analysis.cli._app import (
    app,
    handle_errors,
    loading_options,
    refuse_events_csv,
    require_input,
    say,
)
from fulcrum_analysis.io import LoadOptions

if TYPE_CHECKING:
    from fulcrum_analysis.io.inspect import FileDescription


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    when = datetime.fromtimestamp(ns // 1_000_000_000, tz=timezone.utc)
    return f"{when:%Y-%m-%dT%H:%M:%S}.{ns % 1_000_000_000:09d}Z ({ns} ns)"


#: Metadata values longer than this are cut by ``info`` (without ``--full``), characters.
METADATA_VALUE_WIDTH = 100


def _value(text: str, full: bool) -> str:
    """A metadata value on one line, cut after ``METADATA_VALUE_WIDTH`` characters unless full."""
    if full or len(text) <= METADATA_VALUE_WIDTH:
        return printable(text)
    return f"{printable(text[:METADATA_VALUE_WIDTH])}... ({len(text):,} characters)"


def format_description(d: FileDescription, *, full: bool = False) -> list[str]:
    """The lines ``info`` prints for one file (long metadata values cut unless ``full``).

    Text from the file (topics, types, names, metadata) is shown escaped
    (:func:`fulcrum_analysis._text.printable`): one line each, no terminal escape.
    """
    lines = [
        f"file:        {d.path}",
        f"size:        {d.size_bytes:,} bytes",
        f"profile:     {d.profile or '-'}",
        f"library:     {d.library or '-'}",
        f"messages:    {d.message_count:,}",
        *([f"counts:      {printable(d.count_note)}"] if d.count_note else []),
        f"duration:    {d.duration_s:.3f} s",
        f"start:       {_stamp(d.start_ns)}",
        f"end:         {_stamp(d.end_ns)}",
    ]
    comp = ", ".join(f"{k}: {v}" for k, v in sorted(d.compressions.items()))
    lines.append(f"chunks:      {d.chunk_count}" + (f" ({comp})" if comp else ""))
    lines.append(f"summary:     {'yes' if d.has_summary else 'no'}")
    lines.append(f"schemas:     {d.schema_count}")
    lines.append(f"channels:    {len(d.channels)}")
    width = max((len(printable(c.topic)) for c in d.channels), default=0)
    for c in d.channels:
        hz = c.rate_hz
        rate = "" if hz is None else f" ({hz:.1f} Hz)" if hz >= 0.1 else f" ({hz:.2g} Hz)"
        kind = c.schema_name or "(no schema)"
        enc = f" [{c.message_encoding}]" if c.message_encoding else ""
        lines.append(
            f"  ({c.id}) {printable(c.topic):<{width}}  {c.message_count:>10,} msgs{rate}  "
            f"{printable(kind)}{printable(enc)}"
        )
    lines.append(f"attachments: {len(d.attachments)}")
    for a in d.attachments:
        media = printable(a.media_type or "no media type")
        lines.append(f"  {printable(a.name)} ({media}, {a.size:,} bytes)")
    if d.salvage is not None:
        sv = d.salvage
        lost = len(sv.lost_chunks)
        lines.append(
            f"salvage:     {sv.chunks_read} chunks read, {lost} lost, "
            f"{sv.bytes_skipped:,} damaged bytes skipped"
            + ("" if lost or sv.damage or sv.bytes_skipped else " (nothing lost)")
        )
        for lc in sv.lost_chunks:
            span = "" if lc.start_ns is None else f", log time {_stamp(lc.start_ns)}"
            span += "" if lc.end_ns is None else f" to {_stamp(lc.end_ns)}"
            lines.append(f"  lost chunk at offset {lc.offset}: {printable(lc.reason)}{span}")
        for text in sv.damage:
            lines.append(f"  damage: {printable(text)}")
    lines.append(f"metadata:    {len(d.metadata)}")
    if d.inferred:
        lines.append(
            "  none in the container: loading infers patient_id (the file or folder name, or "
            "--patient-id) and source (clinical with an events topic, lab without, or --source); "
            "the probe length comes from the tip topic or --probe-length-mm"
        )
    for name, values in d.metadata:
        lines.append(f"  {name}:")
        for key in sorted(values):
            lines.append(f"    {printable(key)}: {_value(values[key], full)}")
    return lines


@app.command()
@handle_errors
def info(
    file: Annotated[
        Path,
        typer.Argument(
            help="A recording: MCAP file, rosbag2 folder, ROS 1 bag (any topics) or PLUS "
            "sequence metafile (its transforms)."
        ),
    ],
    full: Annotated[
        bool,
        typer.Option(
            "--full",
            help=f"Print metadata values whole (else cut after {METADATA_VALUE_WIDTH} characters).",
        ),
    ] = False,
    salvage: Annotated[
        bool,
        typer.Option(
            "--salvage",
            help="Describe the complete, CRC-valid chunks of a truncated or damaged MCAP file "
            "and what was lost, instead of refusing it.",
        ),
    ] = False,
) -> None:
    """Topics, types, counts, duration and metadata of one recording (MCAP, rosbag2, ROS 1 bag)."""
    require_input(file)
    from fulcrum_analysis.io.inspect import describe_file

    for line in format_description(describe_file(file, salvage=salvage), full=full):
        say(line)  # topic, schema and attachment names are the file's text too


@app.command()
@handle_errors
@loading_options
def validate(
    files: Annotated[
        list[Path],
        typer.Argument(
            help="Sessions to check (MCAP files, rosbag2 folders, ROS 1 bags, CSVs of poses)."
        ),
    ],
    *,
    load: LoadOptions,
) -> None:
    """Check files against the session format (data_schema/); exit 1 if any is invalid.

    Prints one line per file: 'ok: FILE' (with notes such as "(frame 'base_link', not
    robot_base)") or 'invalid: FILE: problem; problem ...'.
    """
    refuse_events_csv(load, *files)
    from fulcrum_analysis.io.inspect import validate_file

    bad = 0
    for f in files:
        result = validate_file(f, options=load)
        if result.ok:
            notes = f" ({'; '.join(result.notes)})" if result.notes else ""
            say(f"ok: {f}{notes}")
        else:
            bad += 1
            say(f"invalid: {f}: {'; '.join(result.problems)}")
    if bad:
        raise typer.Exit(code=1)
