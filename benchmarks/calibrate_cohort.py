"""How the synthetic cohort compares with the paper over seeds: the calibration, as a command.

Run: ``python benchmarks/calibrate_cohort.py --seeds 1-30 [--patients 9] [--workers 2]``

Simulates the cohort of each seed (in memory, nothing written), analyses every patient as
``fulcrum-analysis report`` does (:func:`fulcrum_analysis.analysis.analyze_session`, every fulcrum
definition) and prints, per seed, the cohort mean |eps| at the biopsy sites under each
definition with its 95 % interval over patients (:func:`fulcrum_analysis.cohort_interval`);
then the distribution of the cohort mean over the seeds (median, quartiles, range), and how
often a seed's interval covers the mean over all seeds' cores (the interval's coverage on the
simulator itself).

The drift amplitudes of ``fulcrum_analysis.sim.cohort`` were scaled so that over seeds 1-30
the ``all`` cohort mean is centred on the paper's 7.5 mm; seed 0 (the default cohort) was not
tuned by itself. Agreement with the paper on synthetic data is a consistency check, not
evidence. Takes about 10 s per seed per worker on an idle machine.

Measured here (``--seeds 1-30``, 9 patients each): cohort mean under ``all`` median 7.47 mm
(quartiles 6.35-8.37, range 4.29-10.89; mean over every seed's cores 7.46 mm); ``survey`` median
13.95 mm (range 7.62-21.03); ``holds`` 7.40; ``sites`` 7.49; ``cross`` 7.81 mm. A seed's 95 %
interval covered the all-seed mean in 26 of 30 seeds for ``all`` and ``cross``, 24 of 30 for
the others (measured with the BCa interval, the default until issue 21; not re-measured with the
studentized one).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis import cohort_interval
from fulcrum_analysis.analysis import FULCRUM_DEFINITIONS, analyze_session
from fulcrum_analysis.sim.cohort import simulate_patient

PAPER_MM = 7.5


def parse_seeds(text: str) -> list[int]:
    """``"A-B"`` (inclusive) or ``"N"``."""
    lo, _, hi = text.partition("-")
    a, b = int(lo), int(hi or lo)
    if a < 0 or b < a:
        raise argparse.ArgumentTypeError(f"expected A-B with 0 <= A <= B, got {text!r}")
    return list(range(a, b + 1))


def patient_errors(args: tuple[int, int]) -> dict[str, list[float]]:
    """|eps| at each core of one patient under every definition that it could compute."""
    index, seed = args
    res = analyze_session(simulate_patient(index, seed))
    return {
        name: [s.error_norm_mm for s in d.sites]
        for name, d in res.definitions.items()
        if d.computed
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("1-30"))
    parser.add_argument("--patients", type=int, default=9)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    start = time.perf_counter()
    jobs = [(i, s) for s in args.seeds for i in range(args.patients)]
    with cf.ProcessPoolExecutor(max_workers=args.workers) as pool:
        out = list(pool.map(patient_errors, jobs, chunksize=1))
    by_seed = {
        s: out[k * args.patients : (k + 1) * args.patients] for k, s in enumerate(args.seeds)
    }
    print(f"cohort mean |eps| at the biopsy sites (mm), {args.patients} patients per seed, "
          "95 % interval over patients (fulcrum_analysis.cohort_interval's default)")  # fmt: skip
    print("seed  " + "  ".join(f"{n:>22}" for n in FULCRUM_DEFINITIONS))
    means: dict[str, list[float]] = {n: [] for n in FULCRUM_DEFINITIONS}
    cis: dict[str, list[tuple[float, float]]] = {n: [] for n in FULCRUM_DEFINITIONS}
    for s, patients in by_seed.items():
        cells = []
        for name in FULCRUM_DEFINITIONS:
            data = [np.asarray(p.get(name, []), dtype=np.float64) for p in patients]
            if not any(d.size for d in data):
                cells.append(f"{'not computed':>22}")
                continue
            ci = cohort_interval(data)
            means[name].append(ci.estimate)
            cis[name].append((np.nan if ci.low is None else ci.low,
                              np.nan if ci.high is None else ci.high))  # fmt: skip
            cells.append(f"{ci.estimate:6.2f} ({ci.format_interval()})".rjust(22))
        print(f"{s:>4}  " + "  ".join(cells))
    print()
    print(f"over {len(args.seeds)} seeds ({args.seeds[0]}-{args.seeds[-1]}); paper: {PAPER_MM} mm")
    print(f"{'definition':>10}  {'median':>7}  {'quartiles':>13}  {'range':>13}  "
          f"{'interval covers the all-seed mean':>34}")  # fmt: skip
    for name in FULCRUM_DEFINITIONS:
        m = np.asarray(means[name])
        if m.size == 0:
            continue
        pooled = np.concatenate(
            [np.asarray(p.get(name, [])) for ps in by_seed.values() for p in ps]
        ).mean()
        lo_hi = np.asarray(cis[name])
        covered = int(np.sum((lo_hi[:, 0] <= pooled) & (pooled <= lo_hi[:, 1])))
        q1, med, q3 = np.percentile(m, [25, 50, 75])
        print(f"{name:>10}  {med:7.2f}  {q1:6.2f}-{q3:6.2f}  {m.min():6.2f}-{m.max():6.2f}  "
              f"{covered:>3} of {m.size} (all-seed mean {pooled:.2f} mm)")  # fmt: skip
    print(f"\n{len(jobs)} patients in {time.perf_counter() - start:.0f} s, {args.workers} workers")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
