"""How often each cohort interval method covers the planted mean: the table behind the default.

Run: ``python benchmarks/interval_coverage.py [--cohorts 1000] [--seed 0]``

Plants cohorts whose patients' mean |eps| is drawn from a shape with mean 7 mm (normal with sd
1.75 mm; Gamma with coefficient of variation 0.5; Gamma with CV 1, the heavier skew), 8-22 cores
per patient (the number drawn per patient, so counts are unequal) each ``mean * Gamma(4, 1/4)``
(CV 0.5 about the patient's mean), and asks :func:`fulcrum_analysis.cohort_interval` for the 95 %
interval of every method in :data:`~fulcrum_analysis.core.interval.INTERVAL_METHODS` (resampled
ones with 9999 resamples, seed 0 as the report). Prints, per shape and number of patients, the
share of cohorts whose interval covers 7 mm (Monte Carlo sd ``sqrt(0.95 * 0.05 / cohorts)``,
0.7 points at 1000 cohorts) and the median width.

Measured here (``--cohorts 1000``, seed 0; 21 minutes on a loaded machine, a few on an idle one):
coverage, and in brackets the median width.

============  ========  ===============  ===============  ===============
shape         patients  t                studentized      BCa
============  ========  ===============  ===============  ===============
normal        9         95.7 % (2.86)    95.2 % (3.17)    88.5 % (2.32)
normal        20        94.8 % (1.84)    94.8 % (1.91)    92.7 % (1.69)
normal        30        94.5 % (1.51)    94.6 % (1.53)    92.2 % (1.42)
Gamma CV 0.5  9         92.8 % (5.09)    94.3 % (5.85)    87.7 % (4.17)
Gamma CV 0.5  20        93.6 % (3.37)    94.4 % (3.57)    91.8 % (3.12)
Gamma CV 0.5  30        94.4 % (2.71)    94.6 % (2.81)    93.1 % (2.57)
Gamma CV 1    9         88.6 % (9.31)    93.8 % (12.01)   85.5 % (7.77)
Gamma CV 1    20        92.3 % (6.32)    94.8 % (7.16)    90.8 % (5.99)
Gamma CV 1    30        92.3 % (5.14)    94.5 % (5.66)    92.2 % (4.99)
============  ========  ===============  ===============  ===============

The studentized bootstrap is within 1.2 points of 95 % in every cell (the Monte Carlo sd is
0.7): it is the default. The t interval is as good with normal patient means but too narrow
under skew (88.6 % at 9 patients with CV 1); BCa is too narrow everywhere, most with few patients.
The default synthetic cohort's patient means have a CV of about 0.5 (2.8-13.5 mm, mean 6.7).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis import cohort_interval
from fulcrum_analysis.core.interval import INTERVAL_METHODS

TRUE_MM = 7.0
SHAPES = ("normal", "Gamma CV 0.5", "Gamma CV 1")
PATIENTS = (9, 20, 30)


def patient_means(rng: np.random.Generator, shape: str, size: tuple[int, ...]) -> np.ndarray:
    """Patient means with mean :data:`TRUE_MM` in the given shape."""
    if shape == "normal":
        return rng.normal(TRUE_MM, 0.25 * TRUE_MM, size)
    cv = {"Gamma CV 0.5": 0.5, "Gamma CV 1": 1.0}[shape]
    k = 1.0 / cv**2
    return rng.gamma(k, TRUE_MM / k, size)


def planted_cohort(rng: np.random.Generator, shape: str, n: int) -> list[np.ndarray]:
    """One cohort of ``n`` patients, 8-22 cores each (see the module)."""
    means = patient_means(rng, shape, (n,))
    counts = rng.integers(8, 23, n)
    return [m * rng.gamma(4.0, 0.25, k) for m, k in zip(means, counts, strict=True)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cohorts", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    start = time.perf_counter()
    methods = list(INTERVAL_METHODS)
    sd = 100 * np.sqrt(0.95 * 0.05 / args.cohorts)
    print(f"coverage of the 95 % interval of the cohort mean over {args.cohorts} planted cohorts "
          f"(Monte Carlo sd {sd:.1f} points), median width in mm")  # fmt: skip
    print(f"{'shape':<14}{'patients':>9}" + "".join(f"{m:>22}" for m in methods))
    for shape in SHAPES:
        for n in PATIENTS:
            rng = np.random.default_rng([args.seed, SHAPES.index(shape), n])
            cohorts = [planted_cohort(rng, shape, n) for _ in range(args.cohorts)]
            cells = []
            for m in methods:
                cis = [cohort_interval(c, method=m) for c in cohorts]
                lo = np.array([ci.low for ci in cis])
                hi = np.array([ci.high for ci in cis])
                cover = 100 * np.mean((lo <= TRUE_MM) & (TRUE_MM <= hi))
                cells.append(f"{cover:6.1f} % ({np.median(hi - lo):5.2f} mm)".rjust(22))
            print(f"{shape:<14}{n:>9}" + "".join(cells), flush=True)
    print(f"\n{time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
