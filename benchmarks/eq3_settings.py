"""How much Table 1's Eq. 3 column depends on the estimator's settings and the seed.

Run: ``python benchmarks/eq3_settings.py [--seeds 0-9] [--calibrated]``

The constant-J column of Table 1 is tuned to the paper by construction (the lab plant's
stiffnesses were chosen so that the lever model falls short as in the paper's Table 1); the
Eq. 3 column (``eq3``) is not: its gain lambda (0.05) and window (20) were set once and never
fitted to the paper's 0.81 mm. This prints the mean step error of ``eq3`` (the mean over the
cross's 8 steps of ``|10 mm - displacement norm|``) for lambda in 0.02-0.5, under both set-point
laws (``rate``, the default, and ``step``), for the calibrated plant (``--calibrated``: the
single run of ``simulate control``) or for each seed's drawn plant (as ``--seeds``). Every
gain of one seed runs in lockstep on the same noise, as the estimators of one study do; the
default gain under ``rate`` is exactly the ``eq3`` column of ``simulate control``. About 20-60 s
per seed and law on an idle machine.

Measured here: the calibrated plant (seed 0): lambda 0.02 / 0.05 / 0.1 / 0.2 / 0.5 give 0.69 /
0.66 / 0.58 / 0.51 / 0.46 mm under ``rate``, 0.27 / 0.32 / 0.43 / 0.55 / 0.47 mm under ``step``;
seed 0's drawn plant 0.71 / 0.68 / 0.58 / 0.51 / 0.47 mm, and 0.37 mm under ``step`` at 0.05.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis.core.jacobian import SmoothedLeastSquares, lever_jacobian, structured
from fulcrum_analysis.sim.control import _timeline, plant_rng, run_crosses
from fulcrum_analysis.sim.lab import LabApparatus, draw_tissue

GAINS = (0.02, 0.05, 0.1, 0.2, 0.5)


def eq3_errors(seed: int, apparatus: LabApparatus, law: str) -> dict[float, float]:
    """Mean step error of eq3 per gain, with run_control_study's draws for ``seed``."""
    rng = np.random.default_rng(seed)  # the same draws, in the same order, as run_control_study
    fulcrum = apparatus.measure_fulcrum(rng)
    n, _ = _timeline(apparatus, 2.0, 4.0)
    noise_w = rng.normal(0.0, apparatus.wrist_noise_mm, (n, 3))
    noise_t = rng.normal(0.0, apparatus.tip_noise_mm, (n, 3))
    apparatus.calibrate_fulcrum(rng)
    lever = lever_jacobian(fulcrum, apparatus.wrist0_mm, apparatus.probe_length_mm)
    initial = structured(lever, "diagonal")
    estimators = []
    for g in GAINS:
        est = SmoothedLeastSquares(initial, gain=g)
        est.name = f"eq3-gain-{g:g}"
        estimators.append(est)
    runs = run_crosses(
        apparatus, estimators, wrist_noise_mm=noise_w, tip_noise_mm=noise_t,
        step_s=4.0, hold_s=2.0, ramp_s=1.5, law=law,  # type: ignore[arg-type]
    )  # fmt: skip
    return {
        g: float(np.mean([s.error_mm for s in r.steps])) for g, r in zip(GAINS, runs, strict=True)
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="A-B or N (drawn plants)")
    parser.add_argument("--calibrated", action="store_true", help="seed 0, calibrated plant")
    args = parser.parse_args()
    lo, _, hi = args.seeds.partition("-")
    seeds = [0] if args.calibrated else list(range(int(lo), int(hi or lo) + 1))
    print("seed  law   " + "  ".join(f"lambda {g:<5g}" for g in GAINS))
    for seed in seeds:
        for law in ("rate", "step"):
            app = (
                LabApparatus()
                if args.calibrated
                else LabApparatus(tissue=draw_tissue(plant_rng(seed)))
            )
            errs = eq3_errors(seed, app, law)
            print(
                f"{seed:<5} {law:<5} " + "  ".join(f"{errs[g]:.3f} mm     " for g in GAINS),
                flush=True,
            )


if __name__ == "__main__":
    main()
