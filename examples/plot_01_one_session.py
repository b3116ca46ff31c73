"""
One session explored
====================

Simulate one synthetic patient, read the session file back, fit the fixed fulcrum A, and look at
the probe axes, the tip error at the biopsy sites and the moving fulcrum. A recording of your own
is read the same way: ``read_session("my-recording.mcap")``.
"""

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import read_session
from fulcrum_analysis.report import figures
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
(path,) = simulate_cohort(
    workdir,
    n_patients=1,
    seed=0,
    procedure=ProcedureParams(rate_hz=20.0, pace=0.3),
    executor=ThreadPoolExecutor(1),  # any concurrent.futures.Executor
)
session = read_session(path, truth=True)
print(f"{session.patient_id}: {session.n_samples} samples over {session.duration_s:.0f} s")

# %%
# The least-squares fulcrum and the tip error of the lever model about it
analysis = analyze_session(session, window_s=60.0)
fit = analysis.fit
print("A =", np.round(fit.fulcrum_mm, 2), "mm, sd", np.round(fit.sd_mm, 2), "mm")
print(f"mean |eps| at the sites: {analysis.mean_error_norm_mm:.2f} mm")
sites = analysis.sites_frame()
fig = figures.probe_axes_figure(
    session.wrist_mm,
    session.axis,
    session.probe_length_mm,
    fit.fulcrum_mm,
    true_fulcrum_mm=session.truth["fulcrum"].values,
    max_lines=120,
)

# %%
# The error at every biopsy site (the paper's Fig. 7)
fig = figures.site_errors_figure(sites)

# %%
# The fulcrum tracked over a 60 s window, against the simulator's truth
moving = analysis.moving
ok = moving.valid
truth = session.truth["fulcrum"]
fig = figures.fulcrum_trajectory_figure(
    moving.t_mid_s[ok],
    moving.fulcrum_mm[ok],
    moving.sd_serial_mm[ok],
    fixed_fulcrum_mm=fit.fulcrum_mm,
    true_t_s=(truth.stamp_ns - session.start_ns) * 1e-9,
    true_fulcrum_mm=truth.values,
    event_t_s=session.event_t_s,
    band_label="±2 sd (serially correlated residuals)",
)
