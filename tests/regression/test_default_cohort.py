"""The seeded default cohort: pinned numbers, the paper's magnitudes, physics of the fitted A.

If a deliberate change of the simulator moves these numbers, regenerate the pinned file with
``python tests/regression/update_default_cohort.py`` and commit it with the change.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fulcrum_analysis.io import read_session
from fulcrum_analysis.session import Session
from fulcrum_analysis.sim.cohort import patient_file_name, patient_pseudonym, regenerate_session
from fulcrum_analysis.sites import SYSTEMATIC_SITES
from tests.regression._summary import cohort_summary, session_summary

#: the default cohort, simulated once per run (tests/regression/cohort_fixture.py): some 20 s
pytestmark = pytest.mark.slow

PINNED = Path(__file__).with_name("default_cohort.json")
REGENERATE = "python tests/regression/update_default_cohort.py"
# The simulation is deterministic; what may differ between machines is floating-point round-off
# (BLAS, numpy version) amplified by the Newton solves: far below a micrometre.
RTOL, ATOL = 1e-7, 1e-6


@pytest.fixture(scope="module")
def sessions(default_cohort_dir: Path) -> list[Session]:
    return [read_session(default_cohort_dir / patient_file_name(i), truth=True) for i in range(9)]


@pytest.fixture(scope="module")
def summaries(sessions: list[Session]) -> list[dict[str, Any]]:
    return [session_summary(s) for s in sessions]


def test_default_cohort_matches_the_pinned_summary(summaries: list[dict[str, Any]]) -> None:
    pinned = json.loads(PINNED.read_text())
    assert len(pinned["patients"]) == len(summaries) == 9
    for got, want in zip(summaries, pinned["patients"], strict=True):
        where = f"{want['patient_id']} (regenerate on purpose with: {REGENERATE})"
        for key in ("patient_id", "n_samples", "n_events"):
            assert got[key] == want[key], f"{key} of {where}"
        for key in (
            "duration_s",
            "mean_error_mm",
            "max_error_mm",
            "fulcrum_mm",
            "true_fulcrum_span_mm",
            "true_fulcrum_range_mm",
        ):
            np.testing.assert_allclose(
                got[key], want[key], rtol=RTOL, atol=ATOL, err_msg=f"{key} of {where}"
            )
    np.testing.assert_allclose(
        cohort_summary(summaries)["mean_error_mm"], pinned["cohort"]["mean_error_mm"], rtol=RTOL
    )
    # every fulcrum definition (issue 10), and the holds detected against the simulator's truth
    for got, want in zip(summaries, pinned["patients"], strict=True):
        where = f"{want['patient_id']} (regenerate on purpose with: {REGENERATE})"
        assert got["definition_mean_error_mm"].keys() == want["definition_mean_error_mm"].keys()
        for name, value in want["definition_mean_error_mm"].items():
            np.testing.assert_allclose(
                got["definition_mean_error_mm"][name], value, rtol=RTOL, atol=ATOL,
                err_msg=f"{name} of {where}",
            )  # fmt: skip
        assert (got["n_holds"], got["n_events_in_hold"]) == (
            want["n_holds"],
            want["n_events_in_hold"],
        )
        assert got["n_events_in_hold"] == got["n_events"], where  # every core taken while locked
        assert got["hold_precision"] > 0.95 and got["hold_recall"] > 0.95, where


def test_default_cohort_reproduces_the_papers_magnitudes(
    summaries: list[dict[str, Any]],
) -> None:
    cohort = cohort_summary(summaries)
    # paper: 7.5 mm mean fixed-fulcrum tip error over 9 patients
    assert 6.0 <= cohort["mean_error_mm"] <= 9.0
    # paper: the fulcrum moves by more than 2 cm
    assert cohort["n_true_fulcrum_span_over_20mm"] >= 3
    # Fig. 8: patients differ by several mm
    assert cohort["patient_mean_error_max_mm"] - cohort["patient_mean_error_min_mm"] >= 3.0


def test_default_sessions_are_realistic_procedures(sessions: list[Session]) -> None:
    for i, s in enumerate(sessions):
        assert 10 * 60 <= s.duration_s <= 25 * 60, s.patient_id
        assert [e.site for e in s.events] == [*SYSTEMATIC_SITES, "T1", "T2", "T3"]
        rate = (s.n_samples - 1) / s.duration_s
        assert rate == pytest.approx(150.0, rel=1e-3)
        assert s.metadata["format_version"] == "1"
        assert s.metadata["source"] == "synthetic"
        assert s.metadata["patient_id"] == patient_pseudonym(i, 0) == f"SYN-S0-P{i + 1:02d}"
        assert float(s.metadata["probe_length_m"]) == 0.25
        params = json.loads(s.metadata["sim_params"])
        assert (params["seed"], params["patient_index"]) == (0, i)
        assert params["generator"] == "fulcrum_analysis.sim.cohort.simulate_patient"


def test_fitted_fulcrum_lies_where_the_probe_pivots(sessions: list[Session]) -> None:
    """A sits between the wrist and the tip, inside the region the true axes sweep at its depth.

    (Its depth is not the anal canal's: a moving pivot seen through one least-squares point can
    look like a pivot anywhere along the probe, even outside the body.)
    """
    for s in sessions:
        a = session_summary(s)["fulcrum_mm"]
        fulcrum = s.truth["fulcrum"].values  # on the true axis, in the anal plane
        tip = s.truth["tip"].values  # on the true axis, at the tip
        assert s.wrist_mm[:, 1].max() < a[1] < tip[:, 1].min(), s.patient_id
        # where every true axis crosses the plane y = A_y
        frac = (a[1] - fulcrum[:, 1]) / (tip[:, 1] - fulcrum[:, 1])
        crossing = fulcrum + frac[:, None] * (tip - fulcrum)
        for k in (0, 2):
            assert crossing[:, k].min() < a[k] < crossing[:, k].max(), s.patient_id


def test_a_session_regenerates_from_its_seed(sessions: list[Session]) -> None:
    recorded = sessions[8]
    again = regenerate_session(recorded.metadata)
    np.testing.assert_array_equal(again.stamp_ns, recorded.stamp_ns)
    # the file holds metres: the round trip costs a few ulps of a millimetre
    np.testing.assert_allclose(again.wrist_mm, recorded.wrist_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(again.tip_mm, recorded.tip_mm, rtol=0, atol=1e-9)
    assert again.events == recorded.events
    assert dict(again.metadata) == dict(recorded.metadata)
    np.testing.assert_allclose(
        again.truth["fulcrum"].values, recorded.truth["fulcrum"].values, rtol=0, atol=1e-9
    )
