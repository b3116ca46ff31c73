"""Locked holds detected from the wrist's motion, against the simulator's truth of the mode."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis.core.holds import detect_holds
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.sim.cohort import simulate_patient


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
    assert start == 0.0 and 9.6 < end <= 10.0  # the window straddles the start of the move
    assert holds.containing([5.0, 15.0]).tolist() == [0, -1]


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(InvalidInputError) as err:
        detect_holds(np.arange(5.0), np.zeros((5, 3)), factor=1.0)
    assert str(err.value) == (
        "detect_holds: expected window_s > 0, factor > 1, min_hold_s >= 0, got 0.5, 1.0, 2.0"
    )
    with pytest.raises(InvalidInputError, match=r"^t_s has shape \(4,\), expected \(5,\)$"):
        detect_holds(np.arange(4.0), np.zeros((5, 3)))
