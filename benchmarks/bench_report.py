"""Where the time of a cohort report goes: loading, analysis, figures, writing.

Run: ``python benchmarks/bench_report.py [COHORT_DIR] [--formats png,svg] [--repeat 3]``

``COHORT_DIR`` defaults to the default synthetic cohort, simulated into a temporary directory
(``fulcrum-analysis simulate cohort``: 9 patients, seed 0). Everything runs in this process, one
session after the other (the report with ``workers=1``), so that the split is of the work itself:

1. load: ``read_session`` of every session (truth included, as the report reads them);
2. analysis: ``result_from_session`` of each (fits, moving fulcrum, cross-validation, sites);
3. figures: every figure of the report, rendered once per format (PNG always, for the HTML);
4. writing: the rest of the report (tables, statistics over the cohort, summary.json, HTML),
   i.e. the whole ``report_cohort(workers=1)`` minus the three above.

After it, the same report drawn again from its result records (``report --from-results``:
:func:`~fulcrum_analysis.report.cohort.redraw_report`, no recording read); issue 23 asks it
under a third of the report.

Beside the split, the way a user would load and analyse the same sessions: ``read_session`` +
``analyze_session`` with the report's options (estimator, moving-fulcrum window), not the
report's own per-session function; issue 23 asks the report within 1.5x of it.

It prints the split and the ratio report / (load + analysis) (target <= 2x), in CPU time of this
process (everything runs in it, so CPU time is the work, whatever else the machine runs) and in
wall time. Each stage is the best of ``--repeat`` runs, the report's too (on a shared machine a
stage's time varies by a third from one run to the next, and the least is the least disturbed);
the runs alternate the two clocks. The machine's load average is printed too.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import read_session
from fulcrum_analysis.report.cohort import find_sessions, redraw_report, report_cohort
from fulcrum_analysis.report.cohort_figures import (
    check_formats,
    render_boxplot,
    render_patient_figures,
    render_sensitivity,
)
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.statistics import interval_summary, interval_table
from fulcrum_analysis.report.tables import sessions_of, site_table
from fulcrum_analysis.sim.cohort import simulate_cohort


def split(
    paths: list[Path], out: Path, formats: tuple[str, ...], clock: Callable[[], float]
) -> dict[str, float]:
    """Seconds (of ``clock``) spent in each stage, and the whole report, for ``paths``."""
    opts = PatientOptions()
    tu = clock()
    for p in paths:  # the user's way: read, then analyse with the report's options
        analyze_session(
            read_session(p, topics=opts.topics, options=opts.load, truth=True),
            estimator=opts.estimator,
            window_s=opts.window_s,
        )
    t0 = clock()
    sessions = [read_session(p, topics=opts.topics, options=opts.load, truth=True) for p in paths]
    t1 = clock()
    results = [
        result_from_session(s, opts, file_name=p.name) for s, p in zip(sessions, paths, strict=True)
    ]
    t2 = clock()
    for r, k in zip(results, sessions_of(results), strict=True):
        render_patient_figures(r, k.label, formats)
    sites = site_table(results)
    intervals = interval_table(results)
    ci = interval_summary(intervals)["mean_error_mm_ci95"]
    render_boxplot(sites, None if ci is None else (ci[0], ci[1]), formats)
    render_sensitivity(intervals, formats)
    t3 = clock()
    del sessions
    report_cohort(paths[0].parent, out, files=paths, workers=1, options=opts, formats=formats,
                  force=True)  # fmt: skip
    t4 = clock()
    redraw_report(out, out.with_name(out.name + "-redrawn"), workers=1, formats=formats,
                  force=True)  # fmt: skip
    t5 = clock()
    load, analysis, figures, total = t1 - t0, t2 - t1, t3 - t2, t4 - t3
    return {"load": load, "analysis": analysis, "figures": figures,
            "writing": max(0.0, total - load - analysis - figures), "report": total,
            "user": t0 - tu, "redraw": t5 - t4}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cohort", nargs="?", type=Path, help="directory of .mcap sessions")
    parser.add_argument("--formats", default="png", help="figure formats (default png)")
    parser.add_argument("--repeat", type=int, default=3, help="runs (the best of each is printed)")
    args = parser.parse_args()
    formats = check_formats(args.formats.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        cohort = args.cohort
        if cohort is None:
            cohort = Path(tmp) / "cohort"
            t0 = time.perf_counter()
            simulate_cohort(cohort)
            print(f"simulated the default cohort in {time.perf_counter() - t0:.1f} s")
        paths = find_sessions(cohort)
        # warm up (imports, matplotlib's font cache) on one session: not timed
        split(paths[:1], Path(tmp) / "report", formats, time.perf_counter)
        clocks = ((time.process_time, "CPU"), (time.perf_counter, "wall"))
        runs: dict[str, list[dict[str, float]]] = {name: [] for _, name in clocks}
        for _ in range(max(1, args.repeat)):
            for clock, name in clocks:
                runs[name].append(split(paths, Path(tmp) / "report", formats, clock))
        for _, name in clocks:
            best = {stage: min(r[stage] for r in runs[name]) for stage in runs[name][0]}
            parts = best["load"] + best["analysis"] + best["figures"]
            best["writing"] = max(0.0, best["report"] - parts)  # the rest, of the best runs
            load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
            print(f"load average (1, 5, 15 min): {load} on {os.cpu_count()} CPUs")
            print(f"report of {len(paths)} sessions, one worker, figures as {','.join(formats)}, "
                  f"{name} time:")  # fmt: skip
            for stage in ("load", "analysis", "figures", "writing"):
                share = 100 * best[stage] / best["report"]
                print(f"  {stage:9s} {best[stage]:7.2f} s  ({share:4.1f} %)")
            print(f"  {'report':9s} {best['report']:7.2f} s  (the whole report_cohort(workers=1))")
            ratio = best["report"] / (best["load"] + best["analysis"])
            print(f"report / (load + analysis) = {ratio:.2f}x in {name} time (target <= 2x)")
            print(f"  {'user':9s} {best['user']:7.2f} s  (read_session + analyze_session, the "
                  "report's options)")  # fmt: skip
            ratio = best["report"] / best["user"]
            print(f"report / (read_session + analyze_session) = {ratio:.2f}x in {name} time "
                  "(issue 23: <= 1.5x)")  # fmt: skip
            print(f"  {'redraw':9s} {best['redraw']:7.2f} s  (report --from-results of it)")
            ratio = best["redraw"] / best["report"]
            print(f"redraw / report = {ratio:.2f} in {name} time (issue 23: < 1/3)")


if __name__ == "__main__":
    main()
