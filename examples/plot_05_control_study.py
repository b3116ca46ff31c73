"""
The control study
=================

The paper's §3 on a simulated lab apparatus: the robot moves the tip by +-10 mm steps along x and
then z (the cross), once per estimator of the local map ``dT = J dW``, and Table 1 is the
displacement each step achieved. A constant J from the lever model about the insertion point
falls short; the on-line estimators learn the plant's J (``fulcrum-analysis simulate control``).
"""

from fulcrum_analysis.report import control_figures
from fulcrum_analysis.sim.control import run_control_study

study = run_control_study(seed=0)
print(study.table().round(2))
print({name: round(err, 2) for name, err in study.mean_error_mm().items()})

# %%
# The tip's steps, asked and achieved, for each estimator (the paper's Fig. 11-12)
fig = control_figures.tip_steps_figure(study)

# %%
# Table 1 as a figure: the achieved displacement of every step
fig = control_figures.table1_figure(study)
