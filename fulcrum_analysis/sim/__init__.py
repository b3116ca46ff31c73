"""sim layer (docs/design/layers.md): the plant, synthetic patients and cohorts, the control study.

* :mod:`~fulcrum_analysis.sim.tissue`: a rigid probe held by compliant supports (the plant);
* :mod:`~fulcrum_analysis.sim.anatomy`: the prostate, its biopsy sites, the needle guide;
* :mod:`~fulcrum_analysis.sim.procedure`: one synthetic biopsy procedure as a Session;
* :mod:`~fulcrum_analysis.sim.cohort`: seeded patients and cohorts written as MCAP files;
* :mod:`~fulcrum_analysis.sim.lab` and :mod:`~fulcrum_analysis.sim.control`: the lab apparatus
  and the closed-loop control study (paper §3).
"""

from fulcrum_analysis.sim.anatomy import NeedleGuide, ProbeConfiguration, Prostate, aim_probe
from fulcrum_analysis.sim.cohort import (
    draw_patient,
    patient_file_name,
    regenerate_session,
    simulate_cohort,
    simulate_patient,
)
from fulcrum_analysis.sim.procedure import ProcedureParams, SimulatedProcedure, simulate_procedure
from fulcrum_analysis.sim.tissue import DriftingRest, Equilibrium, Support, TissueModel

__all__ = [
    "DriftingRest",
    "Equilibrium",
    "NeedleGuide",
    "ProbeConfiguration",
    "ProcedureParams",
    "Prostate",
    "SimulatedProcedure",
    "Support",
    "TissueModel",
    "aim_probe",
    "draw_patient",
    "patient_file_name",
    "regenerate_session",
    "simulate_cohort",
    "simulate_patient",
    "simulate_procedure",
]
