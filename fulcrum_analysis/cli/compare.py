"""``compare``: two finished reports side by side (their cohort statistics and per-patient
means, with the differences), read from what they wrote; no recording is opened."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from fulcrum_analysis._atomic import write_text_atomic
from fulcrum_analysis._text import printable
from fulcrum_analysis.cli._app import app, console, handle_errors, refuse_overwriting_input, say

__all__ = ["compare"]


def _safe_line(line: str) -> str:
    """A CSV line with its control characters escaped, a CRLF row end kept."""
    end = "\r" if line.endswith("\r") else ""
    return printable(line.removesuffix("\r")) + end


def _num(value: float, unit: str) -> str:
    if not math.isfinite(value):
        return "–"
    return f"{value:.0f}" if unit == "count" else f"{value:.3f}"


@app.command("compare")
@handle_errors
def compare(
    report_a: Annotated[Path, typer.Argument(help="A report directory (written by report).")],
    report_b: Annotated[Path, typer.Argument(help="Another report directory.")],
    csv: Annotated[
        str | None,
        typer.Option(
            "--csv",
            metavar="OUT",
            help="Also write every compared number as CSV ('-': stdout only the CSV).",
        ),
    ] = None,
    every: Annotated[
        bool,
        typer.Option(
            "--all", help="Show every number of each fulcrum definition, not only its mean."
        ),
    ] = False,
) -> None:
    """Put two reports' cohort statistics and per-patient mean |eps| side by side, with B - A.

    Only each report's summary.json is read. A number or a patient found in one report only is
    shown with the other side empty ('–').
    """
    refuse_overwriting_input(csv, report_a, report_b)
    from rich.markup import escape
    from rich.table import Table

    from fulcrum_analysis.report.compare import compare_reports
    from fulcrum_analysis.report.tables import csv_text

    cmp = compare_reports(report_a, report_b)
    text = csv_text(cmp.to_frame(), float_format="%.10g")
    for key in cmp.differences():
        say(f"note: the reports differ in {key} ({cmp.how_a[key]} in A, {cmp.how_b.get(key)} "
            "in B): B - A mixes that change with the data's", err=True)  # fmt: skip
    if csv == "-":  # a patient id from a file reaches a terminal: no control character with it
        typer.echo("\n".join(_safe_line(line) for line in text.split("\n")), nl=False)
        return
    if csv is not None:  # before printing: a failed write must not follow a table
        write_text_atomic(csv, text)
    for side, path, how in (("A", report_a, cmp.how_a), ("B", report_b, cmp.how_b)):
        say(f"{side}: {path}: " + ", ".join(f"{k} {v}" for k, v in how.items()))
    shown = cmp.cohort
    if not every:
        shown = shown[~shown["metric"].str.contains(".", regex=False)
                      | shown["metric"].str.endswith(".mean_error_mm")]  # fmt: skip
    a, b = escape(str(report_a)), escape(str(report_b))
    table = Table(title=f"cohort: A = {a}, B = {b}")
    for name, justify in (("metric", "left"), ("unit", "left"), ("A", "right"), ("B", "right"),
                          ("B - A", "right")):  # fmt: skip
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for metric, unit, va, vb, diff in shown.itertuples(index=False, name=None):
        table.add_row(escape(metric), unit, _num(va, unit), _num(vb, unit), _num(diff, unit))
    console().print(table)
    table = Table(title="mean |eps| per patient (mm)")
    for name, justify in (("patient", "left"), ("A", "right"), ("B", "right"),
                          ("B - A", "right")):  # fmt: skip
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for patient, va, vb, diff in cmp.patients.itertuples(index=False, name=None):
        table.add_row(escape(patient), _num(va, "mm"), _num(vb, "mm"), _num(diff, "mm"))
    console().print(table)
    if csv is not None:
        typer.echo(f"wrote {csv}")
