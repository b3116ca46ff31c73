"""Regenerate ``tests/regression/default_cohort.json`` ON PURPOSE, after a deliberate change of
the simulator (or of the fixed-fulcrum analysis) that moves the default cohort's numbers.

Run from the repository's root::

    python tests/regression/update_default_cohort.py

then review ``git diff tests/regression/default_cohort.json`` and commit it with the change that
caused it (and bump ``fulcrum_analysis.sim.procedure.SIM_VERSION`` if the same parameters now give
other sessions).
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUTPUT = HERE / "default_cohort.json"
PATIENTS = 9
SEED = 0


def build() -> dict:
    sys.path.insert(0, str(HERE.parents[1]))  # run as a script: the repository, for tests/
    from fulcrum_analysis.io import read_session
    from fulcrum_analysis.sim.cohort import simulate_cohort
    from fulcrum_analysis.sim.procedure import SIM_VERSION
    from tests.regression._summary import cohort_summary, session_summary

    with tempfile.TemporaryDirectory() as tmp:
        with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
            paths = simulate_cohort(tmp, PATIENTS, SEED, executor=pool)
        patients = [session_summary(read_session(p, truth=True)) for p in paths]
    return {
        "what": "fixed-fulcrum analysis of the seeded default synthetic cohort",
        "command": "python tests/regression/update_default_cohort.py",
        "seed": SEED,
        "n_patients": PATIENTS,
        "sim_version": SIM_VERSION,
        "cohort": cohort_summary(patients),
        "patients": patients,
    }


def main() -> int:
    doc = build()
    fd, tmp = tempfile.mkstemp(prefix=".default_cohort.", suffix=".json", dir=HERE)
    with os.fdopen(fd, "w") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    os.replace(tmp, OUTPUT)
    c = doc["cohort"]
    sys.stdout.write(
        f"wrote {OUTPUT}: cohort mean |eps| {c['mean_error_mm']:.2f} mm, patient means "
        f"{c['patient_mean_error_min_mm']:.2f}-{c['patient_mean_error_max_mm']:.2f} mm, "
        f"{c['n_true_fulcrum_span_over_20mm']} of {c['n_patients']} with a fulcrum span > 20 mm\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
