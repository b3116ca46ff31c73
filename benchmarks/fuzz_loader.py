"""Fuzz the session loader for a while: only FulcrumAnalysisError may escape, no input over 2 s.

Run: ``python benchmarks/fuzz_loader.py --seconds 600 [--seed 1]``

Mutates five valid sessions (tests/_fuzz.py: bit flips, insertions, deletions, truncations,
forged length fields, duplicated ranges, splices) and reads each mutant with ``read_session``
(every 8th also salvaged, every 32nd also through ``validate_file`` and ``describe_file``),
with warnings as errors. Prints the inputs tried, the outcomes by exception type, the slowest
input and the peak memory (the process's peak RSS; ``--tracemalloc`` adds the traced peak).
An input that raises anything else is saved in the working directory as
``fuzz-crash-<seed>.mcap`` and the command exits 1.

``--formats N`` fuzzes instead the other loaders (tests/_fuzz_formats.py: a ROS 1 bag, a
rosbag2 sqlite3 folder's metadata.yaml and db file, the bundled URDF, a CSV of poses; byte
flips, truncations, deletions, duplicated spans), N mutants each, and prints the counts by
outcome per format: ``loaded``, the FulcrumAnalysisError subclass of a one-line refusal, or
``crash`` (anything else, listed; the command then exits 1).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SLOW_LIMIT_S = 2.0


def _peak_rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    from tests._fuzz import fuzz

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="how long to fuzz (s)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the mutations")
    parser.add_argument("--inputs", type=int, default=None, help="stop after this many inputs")
    parser.add_argument(
        "--tracemalloc", action="store_true", help="also trace allocations (about 10x slower)"
    )
    parser.add_argument(
        "--formats", type=int, default=None, metavar="N",
        help="fuzz the ROS 1, rosbag2, URDF and CSV loaders instead, N mutants each",
    )  # fmt: skip
    args = parser.parse_args()
    warnings.simplefilter("error")  # a numpy RuntimeWarning is an escape too
    if args.formats is not None:
        sys.exit(_fuzz_formats(args.formats, args.seed))
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        try:
            stats = fuzz(
                Path(tmp), seed=args.seed, inputs=args.inputs, seconds=args.seconds,
                traced=args.tracemalloc,
            )  # fmt: skip
        except Exception as err:
            print(f"ESCAPED: {type(err).__name__}: {err}")
            escaped = Path(tmp) / "escaped.mcap"
            if escaped.exists():
                out = Path(f"fuzz-crash-{args.seed}.mcap")
                out.write_bytes(escaped.read_bytes())
                print(f"the input is saved as {out}")
            sys.exit(1)
    elapsed = time.perf_counter() - start
    print(f"inputs tried: {stats.inputs:,} in {elapsed:.1f} s (seed {args.seed})")
    print("outcomes:")
    for name, n in stats.outcomes.most_common():
        print(f"  {name:20s} {n:8,}")
    slow = "  OVER 2 s" if stats.slowest_s > SLOW_LIMIT_S else ""
    print(f"slowest input: {stats.slowest_s:.3f} s ({stats.slowest}){slow}")
    traced = f"{stats.peak_bytes / 1e6:.1f} MB traced (tracemalloc), " if args.tracemalloc else ""
    print(f"peak memory: {traced}{_peak_rss_mb():.0f} MB peak RSS of the process")
    if stats.slowest_s > SLOW_LIMIT_S:
        sys.exit(1)


def _fuzz_formats(n: int, seed: int) -> int:
    from tests._fuzz_formats import FORMATS, fuzz_format

    crashed = 0
    for fmt in FORMATS:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            stats = fuzz_format(fmt, Path(tmp), seed=seed, inputs=n)
            elapsed = time.perf_counter() - start
        counts = ", ".join(f"{name} {k:,}" for name, k in stats.outcomes.most_common())
        print(f"{fmt:8s} {stats.inputs:,} mutants in {elapsed:.1f} s: {counts}")
        for line in stats.crashes:
            print(f"  CRASH {line}")
        crashed += len(stats.crashes)
    return 1 if crashed else 0


if __name__ == "__main__":
    main()
