"""
The replay: on-line estimators of J on a recording
==================================================

The question the paper leaves open for clinical data: would the on-line estimators of the local
map ``dT = J dW`` have predicted the tip's motion better than the fixed-fulcrum lever? The
replay runs each estimator causally over a session's W and T streams and scores its prediction of
``T(k + h) - T(k)`` from the wrist's motion, against the lever about the session's least-squares
fulcrum (``fulcrum-analysis replay FILE``).
"""

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import matplotlib.pyplot as plt

from fulcrum_analysis.io import read_session
from fulcrum_analysis.replay import replay_session
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
with ThreadPoolExecutor(1) as pool:  # any concurrent.futures.Executor
    (path,) = simulate_cohort(
        workdir, 1, seed=3, procedure=ProcedureParams(rate_hz=20.0, pace=0.3), executor=pool
    )
result = replay_session(read_session(path), horizon_s=0.3)
for score in result.scores:
    print(f"{score.label:40s} rms {score.rms_mm:.3f} mm, relative {score.relative:.2f}")

# %%
# Prediction error of each predictor over the 0.3 s horizon, relative to the tip's own motion
fig, ax = plt.subplots(figsize=(7, 3))
ax.barh([s.label for s in result.scores], [s.relative for s in result.scores])
ax.axvline(1.0, color="0.5", lw=0.8)  # 1: no better than predicting no motion
ax.set_xlabel("rms prediction error / rms tip motion")
ax.invert_yaxis()
fig.tight_layout()
