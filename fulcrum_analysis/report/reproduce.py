"""Reproduce the paper on the default synthetic cohort.

Run as ``python -m fulcrum_analysis.report.reproduce reports/``.

Simulates the default cohort (9 patients, seed 0) and the control study (seed 0), analyses the
patients with :func:`~fulcrum_analysis.report.cohort.analyze_cohort` (the work of the cohort
report), and writes into the target directory what the repository commits under ``reports/``:

* ``README.md``: the paper's numbers and ours side by side, and the figures;
* ``summary.json``: every number of the report (cohort, patients, control study) and provenance;
* ``figures/``: Fig. 6, 7, 8, the moving fulcrum (PNG), and the control study's figures;
* ``tables/``: the per-site, per-patient and cohort tables, and Table 1 (CSV).

The target is replaced atomically, and only if it is empty or an earlier reproduction. The test
``tests/test_reports_fresh.py`` regenerates the numbers and compares them with the committed
``summary.json``, so the committed reproduction cannot go stale.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from fulcrum_analysis._atomic import replace_directory
from fulcrum_analysis._pool import in_background
from fulcrum_analysis._version import __version__
from fulcrum_analysis.core.definitions import DEFINITIONS
from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError
from fulcrum_analysis.report._outdir import check_replaceable_dir, has_summary_by
from fulcrum_analysis.report.cohort import (
    analyze_cohort,
    executor_pool,
    find_sessions,
    summary_document,
)
from fulcrum_analysis.report.cohort_figures import (
    render_boxplot,
    render_patient_figures,
    render_sensitivity,
)
from fulcrum_analysis.report.control_section import (
    PAPER_TABLE1_MEAN_ERROR_MM,
    TABLE1_NOTE,
    control_figures,
    control_summary,
    table1_frame,
)
from fulcrum_analysis.report.figures import save_png
from fulcrum_analysis.report.html import Provenance
from fulcrum_analysis.report.patient import FailedSession, PatientOptions, PatientResult
from fulcrum_analysis.report.statistics import (
    cross_variant_summary,
    interval_summary,
    interval_table,
)
from fulcrum_analysis.report.tables import (
    cohort_summary,
    patient_table,
    site_summary_table,
    site_table,
    write_csv,
)

__all__ = [
    "DEFAULT_PATIENTS",
    "DEFAULT_SEED",
    "GENERATOR",
    "PAPER",
    "DemoInputs",
    "Reproduction",
    "compare_summaries",
    "demo_inputs",
    "main",
    "reproduce",
]

#: What ``summary.json`` of a reproduction says in ``"generator"``.
GENERATOR = "fulcrum-analysis reproduce"
DEFAULT_PATIENTS = 9
DEFAULT_SEED = 0
#: The seeds of Table 1 as mean and spread (``simulate control --seeds 0-9``).
CONTROL_SEEDS: tuple[int, ...] = tuple(range(10))

#: The paper's numbers that the synthetic cohort is compared with.
PAPER: dict[str, float] = {
    "mean_error_mm": 7.5,  # §2.3 and Fig. 8: average fixed-fulcrum tip error, 9 patients
    "fulcrum_span_mm": 20.0,  # §2.3: "fulcrum point can move more than 2 cm"
    "control_constant_mm": PAPER_TABLE1_MEAN_ERROR_MM["constant"],
    "control_updated_mm": PAPER_TABLE1_MEAN_ERROR_MM["eq3"],
}

if TYPE_CHECKING:
    from fulcrum_analysis.sim.control import ControlSeeds, ControlStudy

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True, eq=False)
class Reproduction:
    """What :func:`reproduce` wrote.

    Attributes
    ----------
    out_dir
        The reproduction directory.
    results
        The analysed patients.
    summary
        The ``summary.json`` document.
    files
        Files written, relative to ``out_dir``.
    """

    out_dir: Path
    results: tuple[PatientResult, ...]
    summary: dict[str, Any]
    files: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class DemoInputs:
    """What the demo and the reproduction analyse (:func:`demo_inputs`).

    Attributes
    ----------
    sessions
        The cohort's session files, in patient order.
    control
        The control study and, if asked for, Table 1 over seeds, computed in a thread of this
        process (their results hold Sessions, which do not pickle); None without the study.
    """

    sessions: tuple[Path, ...]
    control: cf.Future[tuple[ControlStudy, ControlSeeds | None]] | None

    def control_results(self) -> tuple[ControlStudy | None, ControlSeeds | None]:
        """The control study and Table 1 over seeds (waits for them), or Nones."""
        return (None, None) if self.control is None else self.control.result()


def _control(seed: int, seeds: tuple[int, ...]) -> tuple[ControlStudy, ControlSeeds | None]:
    from fulcrum_analysis.sim.control import run_control_seeds, run_control_study

    return run_control_study(seed), run_control_seeds(seeds) if seeds else None


def demo_inputs(
    sessions_dir: Path,
    n_patients: int = DEFAULT_PATIENTS,
    seed: int = DEFAULT_SEED,
    *,
    executor: cf.Executor,
    control: bool = True,
    control_seeds: Sequence[int] = (),
    simulate: bool = True,
    progress: ProgressCallback | None = None,
) -> DemoInputs:
    """The one demo pipeline's inputs, for ``fulcrum-analysis demo`` and :func:`reproduce`.

    Starts the control study (``seed``; then Table 1 over ``control_seeds`` if any) in a thread,
    and meanwhile simulates the synthetic cohort (``n_patients``, ``seed``) into ``sessions_dir``
    through ``executor``, ``progress(done, total)`` in patients; ``simulate=False`` takes the
    sessions already in ``sessions_dir`` (they must be the cohort ``seed`` describes).
    """
    study = in_background(_control, seed, tuple(control_seeds)) if control else None
    if simulate:
        from fulcrum_analysis.sim.cohort import simulate_cohort

        simulate_cohort(sessions_dir, n_patients, seed, executor=executor, progress=progress)
    return DemoInputs(tuple(find_sessions(sessions_dir)), study)


def _check_replaceable(out: Path) -> None:
    check_replaceable_dir(
        out,
        is_ours=has_summary_by(GENERATOR),
        refusal="exists and is not a reproduction written by fulcrum_analysis.report.reproduce "
        "(no summary.json of it): refusing to replace it; choose a new or empty directory",
    )


def _fmt(v: float | None, digits: int = 2) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def _interval(ci: Sequence[float] | None, decimals: int = 2) -> str:
    """An interval's ends, to the ``decimals`` its method supports (``cohort.interval``)."""
    return "–" if not ci else f"{ci[0]:.{decimals}f} to {ci[1]:.{decimals}f}"


#: The README's "tuned to the paper / emerges" table: what the simulator was made to give,
#: and what it gives without being asked.
_CALIBRATION = (
    ("cohort mean tip error about 7.5 mm (Fig. 8)", "tuned",
     "the drift amplitudes of the supports (sim.cohort) were scaled until the cohort mean "
     "over seeds was near the paper's 7.5 mm; `python benchmarks/calibrate_cohort.py --seeds "
     "1-30` prints its distribution over seeds"),
    ("fulcrum moving by more than 2 cm", "input",
     "the true fulcrum's motion is an input of the simulator (drift of the rest points), not "
     "a finding; only its tracked estimate is an output of the analysis"),
    ("Table 1, J constant errs by about 2.4 mm per step", "tuned",
     "the lab supports' stiffnesses and depths (sim.lab) were chosen so that the constant "
     "lever-model J errs as in Table 1"),
    ("Table 1, J updated on line (Eq. 3) about 0.8 mm", "emerges",
     "the Eq. 3 gains (lambda) were never tuned to the paper"),
    ("per-site pattern, per-patient spread, interval widths, survey/holds/cross errors",
     "emerges", "not asked of the simulator"),
)  # fmt: skip


def _error_bars(results: Sequence[PatientResult]) -> dict[str, int]:
    """How Fig. 7's bar (the sd of |eps| from A, serial) compares with |eps| over the cohort."""
    s = np.concatenate([[], *(r.sites["error_norm_sd_serial_mm"] for r in results)])
    n = np.concatenate([[], *(r.sites["error_norm_mm"] for r in results)])
    return {
        "n_cores": int(n.size),
        "n_sd_at_least_half_the_error": int(np.count_nonzero(s >= n / 2)),
        "n_sd_at_least_the_error": int(np.count_nonzero(s >= n)),
    }


def _bars_sentence(bars: dict[str, int] | None) -> str:
    if not bars:
        return ""
    return (
        f": over the cohort's {bars['n_cores']} cores the bar is at least half the error at "
        f"{bars['n_sd_at_least_half_the_error']} and reaches the error itself at "
        f"{bars['n_sd_at_least_the_error']}"
    )


def sensitivity_rows(cohort: dict[str, Any], digits: int = 2) -> list[str]:
    """The sensitivity table's rows (Markdown) from ``summary.json``'s ``cohort``: one per
    fulcrum definition, and below ``cross`` one per other choice of what it leaves out
    (``cohort["cross_variants"]``, labelled ``cross, window only ±15 s`` ...)."""
    lines: list[str] = []
    for name, d in (cohort.get("definitions") or {}).items():
        diff = d.get("systematic_minus_targeted_mm")
        text = DEFINITIONS[name].description if name in DEFINITIONS else name
        lines.append(
            f"| {name} | {text} | {_fmt(d['mean_error_mm'])} | "
            f"{_interval(d['mean_error_mm_ci95'], digits)} | {_fmt(d.get('systematic_mm'))} | "
            f"{_fmt(d.get('targeted_mm'))} | {_fmt(diff)} "
            f"({_interval(d.get('systematic_minus_targeted_mm_ci95'), digits)}) |"
        )
        if name == "cross":  # the other choices of what cross leaves out, below it
            for v in (cohort.get("cross_variants") or {}).values():
                lines.append(
                    f"| {v['label']} | every sample except those within the window of the "
                    "core (part of its hold stays in the fit) | "
                    f"{_fmt(v['mean_error_mm'])} | {_interval(v['mean_error_mm_ci95'], digits)} "
                    "| – | – | – |"
                )
    return lines


def _readme(doc: dict[str, Any], figures: dict[str, str], command: str) -> str:
    c = doc["cohort"]
    how = c.get("interval") or {}
    digits = int(how.get("decimals", 2))
    ctl = doc.get("control")
    typical = doc["typical_patient"]
    lines = [
        "# The paper reproduced on the default synthetic cohort",
        "",
        "R. Chalard, D. Reversat, G. Morel, P. Mozer and M.-A. Vitrani, *Precisely positioning "
        "the tip of an instrument inserted through an orifice with a free wrist robot. "
        "Application to prostate biopsies*, International Journal of Computer Assisted "
        "Radiology and Surgery, 2018 (how to cite it and this toolkit: "
        "[`CITATION.cff`](../CITATION.cff)): the fixed-fulcrum "
        "analysis of §2 (Fig. 6-8) on the toolkit's synthetic cohort of "
        f"{c['n_patients']} patients (seed {doc['seed']}), and the control study of §3 "
        "(Table 1) on the simulated lab apparatus. Every file here is written by one command:",
        "",
        "```sh",
        command,
        "```",
        "",
        "and `tests/test_reports_fresh.py` regenerates the numbers and checks them against "
        "`summary.json`, so this page cannot silently go stale. The synthetic patients are not "
        "the paper's: the simulator was calibrated to give errors of the paper's magnitude, so "
        "the comparison checks that the analysis behaves as the paper's did, not that it "
        "recovers the paper's patients.",
        "",
        "## The paper's numbers and ours",
        "",
        "| quantity | paper | ours |",
        "|---|---|---|",
        f"| mean fixed-fulcrum tip error at the biopsy sites, cohort (mm) | "
        f"{PAPER['mean_error_mm']:.1f} | {_fmt(c['mean_error_mm'])} |",
        f"| per-patient mean tip error, range (mm) | shown in Fig. 8 | "
        f"{_fmt(c['min_patient_mean_mm'])} to {_fmt(c['max_patient_mean_mm'])} |",
        f"| largest tip error at a site (mm) | shown in Fig. 8 | {_fmt(c['max_error_mm'])} |",
        f"| fulcrum moves by (mm) | more than 20 | true: up to "
        f"{_fmt(c.get('max_true_span_mm'), 1)}, over 20 in "
        f"{c.get('n_patients_true_span_over_20mm', 0):.0f} of {c['n_patients']} patients; "
        f"tracked sideways: up to {_fmt(c['max_tracked_lateral_span_mm'], 1)}, over 20 in "
        f"{c['n_patients_tracked_lateral_span_over_20mm']:.0f} |",
        f"| biopsy cores per patient | 12 systematic + 3 targeted | "
        f"{c['n_sites'] / max(c['n_patients'], 1):.0f} |",
        f"| 95 % interval of the cohort mean, patients as clusters (mm) | – | "
        f"{_interval(c.get('mean_error_mm_ci95'), digits)} ({how.get('method', '–')}) |",
    ]
    if ctl:
        m = ctl["mean_error_mm"]
        lines += [
            f"| control study, mean step error, J constant, lever model (mm) | "
            f"{PAPER['control_constant_mm']:.2f} | {_fmt(m.get('constant'))} |",
            f"| control study, mean step error, J updated on line, Eq. 3 (mm) | "
            f"{PAPER['control_updated_mm']:.2f} | {_fmt(m.get('eq3'))} |",
        ]
        others = [e for e in ctl["estimators"] if e not in ("constant", "eq3")]
        labels = ctl.get("labels", {})
        for e in others:
            lines.append(
                f"| control study, mean step error, {labels.get(e, e)} (mm) | – | {_fmt(m[e])} |"
            )
    over = (ctl or {}).get("over_seeds")
    if over:
        seeds = over["seeds"]
        labels = ctl.get("labels", {}) if ctl else {}
        pr = over["plant_ranges"]
        first = over["first_step_displacement_mm"]
        lines += [
            "",
            f"**Table 1 over {len(seeds)} seeds** (`fulcrum-analysis simulate control --seeds "
            f"{seeds[0]}-{seeds[-1]}`): each seed draws its own lab plant (every stiffness "
            f"times a log-uniform factor in {pr['stiffness_factor'][0]:.2f}-"
            f"{pr['stiffness_factor'][1]:.2f}, each support's depth moved by "
            f"{pr['depth_mm'][0]:+.0f} to {pr['depth_mm'][1]:+.0f} mm) as well as its measured "
            "fulcrum and encoder noise; the single run above keeps the calibrated plant "
            f"(seed {ctl['seed'] if ctl else 0}).",
            "",
            "| estimator | paper (mm) | single run (mm) | mean ± sd over seeds (mm) |",
            "|---|---|---|---|",
        ]
        paper_t1 = {"constant": PAPER["control_constant_mm"], "eq3": PAPER["control_updated_mm"]}
        for e, v in over["mean_error_mm"].items():
            single = (ctl or {}).get("mean_error_mm", {}).get(e)
            lines.append(
                f"| {labels.get(e, e)} | {_fmt(paper_t1.get(e))} | {_fmt(single)} | "
                f"{v['mean']:.2f} ± {v['sd']:.2f} |"
            )
        lines += ["", TABLE1_NOTE]
        if "eq3" in first:
            lines += [
                "",
                "Where the per-step pattern differs from the paper's: the paper's first "
                "updated-J step on each axis overshoots the 10 mm; ours undershoots (first "
                f"step along x {first['eq3']['x']:.2f} mm, along z {first['eq3']['z']:.2f} "
                "mm, mean over seeds), because here J is learnt during that step from the "
                "lever model's, which is too large in magnitude.",
            ]
    lines += [
        "",
        "How the fulcrum's motion is measured: *true* is the largest distance between two "
        "positions of the simulator's true fulcrum (the point of the probe axis where the anal "
        "support acts) over a session; *tracked sideways* is the same for the sliding-window "
        f"fulcrum fit ({doc['window_s']:g} s windows, estimates one window apart) in the plane "
        "perpendicular to the session's mean probe axis. Along the axis a window of a probe "
        "pivoting by a few degrees determines the fulcrum badly: its estimate wanders there by "
        "centimetres (*tracked along the axis* below), which is estimation error, not motion, "
        "so it is left out of the tracked span.",
        "",
        "## Per patient",
        "",
        "| patient | cores | mean (mm) | median (mm) | max (mm) | A (mm) | true span (mm) "
        "| tracked sideways span (mm) | tracked along the axis (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in doc["patients"]:
        a = (p["fulcrum_x_mm"], p["fulcrum_y_mm"], p["fulcrum_z_mm"])
        lines.append(
            f"| {p['patient']} | {p['n_sites']} | {_fmt(p['mean_error_mm'])} | "
            f"{_fmt(p['median_error_mm'])} | {_fmt(p['max_error_mm'])} | "
            f"({a[0]:.1f}, {a[1]:.1f}, {a[2]:.1f}) | {_fmt(p['true_span_mm'], 1)} | "
            f"{_fmt(p['tracked_lateral_span_mm'], 1)} | {_fmt(p['tracked_axial_span_mm'], 1)} |"
        )
    if doc.get("site_summary"):
        lines += [
            "",
            "## Per biopsy site, over the cohort",
            "",
            "| site | cores | mean (mm) | max (mm) | mean eps x, y, z (mm) |",
            "|---|---|---|---|---|",
        ]
        for r in doc["site_summary"]:
            lines.append(
                f"| {r['site']} | {r['n_cores']:.0f} | {_fmt(r['mean_error_mm'])} | "
                f"{_fmt(r['max_error_mm'])} | {r['mean_ex_mm']:.1f}, {r['mean_ey_mm']:.1f}, "
                f"{r['mean_ez_mm']:.1f} |"
            )
    defs = c.get("definitions") or {}
    if defs:
        resampled = (
            f", {how['n_resamples']} resamples, seed {how['seed']}"
            if how.get("n_resamples") is not None
            else ""
        )
        lines += [
            "",
            "## How much the cohort mean depends on where A comes from",
            "",
            "The paper fits A on every sample of the session, then measures the error at poses "
            "that were part of the fit (in-sample). The same cohort under each definition of "
            "the samples A is fitted on, with the cohort mean's 95 % interval treating patients "
            f"as the independent units (the cores of a patient go together: "
            f"{how.get('description', '–')}{resampled}). {how.get('coverage', '')} "
            "`analyze --fulcrum-from NAME` picks the definition for one session. The rows "
            "`cross, window only ±15 s`, `±30 s` and `±60 s` leave out a window around each "
            "core and not its hold (the `cross` of before issue 21 is the first): a long hold "
            "stays partly in the fit, so the wider the window, the more out of sample and the "
            "larger the mean (`cross_variants` in `analyze --json` and in `summary.json`).",
            "",
            "| definition | A fitted on | mean (mm) | 95 % interval (mm) | systematic (mm) "
            "| targeted (mm) | systematic − targeted (mm) |",
            "|---|---|---|---|---|---|---|",
        ]
        lines += sensitivity_rows(c, digits)
        lines += [
            "",
            "Per site, every definition's interval is in `tables/cohort_intervals.csv`.",
        ]
    lines += [
        "",
        "## Tuned to the paper, or emerging",
        "",
        "Agreement with the paper on synthetic data is a consistency check, not evidence: "
        "some of the paper's numbers were put into the simulator.",
        "",
        "| number | tuned / input / emerges | how |",
        "|---|---|---|",
        *(f"| {what} | {kind} | {how} |" for what, kind, how in _CALIBRATION),
    ]
    lines += ["", "## Figures", ""]
    captions = {
        "fig8": "Fig. 8: tip error at the biopsy sites, per patient, with the cohort mean and "
        "its 95 % interval (patients as clusters)",
        "sensitivity": "The cohort mean under each fulcrum definition with its 95 % interval; "
        "the dashed line is the paper's 7.5 mm",
        "fig7": f"Fig. 7: tip error at the 15 sites of {typical} (the patient nearest the "
        "cohort mean); the error bars are ±1 sd of |eps| that the uncertainty of A alone "
        "explains (serially correlated residuals; the tip's covariance projected on eps's "
        "direction)" + _bars_sentence(doc.get("fig7_error_bars")),
        "fig6": f"Fig. 6: probe axes of {typical} and the least-squares fulcrum A, with the "
        "true fulcrum's path",
        "trajectory": f"The fulcrum of {typical} tracked over sliding windows, against the "
        "truth; the band is ±2 sd allowing for serially correlated residuals (statistical "
        "error only: the truth is often outside it, mostly along the probe axis)",
    }
    for key, rel in figures.items():
        caption = captions.get(key, key)
        lines += [f"**{caption}**", "", f"![{caption}]({rel})", ""]
    lines += [
        "## Files",
        "",
        "- `summary.json`: all the numbers above, per site and per patient, and provenance.",
        "- `tables/sites.csv` (every core), `tables/site_summary.csv` (per site label), "
        "`tables/patients.csv`, `tables/cohort_summary.csv`, `tables/cohort_intervals.csv` "
        "(the cohort mean's interval per definition, group and site)"
        + (
            ", `tables/table1.csv` (with its note, `tables/table1.txt`), "
            "`tables/table1-seeds.csv` (Table 1's mean per seed), `tables/table1-seeds-steps.csv` "
            "(each step over seeds)"
            if ctl
            else ""
        )
        + ".",
        "- `figures/`: the figures above (PNG).",
        "",
        "For the full HTML report (every patient, figures embedded) run `fulcrum-analysis demo`.",
        "",
        f"Made with fulcrum-analysis {doc['provenance']['package_version']}.",
        "",
    ]
    return "\n".join(lines)


def reproduce(
    out_dir: str | os.PathLike[str],
    *,
    n_patients: int = DEFAULT_PATIENTS,
    seed: int = DEFAULT_SEED,
    control: bool = True,
    cohort_dir: str | os.PathLike[str] | None = None,
    executor: cf.Executor | None = None,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
) -> Reproduction:
    """Simulate, analyse and write the reproduction of the paper into ``out_dir``.

    Parameters
    ----------
    out_dir
        Target directory (``reports/`` in the repository); replaced atomically.
    n_patients, seed
        The synthetic cohort (default: the default cohort, 9 patients, seed 0).
    control
        Also run the control study (Table 1) with ``seed``.
    cohort_dir
        Use these sessions instead of simulating (they must be the cohort ``seed`` describes).
    executor, workers
        Where the per-patient work runs (see :func:`report_cohort`); the control study runs in
        a thread of this process meanwhile.
    progress
        ``progress(done, total)`` over the whole run: ``total`` is ``2 * n + 2`` for ``n``
        patients (``n_patients``, or the sessions in ``cohort_dir``), the patients simulated
        (done at once with ``cohort_dir``), then analysed, then the figures and the writing.

    Returns
    -------
    Reproduction

    Notes
    -----
    Only the figures of the README are drawn (Fig. 8, and Fig. 6, Fig. 7 and the moving fulcrum of
    the typical patient); ``fulcrum-analysis demo`` writes the full report with every patient's.
    """
    out = Path(out_dir)
    _check_replaceable(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.work-", dir=out.parent))
    # the patients simulated (or found in cohort_dir), then analysed, the figures, the writing
    n = n_patients if cohort_dir is None else len(find_sessions(cohort_dir))
    total = 2 * n + 2

    def step(done: int) -> None:
        if progress is not None:
            progress(min(done, total), total)

    try:
        with executor_pool(executor, workers, n_patients) as pool:
            sessions = work / "sessions" if cohort_dir is None else Path(cohort_dir)
            inputs = demo_inputs(
                sessions, n_patients, seed, executor=pool, control=control,
                control_seeds=CONTROL_SEEDS, simulate=cohort_dir is None,
                progress=lambda d, t: step(d),
            )  # fmt: skip
            options = PatientOptions()
            outcomes = analyze_cohort(
                inputs.sessions, options=options, executor=pool,
                progress=lambda d, t: step(n + d),
            )  # fmt: skip
            results = [o for o in outcomes if isinstance(o, PatientResult)]
            failed = [o for o in outcomes if isinstance(o, FailedSession)]
            if not results:
                raise InvalidInputError(
                    "no session of the cohort could be analysed: "
                    + "; ".join(f.error for f in failed[:3]),
                    path=sessions,
                )
            sites = site_table(results)
            patients = patient_table(results)
            summary = cohort_summary(results, failed)
            means = patients["mean_error_mm"].to_numpy(dtype=np.float64)
            k = int(np.argmin(np.abs(means - float(np.mean(sites["error_norm_mm"])))))
            typical = results[k]
            intervals = interval_table(results)
            stats = {
                **interval_summary(intervals),
                "cross_variants": cross_variant_summary(results),
            }
            ci = stats["mean_error_mm_ci95"]
            box = pool.submit(render_boxplot, sites, None if ci is None else (ci[0], ci[1]))
            sensitivity = pool.submit(render_sensitivity, intervals)
            drawn = render_patient_figures(typical)
            boxplot = box.result()
            sensitivity_png = sensitivity.result()["png"]
            study, over_seeds = inputs.control_results()
            step(total - 1)

        provenance = Provenance(
            package_version=__version__,
            command_line=_command(out),
            created_utc=datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            inputs=tuple((o.file_name, o.sha256) for o in outcomes),
            extra=(("estimator", options.estimator),),
        )
        doc = summary_document(summary, patients, sites, failed, provenance)
        doc["cohort"].update(stats)
        by_site = site_summary_table(results)
        doc["site_summary"] = [
            {k: (v if isinstance(v, str) else float(v)) for k, v in row.items()}
            for row in by_site.to_dict(orient="records")
        ]
        doc.update(
            generator=GENERATOR,
            seed=seed,
            typical_patient=typical.patient_id,
            window_s=options.window_s,
            fig7_error_bars=_error_bars(results),
        )
        if study is not None:
            doc["control"] = control_summary(study)
        if over_seeds is not None and "control" in doc:
            from fulcrum_analysis.sim.lab import PLANT_RANGES

            doc["control"]["over_seeds"] = {
                "seeds": list(over_seeds.seeds),
                "plant_ranges": {k: list(v) for k, v in PLANT_RANGES.items()},
                "mean_error_mm": over_seeds.summary(),
                "first_step_displacement_mm": {
                    e: {
                        "x": float(over_seeds.displacement_mm[:, k, 0].mean()),
                        "z": float(over_seeds.displacement_mm[:, k, 4].mean()),
                    }
                    for k, e in enumerate(over_seeds.estimators)
                },
            }

        stage = work / "out"
        (stage / "figures").mkdir(parents=True)
        (stage / "tables").mkdir()
        figures: dict[str, str] = {"fig8": "figures/fig8-cohort-boxplot.png"}
        (stage / figures["fig8"]).write_bytes(boxplot["png"])
        figures["sensitivity"] = "figures/sensitivity.png"
        (stage / figures["sensitivity"]).write_bytes(sensitivity_png)
        for key, name, rel in (
            ("fig7", "sites", "figures/fig7-sites.png"),
            ("fig6", "axes", "figures/fig6-probe-axes.png"),
            ("trajectory", "trajectory", "figures/fulcrum-trajectory.png"),
        ):
            if name in drawn:
                (stage / rel).write_bytes(drawn[name]["png"])
                figures[key] = rel
        write_csv(sites, stage / "tables" / "sites.csv")
        write_csv(by_site, stage / "tables" / "site_summary.csv")
        write_csv(patients, stage / "tables" / "patients.csv")
        write_csv(summary, stage / "tables" / "cohort_summary.csv")
        write_csv(intervals, stage / "tables" / "cohort_intervals.csv")
        if over_seeds is not None:
            write_csv(over_seeds.seed_table(), stage / "tables" / "table1-seeds.csv")
            write_csv(
                over_seeds.table(),
                stage / "tables" / "table1-seeds-steps.csv",
                verbatim=("direction",),
            )
        if study is not None:
            write_csv(table1_frame(study), stage / "tables" / "table1.csv", verbatim=("direction",))
            (stage / "tables" / "table1.txt").write_text(TABLE1_NOTE + "\n", encoding="utf-8")
            for fig, caption, stem in control_figures(study):
                rel = f"figures/{stem}.png"
                save_png(fig, stage / rel)
                figures[caption] = rel
        text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
        (stage / "summary.json").write_text(text, encoding="utf-8")
        (stage / "README.md").write_text(_readme(doc, figures, _command(out)), encoding="utf-8")
        files = tuple(sorted(str(p.relative_to(stage)) for p in stage.rglob("*") if p.is_file()))
        if (out / "screenshots").is_dir():  # the browser test's, committed by hand: kept
            shutil.copytree(out / "screenshots", stage / "screenshots")
        replace_directory(stage, out)
        step(total)
        return Reproduction(out_dir=out, results=tuple(results), summary=doc, files=files)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _command(out: Path) -> str:
    return f"python -m fulcrum_analysis.report.reproduce {out.name}/"


def _numbers(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten a JSON document into ``{"a.b[2].c": leaf}``."""
    flat: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            flat.update(_numbers(v, f"{prefix}.{k}" if prefix else str(k)))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            flat.update(_numbers(v, f"{prefix}[{i}]"))
    else:
        flat[prefix] = obj
    return flat


def compare_summaries(
    fresh: dict[str, Any],
    committed: dict[str, Any],
    *,
    rtol: float = 1e-6,
    atol: float = 1e-6,
    sections: Sequence[str] = (
        "cohort",
        "patients",
        "site_summary",
        "control",
        "seed",
        "typical_patient",
    ),
) -> list[str]:
    """Differences between two ``summary.json`` documents, one line each (empty: they agree).

    Only ``sections`` are compared (not the provenance: dates, command lines, versions); numbers
    to ``rtol``/``atol``, everything else exactly.
    """
    problems = []
    for section in sections:
        a = _numbers(fresh.get(section), section)
        b = _numbers(committed.get(section), section)
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                problems.append(f"{key}: only in {'fresh' if key in a else 'committed'}")
                continue
            x, y = a[key], b[key]
            numeric = isinstance(x, (int, float)) and isinstance(y, (int, float))
            if numeric and not isinstance(x, bool) and not isinstance(y, bool):
                if not np.isclose(float(x), float(y), rtol=rtol, atol=atol):
                    problems.append(f"{key}: fresh {x!r}, committed {y!r}")
            elif x != y:
                problems.append(f"{key}: fresh {x!r}, committed {y!r}")
    return problems


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fulcrum_analysis.report.reproduce OUT_DIR``."""
    parser = argparse.ArgumentParser(
        prog="python -m fulcrum_analysis.report.reproduce",
        description="Reproduce the paper's figures and tables on the default synthetic cohort.",
    )
    parser.add_argument("out_dir", type=Path, help="target directory, e.g. reports/")
    parser.add_argument("--workers", type=int, default=None, help="worker processes")
    parser.add_argument("--no-control", action="store_true", help="skip the control study")
    parser.add_argument(
        "--cohort-dir",
        type=Path,
        default=None,
        help="use these sessions of the default cohort instead of simulating",
    )
    args = parser.parse_args(argv)
    try:
        rep = reproduce(
            args.out_dir, control=not args.no_control, cohort_dir=args.cohort_dir,
            workers=args.workers,
        )  # fmt: skip
    except (FulcrumAnalysisError, OSError) as err:
        sys.stderr.write(f"error: {err}\n")
        return 1
    sys.stdout.write(
        f"wrote {len(rep.files)} files to {rep.out_dir}: mean |eps| "
        f"{rep.summary['cohort']['mean_error_mm']:.2f} mm (paper 7.5 mm); "
        f"fulcrum-analysis {__version__}\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
