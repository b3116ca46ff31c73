"""Synthetic procedures: motion, sensing, events, truth, and the ideal-lever physics check."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.sim.cohort import simulate_patient_procedure
from fulcrum_analysis.sim.procedure import ProcedureParams, SimulatedProcedure, minimum_jerk
from fulcrum_analysis.sites import SYSTEMATIC_SITES

# a quick procedure: short holds and moves, a low rate (the physics is the same)
FAST = ProcedureParams(
    rate_hz=40.0,
    survey_s=(10.0, 15.0),
    survey_points=3,
    move_s=(1.5, 2.5),
    pause_s=(0.5, 1.0),
    via_points=(0, 1),
    hold_s=(4.0, 6.0),
    truth_every=1,
)
NOISE_MM = 0.05


def test_minimum_jerk_is_rest_to_rest() -> None:
    knots_t = np.array([0.0, 2.0, 3.0, 7.0])
    knots = np.array([[0.0, 0.0], [10.0, -4.0], [10.0, -4.0], [-5.0, 2.0]])
    t = np.linspace(0.0, 7.0, 70001)
    p = minimum_jerk(t, knots_t, knots)
    for tk, pk in zip(knots_t, knots, strict=True):
        np.testing.assert_allclose(p[np.argmin(np.abs(t - tk))], pk, atol=1e-12)
    v = np.gradient(p, t, axis=0)
    for tk in knots_t:
        assert np.abs(v[np.argmin(np.abs(t - tk))]).max() < 1e-6
    # between two knots the motion is monotone and peaks at 15/8 of the mean speed at mid-way
    seg = (t > 0) & (t < 2)
    assert (np.diff(p[seg, 0]) > 0).all()
    np.testing.assert_allclose(np.abs(v[seg, 0]).max(), 15 / 8 * 10.0 / 2.0, rtol=1e-6)
    hold = (t >= 2) & (t <= 3)
    np.testing.assert_allclose(p[hold], np.broadcast_to(knots[1], p[hold].shape))
    with pytest.raises(SimulationError, match="strictly increasing"):
        minimum_jerk(t, [0.0, 0.0], knots[:2])


def test_minimum_jerk_is_clipped_outside_its_knots() -> None:
    # the control study's ramp: 0 before a step, half way at mid-ramp, 1 once the ramp is over
    ramp = minimum_jerk([-1.0, 0.0, 0.5, 1.0, 2.0], (0.0, 1.0), ((0.0,), (1.0,)))[:, 0]
    np.testing.assert_array_equal(ramp, [0.0, 0.0, 0.5, 1.0, 1.0])


@pytest.fixture(scope="module")
def procedure() -> SimulatedProcedure:
    return simulate_patient_procedure(2, seed=5, procedure=FAST)


def test_cores_are_taken_in_order_during_locked_holds(procedure: SimulatedProcedure) -> None:
    s = procedure.session
    assert [e.site for e in s.events] == [*SYSTEMATIC_SITES, "T1", "T2", "T3"]
    ev_t = s.event_t_s
    holds = procedure.hold_s
    assert ((holds[:, 0] < ev_t) & (ev_t < holds[:, 1])).all()
    assert (np.diff(holds.ravel()) > 0).all()  # holds do not overlap
    # locked: the recorded wrist only carries the encoder noise during a hold
    residuals = []
    for start, end in holds:
        inside = (s.t_s > start) & (s.t_s < end)
        residuals.append(s.wrist_mm[inside] - s.wrist_mm[inside].mean(axis=0))
    res = np.concatenate(residuals)
    # about 2000 samples x 3 axes: the sample sd is within ~3 % of the truth (4 sigma)
    assert np.std(res) == pytest.approx(NOISE_MM, rel=0.05)
    # free mode: the wrist travels between cores
    assert np.ptp(s.wrist_mm[:, 0]) > 10.0


def test_sensing_noise_and_consistency(procedure: SimulatedProcedure) -> None:
    s = procedure.session
    true_tip = s.truth["tip"].values
    np.testing.assert_array_equal(s.truth["tip"].stamp_ns, s.stamp_ns)
    err = s.tip_mm - true_tip
    assert np.std(err) == pytest.approx(NOISE_MM, rel=0.03)
    assert abs(np.mean(err)) < 5 * NOISE_MM / np.sqrt(err.size)
    # the recorded axis is the unit vector from the recorded wrist to the recorded tip
    d = s.tip_mm - s.wrist_mm
    np.testing.assert_allclose(np.cross(d, s.axis), 0.0, atol=1e-10)
    assert (np.einsum("ij,ij->i", d, s.axis) > 0).all()
    np.testing.assert_allclose(s.probe_length_mm, 250.0, atol=8 * NOISE_MM)
    # the true fulcrum lies in the anal plane, on the line from the true wrist to the true tip
    params = json.loads(s.metadata["sim_params"])
    assert np.all(s.truth["fulcrum"].values[:, 1] == params["tissue"]["supports"][0]["y_mm"])


def test_metadata_holds_every_generating_parameter(procedure: SimulatedProcedure) -> None:
    meta = procedure.session.metadata
    assert meta["format_version"] == "1"
    assert meta["source"] == "synthetic"
    assert meta["patient_id"] == "SYN-S5-P03"
    assert meta["probe_length_m"] == "0.250000"
    assert meta["sample_rate_hz"] == "40"
    params = json.loads(meta["sim_params"])
    assert params["seed"] == 5 and params["patient_index"] == 2
    assert params["procedure"]["rate_hz"] == 40.0
    assert params["procedure_base"]["hold_s"] == [4.0, 6.0]
    assert len(params["tissue"]["supports"]) == 2
    assert set(params["prostate"]["sites_mm"]) == {*SYSTEMATIC_SITES, "T1", "T2", "T3"}
    assert all(isinstance(v, str) for v in meta.values())


def test_without_rectal_support_and_drift_the_tip_obeys_the_ideal_lever() -> None:
    sim = simulate_patient_procedure(0, seed=3, procedure=FAST, rectal_support=False, drift=False)
    s = sim.session
    truth = s.truth["fulcrum"].values
    np.testing.assert_allclose(truth, np.broadcast_to(truth[0], truth.shape), atol=1e-9)
    analysis = analyze_session(s)
    # A is the fixed pivot, to within its own noise-derived uncertainty
    delta = analysis.fit.fulcrum_mm - truth[0]
    sd = np.sqrt(np.diag(analysis.fit.cov_mm2))
    assert (np.abs(delta) < 5 * sd + 1e-6).all(), (delta, sd)
    # eps is encoder noise only: tip noise (0.05 mm) plus the wrist noise through the lever
    # (gain |1 - L/|A - W|| < 1), about 0.1 mm rms in norm; 0.35 mm is > 4 sigma
    norms = analysis.site_error_norms_mm
    assert norms.max() < 0.35
    assert np.sqrt(np.mean(analysis.errors.error_norm_mm**2)) < 0.12


def test_with_rectal_support_and_drift_the_lever_is_wrong() -> None:
    s = simulate_patient_procedure(0, seed=3, procedure=FAST).session
    analysis = analyze_session(s)
    assert analysis.mean_error_norm_mm > 1.0  # 10 x the noise level
    span = np.ptp(s.truth["fulcrum"].values, axis=0)
    assert np.linalg.norm(span) > 5.0


def test_procedure_parameters_are_checked() -> None:
    with pytest.raises(
        SimulationError, match=re.escape("ProcedureParams.rate_hz: expected a number > 0, got 0")
    ):
        ProcedureParams(rate_hz=0)
    with pytest.raises(
        SimulationError, match=re.escape("hold_s: expected 0 < low <= high s, got (5.0, 2.0)")
    ):
        ProcedureParams(hold_s=(5.0, 2.0))
    with pytest.raises(SimulationError, match=re.escape("truth_every: expected an integer >= 1")):
        ProcedureParams(truth_every=0)
    with pytest.raises(
        SimulationError,
        match=re.escape("ProcedureParams.tremor_mm: expected a number >= 0, got -1.0"),
    ):
        ProcedureParams(tremor_mm=-1.0)
    with pytest.raises(SimulationError, match="fire_fraction"):
        ProcedureParams(fire_fraction=(0.5, 1.5))
