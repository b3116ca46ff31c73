"""The kinematic error budget of a joint-space cohort as a section of the report.

``report COHORT --robot URDF ... --kinematic-sd FILE`` computes each session's row in the
session's own task, from the joint log of its one read (:func:`budget_row` in
:func:`~fulcrum_analysis.report.patient.analyze_patient`; :func:`session_budget_row` does the
same for one file). The budget itself is :func:`fulcrum_analysis.core.budget.kinematic_budget`,
reached through :func:`fulcrum_analysis.io.session_io.session_kinematic_budget`; the section
lays the rows out as one table, per patient: the fixed-fulcrum model error (mean ``|eps|`` at
the sites) beside the part of it that the robot's kinematic uncertainty explains.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from fulcrum_analysis._pool import map_ordered
from fulcrum_analysis.core.budget import COVERS, NOT_COVERED, KinematicBudget
from fulcrum_analysis.errors import FulcrumAnalysisError
from fulcrum_analysis.io import LoadOptions
from fulcrum_analysis.report.html import HtmlSection, table_html
from fulcrum_analysis.report.tables import csv_text

__all__ = ["budget_row", "budget_rows", "budget_section", "session_budget_row"]


def session_budget_row(
    path: str | os.PathLike[str], load: LoadOptions, kinematic_sd: str | os.PathLike[str]
) -> dict[str, Any]:
    """One session's budget in a row (module level: it runs in worker processes).

    Returns
    -------
    dict
        ``file``, ``patient_id``, ``n_sites``, ``mean_error_norm_mm``,
        ``rms_kinematic_sd_mm``, ``rms_encoder_noise_sd_mm`` (its per-sample noise part),
        ``max_kinematic_sd_mm``, ``kinematic_share``,
        ``fulcrum_kinematic_sd_mm``, the largest constant parameter's part (``top_parameter``,
        ``top_parameter_mm``); or ``file`` and ``error`` if the session fails.
    """
    from fulcrum_analysis.io.session_io import load_joint_session, session_kinematic_budget

    p = Path(path)
    try:  # the joint log kept from the one read of the file (issue 23)
        (session, _, _), joints = load_joint_session(p, options=load)
        budget = session_kinematic_budget(session, load, kinematic_sd, joints)
    except FulcrumAnalysisError as err:
        return {"file": p.name, "error": str(err.with_path(p))}
    return budget_row(p.name, session.patient_id, budget)


def budget_row(file_name: str, patient_id: str, budget: KinematicBudget) -> dict[str, Any]:
    """The row of :func:`session_budget_row` of a budget already computed."""
    contrib = budget.parameter_contributions_mm()
    top = int(np.argmax(contrib)) if contrib.size else 0
    par = budget.parameters[top] if budget.parameters else None
    return {
        "file": file_name,
        "patient_id": patient_id,
        "n_sites": len(budget.sites),
        "mean_error_norm_mm": budget.mean_error_norm_mm,
        "rms_kinematic_sd_mm": budget.rms_kinematic_sd_mm,
        "rms_encoder_noise_sd_mm": budget.rms_encoder_noise_sd_mm,
        "max_kinematic_sd_mm": max((s.kinematic_sd_mm for s in budget.sites), default=0.0),
        "kinematic_share": budget.kinematic_share,
        "fulcrum_kinematic_sd_mm": float(np.sqrt(np.trace(budget.fulcrum_cov_mm2))),
        "top_parameter": f"{par.joint} {par.kind}" if par else "",
        "top_parameter_mm": float(contrib[top]) if contrib.size else 0.0,
    }


def budget_rows(
    paths: Sequence[str | os.PathLike[str]],
    load: LoadOptions,
    kinematic_sd: str | os.PathLike[str],
    executor: cf.Executor | None = None,
) -> list[dict[str, Any]]:
    """:func:`session_budget_row` of every session, in order (through ``executor`` if given)."""
    if executor is None:
        return [session_budget_row(p, load, kinematic_sd) for p in paths]
    return map_ordered(executor, session_budget_row, paths, load, kinematic_sd)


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
