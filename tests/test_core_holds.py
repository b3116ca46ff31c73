"""Locked holds detected from the wrist's motion, against the simulator's truth of the mode."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis.core.holds import detect_holds
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.sim.cohort import draw_patient, simulate_patient
from fulcrum_analysis.sim.procedure import ProcedureParams, SimulatedProcedure, simulate_procedure


@pytest.mark.slow
@pytest.mark.parametrize("patient", [0, 4])
def test_holds_match_the_simulators_locked_mode(patient: int, tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    write_session(simulate_patient(patient, seed=3), path)
    session = read_session(path, truth=True)  # the truth goes through the file
    truth = session.truth["locked"]
    assert set(np.unique(truth.values)) == {0.0, 1.0}
    holds = detect_holds(session.t_s, session.wrist_mm)
    at = np.searchsorted(session.stamp_ns, truth.stamp_ns)
    locked, found = truth.values[:, 0] == 1.0, holds.mask[at]
    precision = (found & locked).sum() / found.sum()
    recall = (found & locked).sum() / locked.sum()
    assert precision > 0.95 and recall > 0.95, (precision, recall)
    assert holds.n == len(session.events)  # one hold per core, every core inside its own
    assert sorted(holds.containing(session.event_t_s)) == list(range(holds.n))
    assert holds.noise_mm == pytest.approx(0.05, rel=0.1)  # the simulator's encoder noise


def test_a_still_wrist_is_one_hold_and_a_moving_one_none() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(3000) / 100.0
    wrist = np.column_stack([np.where(t < 10, 0.0, 2.0 * (t - 10)), 0 * t, 0 * t])
    wrist = wrist + rng.normal(0.0, 0.05, wrist.shape)
    holds = detect_holds(t, wrist)
    assert holds.n == 1
    start, end = holds.intervals_s[0]
    # the move starts at full speed: the centred test sees it up to one window early
    assert start == 0.0 and 10.0 - holds.window_s < end <= 10.0
    assert holds.containing([5.0, 15.0]).tolist() == [0, -1]
    # no tremor anywhere: the still run is reported, but a pause cannot be told from a lock
    assert not holds.determined
    assert holds.reason == (
        "a pause cannot be told from a lock: the free wrist's 6-12 Hz power is 1.04 x its "
        "noise's, no tremor above the 0.05 mm noise"
    )


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(InvalidInputError) as err:
        detect_holds(np.arange(5.0), np.zeros((5, 3)), window_s=0.0)
    assert str(err.value) == (
        "detect_holds: expected window_s > 0 (or None), min_hold_s >= 0, got 0.0, 2.0"
    )
    with pytest.raises(InvalidInputError, match=r"^t_s has shape \(4,\), expected \(5,\)$"):
        detect_holds(np.arange(4.0), np.zeros((5, 3)))


def planted(noise_mm: float, seed: int) -> SimulatedProcedure:
    """A short planted session: the simulator's procedure with 3 cores and a 30-40 s survey."""
    rng = np.random.default_rng(seed)
    base = ProcedureParams(wrist_noise_mm=noise_mm, tip_noise_mm=noise_mm, survey_s=(30.0, 40.0))
    setup = draw_patient(rng, procedure=base)
    gland = setup.prostate
    gland = replace(gland, sites_mm={k: gland.sites_mm[k] for k in gland.labels[:3]})
    return simulate_procedure(setup.model, gland, setup.guide, setup.procedure, rng)


def hold_scores(sim: SimulatedProcedure) -> tuple[float, float, float]:
    """Sample precision, recall and the worst edge error (s) of the detected holds."""
    t = sim.session.t_s
    locked = np.zeros(t.size, dtype=bool)
    for lo, hi in sim.hold_s:
        locked |= (t >= lo) & (t <= hi)
    holds = detect_holds(t, sim.session.wrist_mm)
    found = holds.mask
    hit = int(np.count_nonzero(found & locked))
    edges = [np.inf]
    k = holds.containing(sim.hold_s.mean(axis=1))
    if (k >= 0).all():
        edges = np.abs(holds.intervals_s[k] - sim.hold_s).ravel().tolist()
    return hit / max(int(found.sum()), 1), hit / int(locked.sum()), max(edges)


@pytest.mark.parametrize("noise_mm", [0.05, 0.1, 0.2, 0.5])
def test_planted_holds_are_found_at_every_noise_level(noise_mm: float) -> None:
    """Pauses (with tremor) are not holds, from the simulator's 0.05 mm noise to ten times it."""
    precision, recall, edge_s = hold_scores(planted(noise_mm, seed=11))
    assert precision >= 0.95 and recall >= 0.95, (precision, recall)
    assert edge_s <= 1.0, edge_s


def test_without_tremor_holds_are_undetermined() -> None:
    rng = np.random.default_rng(2)
    base = ProcedureParams(tremor_mm=0.0, survey_s=(30.0, 40.0))
    setup = draw_patient(rng, procedure=base)
    gland = replace(setup.prostate, sites_mm=dict(list(setup.prostate.sites_mm.items())[:2]))
    sim = simulate_procedure(setup.model, gland, setup.guide, setup.procedure, rng)
    holds = detect_holds(sim.session.t_s, sim.session.wrist_mm)
    assert not holds.determined and holds.reason is not None
    assert holds.reason.startswith(
        "a pause cannot be told from a lock: the free wrist's 6-12 Hz power is "
    )
    assert holds.reason.endswith("its noise's, no tremor above the 0.05 mm noise")
