"""How the cost of one session grows with its length: 10 k, 100 k, 1 M and 4 M samples.

Run: ``python benchmarks/bench_scaling.py [--sizes 10000,100000,1000000,4000000]``

For each size, a synthetic session at 500 Hz (``bench_loader.build_session``: a probe pivoting
about a point, 12 biopsy events) is written with our writer (zstd), then timed, stage by stage:

* load: ``read_session`` of the file;
* fit: ``fit_fulcrum`` of every sample (the paper's closed form);
* moving: ``track_fulcrum`` with a 10 s trailing window at every sample;
* cross-val: ``leave_one_out_fulcrum``, A refitted without the samples within 1 s of each core;
* report: the report's whole work on the session, ``result_from_session`` (every fulcrum
  definition, the tracker, the sites) and its three figures (PNG).

Each stage prints its CPU time per sample (ns; constant down a column when the cost is linear;
CPU time of this process, as every stage runs in one thread: the machines are shared) and
its peak memory (tracemalloc, in a second run of the stage: tracing slows every allocation)
against the session's arrays (stamps, W, u, tip: 80 bytes a sample; target < 3x). The last
column is the growth exponent of the report's time between the size and the one before it
(1.0 = linear). The machine's load average is printed: on a shared machine compare the columns
of one run.

Some of a stage's peak does not grow with the session (the report's figures: matplotlib's pixel
buffers, ~8 MB whatever the length; a block of the tracker's windows): a second table splits
the peak into a fixed cost, the peak of a minimal session measured in the same run
(:data:`MINIMAL` samples, just over the tracker's window), and the growing part,
``(peak - fixed) / arrays``, which is what must stay under 3x as sessions grow.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loader import build_session

from fulcrum_analysis.core.crossval import leave_one_out_fulcrum
from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.core.moving import track_fulcrum
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.report.cohort_figures import render_patient_figures
from fulcrum_analysis.report.patient import PatientOptions, result_from_session

STAGES = ("load", "fit", "moving", "cross-val", "report")
#: The trailing window of the tracker, s (the 10 k session lasts 20 s at 500 Hz).
WINDOW_S = 10.0
OPTIONS = PatientOptions(window_s=WINDOW_S)
#: Samples of the minimal session whose peaks are the fixed costs (12 s at 500 Hz).
MINIMAL = 6_000


def measure(fn: Callable[[], Any]) -> tuple[float, int]:
    """CPU time of this process (s) of ``fn()``, then the peak traced memory (bytes) of another.

    Two runs: tracemalloc charges every allocation, so timing the traced run would bill
    code that works in blocks for its many small arrays rather than for its work.
    """
    t0 = time.process_time()
    fn()
    elapsed = time.process_time() - t0
    tracemalloc.start()
    try:
        fn()
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return elapsed, peak


def one_size(n: int, tmp: Path) -> dict[str, tuple[float, int]]:
    path = tmp / f"s{n}.mcap"
    write_session(build_session(n), path, compression="zstd")
    out: dict[str, tuple[float, int]] = {}
    box: dict[str, Any] = {}
    out["load"] = measure(lambda: box.setdefault("s", read_session(path)))
    s = box["s"]
    t = s.t_s
    out["fit"] = measure(lambda: fit_fulcrum(s.wrist_mm, s.axis))
    out["moving"] = measure(lambda: track_fulcrum(t, s.wrist_mm, s.axis, window_s=WINDOW_S))
    out["cross-val"] = measure(
        lambda: leave_one_out_fulcrum(t, s.wrist_mm, s.axis, s.event_t_s, exclude_s=1.0)
    )

    def report() -> None:
        render_patient_figures(result_from_session(s, OPTIONS, file_name=path.name))

    out["report"] = measure(report)
    path.unlink()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10000,100000,1000000,4000000")
    args = parser.parse_args()
    sizes = [int(x) for x in args.sizes.split(",")]
    print(f"load average (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs")  # fmt: skip
    head = "".join(f"{s:>24s}" for s in STAGES)
    print(f"{'samples':>10s}{head}   growth of report")
    print(f"{'':>10s}" + "".join(f"{'ns/sample  peak/arrays':>24s}" for _ in STAGES))
    before: tuple[int, float] | None = None
    rows: dict[int, dict[str, tuple[float, int]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        minimal = one_size(MINIMAL, Path(tmp))
        for n in sizes:
            row = rows[n] = one_size(n, Path(tmp))
            arrays = 80 * n  # stamp_ns int64, wrist, axis, tip float64 (n, 3)
            cells = "".join(
                f"{1e9 * row[s][0] / n:13.0f}  {row[s][1] / arrays:8.2f}x" for s in STAGES
            )
            growth = ""
            if before is not None:
                growth = f"{math.log(row['report'][0] / before[1]) / math.log(n / before[0]):.2f}"
            print(f"{n:>10,d}{cells}   {growth}", flush=True)
            before = (n, row["report"][0])
    print(
        f"\npeak memory = fixed + growing: fixed = the peak of a minimal session ({MINIMAL:,} "
        f"samples, {MINIMAL / 500:g} s) in this run, MB; growing = (peak - fixed) / arrays"
    )
    print(f"{'samples':>10s}" + "".join(f"{s:>24s}" for s in STAGES))
    print(f"{'':>10s}" + "".join(f"{'fixed MB    growing':>24s}" for _ in STAGES))
    for n, row in rows.items():
        cells = "".join(
            f"{minimal[s][1] / 1e6:13.2f}  {(row[s][1] - minimal[s][1]) / (80 * n):8.2f}x"
            for s in STAGES
        )
        print(f"{n:>10,d}{cells}")


if __name__ == "__main__":
    main()
