"""Precision, recall and edge error of the hold detector on planted holds at 0.05-0.5 mm noise.

    python benchmarks/holds_noise.py [--seeds 3]

Each session is the simulator's procedure with 4 cores and a 30-60 s survey (pauses with tremor,
holds without), at the wrist and tip noise of each level; precision and recall are per sample
against the planted locked mode, the edge error the worst |detected - planted| start or end, s.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from fulcrum_analysis.core.holds import detect_holds
from fulcrum_analysis.sim.cohort import draw_patient
from fulcrum_analysis.sim.procedure import ProcedureParams, simulate_procedure


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    print("noise_mm  precision  recall  max_edge_s  window_s  min_resolvable_s")
    for noise in (0.05, 0.1, 0.2, 0.5):
        prec, rec, edge, win, res = [], [], [], [], []
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)
            base = ProcedureParams(wrist_noise_mm=noise, tip_noise_mm=noise, survey_s=(30, 60))
            setup = draw_patient(rng, procedure=base)
            gland = setup.prostate
            gland = replace(gland, sites_mm={k: gland.sites_mm[k] for k in gland.labels[:4]})
            sim = simulate_procedure(setup.model, gland, setup.guide, setup.procedure, rng)
            t = sim.session.t_s
            locked = np.zeros(t.size, dtype=bool)
            for lo, hi in sim.hold_s:
                locked |= (t >= lo) & (t <= hi)
            h = detect_holds(t, sim.session.wrist_mm)
            hit = np.count_nonzero(h.mask & locked)
            prec.append(hit / max(h.mask.sum(), 1))
            rec.append(hit / locked.sum())
            k = h.containing(sim.hold_s.mean(axis=1))
            edge.append(np.abs(h.intervals_s[k] - sim.hold_s).max() if (k >= 0).all() else np.inf)
            win.append(h.window_s)
            res.append(h.min_resolvable_s)
        print(
            f"{noise:8.2f}  {min(prec):9.3f}  {min(rec):6.3f}  {max(edge):10.2f}  "
            f"{np.mean(win):8.2f}  {np.mean(res):16.2f}"
        )


if __name__ == "__main__":
    main()
