"""The control study (paper §3, Table 1) as a section of the HTML report and of summary.json.

The study itself is :func:`fulcrum_analysis.sim.control.run_control_study`; its figures (Fig.
11-13) are drawn by :mod:`fulcrum_analysis.report.control_figures`. This module only lays them
out: Table 1 side by side with the paper's numbers, and the figures, which the report also
writes as files (``tables/table1.csv``, ``figures/control-*.png``).
"""

from __future__ import annotations

import html
import io
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fulcrum_analysis.core.jacobian import estimator_label
from fulcrum_analysis.report.figures import save_png
from fulcrum_analysis.report.html import HtmlSection, table_html
from fulcrum_analysis.report.tables import csv_text

if TYPE_CHECKING:
    from fulcrum_analysis.sim.control import ControlStudy

__all__ = [
    "PAPER_TABLE1_MEAN_ERROR_MM",
    "TABLE1_NOTE",
    "control_figures",
    "control_section",
    "control_summary",
]

#: The paper's Table 1: mean step error with a constant J and with J updated on line (Eq. 3),
#: keyed by the estimator that stands for each column here.
PAPER_TABLE1_MEAN_ERROR_MM: dict[str, float] = {"constant": 2.36, "eq3": 0.81}

#: What Table 1's numbers are worth, said wherever it is shown (the HTML, ``table1.txt`` beside
#: ``table1.csv``, the READMEs): which column is tuned to the paper, and how far the untuned one
#: moves with the seed and the estimator's settings. Measured on the default apparatus with
#: ``fulcrum-analysis simulate control --seeds 0-9`` and ``python benchmarks/eq3_settings.py
#: --calibrated`` (issue 21).
TABLE1_NOTE = (
    "What a step's error is: |10 mm − displacement norm|, how far the length of the achieved "
    "tip displacement is from 10 mm (as in the paper's Table 1), not a tip-position error. "
    "The constant-J column is tuned to the paper by construction: the lab plant's stiffnesses "
    "were chosen so that the lever model's steps fall short as in the paper's (2.36 mm). The "
    "Eq. 3 column (eq3) is not tuned, and no single value of it is a finding: 0.66 mm on the "
    "calibrated plant (seed 0), 0.63 ± 0.09 mm over seeds 0-9 (each drawing its own plant: "
    "0.49 to 0.74 mm), below the paper's 0.81 mm on every one of them; from 0.69 to 0.46 mm "
    "as its gain lambda goes from 0.02 to 0.5 (0.05 here), and 0.32 mm with the other "
    "set-point law (--law step). What holds across these settings is the order: an updated J "
    "well below the constant one."
)


def control_summary(study: ControlStudy) -> dict[str, Any]:
    """The study's numbers for ``summary.json``: mean step error per estimator and each step."""
    table = study.table()
    return {
        "seed": study.seed,
        "structure": study.structure,
        "estimators": list(study.estimators),
        "labels": {e: estimator_label(e) for e in study.estimators},
        "mean_error_mm": {k: float(v) for k, v in study.mean_error_mm().items()},
        "paper_mean_error_mm": dict(PAPER_TABLE1_MEAN_ERROR_MM),
        "steps": [
            {
                "step": int(row["step"]),
                "direction": str(row["direction"]),
                **{
                    f"{e}_displacement_norm_error_mm": float(row[f"{e}_displacement_norm_error_mm"])
                    for e in study.estimators
                },
            }
            for row in table.to_dict(orient="records")
            if row["step"] != "mean"
        ],
    }


def control_figures(study: ControlStudy) -> list[tuple[Figure, str, str]]:
    """Fig. 11-13 and Table 1 of the study as ``(figure, caption, file stem)``.

    Drawn by :mod:`fulcrum_analysis.report.control_figures`.
    """
    from fulcrum_analysis.report import control_figures as cf  # matplotlib: imported when drawn

    out: list[tuple[Figure, str, str]] = []
    for name, caption, stem in (
        (
            "tip_steps_figure",
            "Fig. 11-12: tip displacement and J entries during the steps along x and z",
            "control-fig11-12-steps",
        ),
        (
            "cross_figure",
            "Fig. 13: tip and wrist along the cross, with the probe axes",
            "control-fig13-cross",
        ),
        (
            "table1_figure",
            "Table 1: |10 mm − displacement norm| of each step per estimator",
            "control-table1",
        ),
    ):
        out.append((getattr(cf, name)(study), caption, stem))
    return out


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    save_png(fig, buf)
    return buf.getvalue()


def table1_frame(study: ControlStudy) -> pd.DataFrame:
    """Table 1 compact: one row per step, each estimator's ``<name>_displacement_norm_error_mm``
    (``|10 mm - displacement norm|``, not a tip-position error)."""
    cols = ["step", "direction", *(f"{e}_displacement_norm_error_mm" for e in study.estimators)]
    return study.table()[cols].copy()


def control_section(
    study: ControlStudy, figures: Sequence[tuple[bytes, str]] | None = None
) -> HtmlSection:
    """The HTML section of the control study: the comparison with the paper, Table 1, figures.

    Parameters
    ----------
    study
        The result of :func:`fulcrum_analysis.sim.control.run_control_study`.
    figures
        PNG bytes and captions; default: :func:`control_figures` rendered here.
    """
    means = study.mean_error_mm()
    rows = []
    for name in study.estimators:
        paper = PAPER_TABLE1_MEAN_ERROR_MM.get(name, float("nan"))
        rows.append(
            {
                "estimator": name,
                "model": estimator_label(name),
                "paper's published mean error (mm)": paper,
                "ours (mm)": means[name],
                "ours (% of 10 mm)": 10.0 * means[name],
            }
        )
    comparison = pd.DataFrame(rows)
    ratio = means.get("constant", np.nan) / means.get("eq3", np.nan)
    body = [
        "<p>The lab apparatus of §3.2 simulated: the probe through two foam blocks, stiff along "
        "z and soft along x; the tip is asked for a cross of ±10 mm steps (+x, −x, −x, +x, "
        "then the same along z) once per estimator of J, with the same apparatus and noise.</p>",
        f"<p>{html.escape(TABLE1_NOTE)}</p>",
        table_html(
            comparison,
            digits=2,
            text_columns=("estimator", "model"),
            href="tables/control_comparison.csv",
        ),
    ]
    if np.isfinite(ratio):
        body.append(
            f"<p>Updating J on line (Eq. 3) divides the mean step error by {ratio:.1f} "
            f"(paper: {2.36 / 0.81:.1f}).</p>"
        )
    body.append("<h3>Table 1: |10 mm − displacement norm| of each step (mm)</h3>")
    t1 = table1_frame(study)
    body.append(
        table_html(
            t1, digits=2, text_columns=("step", "direction"), href="tables/table1.csv",
            headings={f"{e}_displacement_norm_error_mm": f"{estimator_label(e)} (mm)"
                      for e in study.estimators},
        )
    )  # fmt: skip
    files: list[tuple[str, bytes | str]] = [
        ("tables/control_comparison.csv", csv_text(comparison)),
        ("tables/table1.csv", csv_text(t1, verbatim=("direction",))),
        ("tables/table1.txt", TABLE1_NOTE + "\n"),
    ]
    if figures is not None:
        pngs = tuple(figures)
    else:
        drawn = [(_png(f), c, stem) for f, c, stem in control_figures(study)]
        pngs = tuple((png, c) for png, c, _ in drawn)
        files += [(f"figures/{stem}.png", png) for png, _, stem in drawn]
    return HtmlSection(
        title="Control study (Table 1)",
        anchor="control",
        body_html="".join(body),
        figures=pngs,
        files=tuple(files),
    )
