"""The kinematic error budget of a joint-space cohort as a section of the report.

``report COHORT --robot URDF ... --kinematic-sd FILE`` computes each session's row in the
session's own task, from the joint log of its one read
(:func:`~fulcrum_analysis.report.patient.budget_row` in
:func:`~fulcrum_analysis.report.patient.analyze_patient`). The budget itself is
:func:`fulcrum_analysis.core.budget.kinematic_budget`, reached through
:func:`fulcrum_analysis.io.session_io.session_kinematic_budget`; the section lays the rows out
as one table, per patient: the fixed-fulcrum model error (mean ``|eps|`` at the sites) beside
the part of it that the robot's kinematic uncertainty explains.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import pandas as pd

from fulcrum_analysis.core.budget import COVERS, NOT_COVERED
from fulcrum_analysis.report.html import HtmlSection, table_html
from fulcrum_analysis.report.tables import csv_text

__all__ = ["budget_section"]


def budget_section(rows: Sequence[dict[str, Any]], kinematic_sd: str) -> HtmlSection:
    """The report's section: one row per patient, model error beside the kinematic part."""
    ok = [r for r in rows if "error" not in r]
    frame = pd.DataFrame(
        {
            "patient": [r["patient_id"] for r in ok],
            "file": [r["file"] for r in ok],
            "sites": [r["n_sites"] for r in ok],
            "mean |eps| (mm)": [r["mean_error_norm_mm"] for r in ok],
            "kinematic sd, rms (mm)": [r["rms_kinematic_sd_mm"] for r in ok],
            "kinematic sd, max (mm)": [r["max_kinematic_sd_mm"] for r in ok],
            "of it: encoder noise, rms (mm)": [r["rms_encoder_noise_sd_mm"] for r in ok],
            "share of mean eps^2 (%)": [100 * r["kinematic_share"] for r in ok],
            "A: kinematic sd (mm)": [r["fulcrum_kinematic_sd_mm"] for r in ok],
            "largest constant part": [r["top_parameter"] for r in ok],
        }
    )
    from html import escape

    intro = (
        "<p>The robot's kinematic parameters perturbed by the standard deviations of "
        f"<code>{escape(os.path.basename(kinematic_sd))}</code> and propagated to the fulcrum "
        "A and to the tip error eps at each site, to first order through the Jacobian of the "
        "forward kinematics. The budget covers "
        f"{escape(', '.join(COVERS))}, as the file states them; it does not cover "
        f"{escape(', '.join(NOT_COVERED))}. <em>kinematic sd</em> is the rms size of the "
        "change of eps that this uncertainty makes (the encoder noise's part apart); set "
        "beside mean |eps|, the fixed-fulcrum model error, it says how much of the error the "
        "robot could explain.</p>"
    )
    failed = [r for r in rows if "error" in r]
    tail = "".join(f"<p>not computed: {escape(r['error'])}</p>" for r in failed)
    body = intro + table_html(
        frame, digits=3, text_columns=("patient", "file", "largest constant part"),
        href="tables/kinematic_budget.csv",
    )  # fmt: skip
    return HtmlSection(
        title="Kinematic error budget", anchor="kinematic-budget", body_html=body + tail,
        files=(("tables/kinematic_budget.csv", csv_text(frame)),),
    )  # fmt: skip
