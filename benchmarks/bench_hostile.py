"""Hostile files of at most 10 MB: each answered (read or refused) in < 5 s and < 500 MB?

Run: ``python benchmarks/bench_hostile.py [--only NAME ...]``

Builds the files of ``tests/_hostile.py`` (decompression bombs in zstd and lz4, an honest
1 GiB chunk of zeros, a dense chunk of 1.5 M messages, 12 M records of random sizes, floods of
tiny chunks and records, unchunked messages) and a session whose CRC-protected Statistics claim
2**40 pose messages, then runs ``read_session``, ``validate_file`` and ``describe_file`` on each
in a fresh subprocess, and prints the outcome, the wall and CPU time of the call (on a shared
machine the CPU time is the one to compare) and the peak resident memory of the subprocess
(``VmHWM``, imports included).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TIME_LIMIT_S = 5.0
MEMORY_LIMIT_MB = 500.0

CHILD = r"""
import json, resource, sys, time
from fulcrum_analysis.errors import FulcrumAnalysisError
from fulcrum_analysis.io import describe_file, read_session, validate_file
op = {"read_session": read_session, "validate_file": validate_file,
      "describe_file": describe_file}[sys.argv[1]]
t0, c0 = time.perf_counter(), time.process_time()
try:
    res = op(sys.argv[2])
    out = "read" if not hasattr(res, "ok") else ("ok" if res.ok else "invalid: " + res.problems[0])
except FulcrumAnalysisError as err:
    out = "refused: " + err.message
dt, cpu = time.perf_counter() - t0, time.process_time() - c0
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec from the parent
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")]
rusage = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
rss = int(hwm[0].split()[1]) / 1024 if hwm else rusage / 1024
print(json.dumps({"outcome": out, "seconds": dt, "cpu_s": cpu, "peak_mb": rss}))
"""


def forged_statistics_file() -> bytes:
    from fulcrum_analysis.io import write_session
    from tests import _hostile

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_loader import build_session

    with tempfile.TemporaryDirectory() as tmp:
        good = Path(tmp) / "good.mcap"
        write_session(build_session(20_000), good)
        return _hostile.forged_statistics(good.read_bytes(), 2**40)


def main() -> None:
    from tests import _hostile

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", help="names of the files to try (default: all)")
    args = parser.parse_args()
    builders = {name: b for name, (b, _) in _hostile.BOMBS.items()}
    builders["forged-count"] = forged_statistics_file
    what = {name: w for name, (_, w) in _hostile.BOMBS.items()}
    what["forged-count"] = "Statistics claiming 2**40 pose messages (CRC recomputed)"
    worst_t, worst_wall, worst_m, failures = 0.0, 0.0, 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for name, build in builders.items():
            if args.only and name not in args.only:
                continue
            path = Path(tmp) / f"{name}.mcap"
            path.write_bytes(build())
            size_mb = path.stat().st_size / 1e6
            print(f"{name}: {what[name]}, {size_mb:.2f} MB")
            for op in ("read_session", "validate_file", "describe_file"):
                proc = subprocess.run(
                    [sys.executable, "-c", CHILD, op, str(path)],
                    capture_output=True, text=True, cwd=ROOT, check=False,
                )  # fmt: skip
                if proc.returncode:
                    failures += 1
                    tail = proc.stderr.strip().splitlines()[-1:] or ["?"]
                    print(f"  {op:14s} CRASHED: {tail[0]}")
                    continue
                r = json.loads(proc.stdout)
                # CPU time: on a quiet machine it is the wall time, on a shared one it is what
                # the file cost (the load average is printed at the end)
                over = r["cpu_s"] > TIME_LIMIT_S or r["peak_mb"] > MEMORY_LIMIT_MB
                failures += over
                worst_t, worst_m = max(worst_t, r["cpu_s"]), max(worst_m, r["peak_mb"])
                worst_wall = max(worst_wall, r["seconds"])
                print(
                    f"  {op:14s} {r['seconds']:6.2f} s ({r['cpu_s']:5.2f} s CPU) "
                    f"{r['peak_mb']:5.0f} MB  {'OVER  ' if over else ''}{r['outcome'][:100]}"
                )
            path.unlink()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"worst: {worst_t:.2f} s CPU (limit {TIME_LIMIT_S:g} s; {worst_wall:.2f} s wall at a load "
        f"average of {load:.1f} on {os.cpu_count()} cores), {worst_m:.0f} MB peak RSS "
        f"(limit {MEMORY_LIMIT_MB:g} MB); {failures} over a limit or crashed"
    )


if __name__ == "__main__":
    main()
