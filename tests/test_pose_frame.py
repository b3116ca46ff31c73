"""A pose that is not the shaft's frame (issue 20 item 5).

The fulcrum is the point nearest the lines ``W + s u``: the pose must be the shaft's frame, its
origin outside the patient. A tip frame after a bending wrist has its origin inside, beyond the
fulcrum: A then projects behind the origin on every line, and ``analyze`` (and ``report``'s
notes) say so in one line naming the frame. How near the lines meet does not tell such a frame
from a fulcrum moving with the axis (a bent frame's lines are, to first order, those of a
fulcrum displaced linearly with the axis), so no concurrency test is made.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from fulcrum_analysis.session import Session

from ._bags import pose_streams, write_bag
from .test_lab_recordings import NOTE, TRUE_A_MM, pivoting

runner = CliRunner()

JOINT_PAST_A_MM = 40.0  # the wrist joint, inside the patient beyond the fulcrum
JAW_MM = 10.0  # joint to tip


def tip_frame(shaft: Session, bend_deg: float) -> Session:
    """The same motion recorded in the tip frame after a wrist bent by ``bend_deg``."""
    u = shaft.axis
    k = np.cross(u, [0.0, 0.0, 1.0])
    k /= np.linalg.norm(k, axis=1)[:, None]  # perpendicular to each axis
    th = np.radians(bend_deg)
    v = u * np.cos(th) + np.cross(k, u) * np.sin(th)  # u turned by th about k
    joint = TRUE_A_MM + JOINT_PAST_A_MM * u
    origin = joint + JAW_MM * v
    return Session(shaft.stamp_ns, origin, v, origin + 5.0 * v, metadata={"source": "lab"})


def analyze(path: Path) -> tuple[dict, list[str]]:
    res = runner.invoke(app, ["analyze", str(path), "--json", "-"])
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith(("note:", "warning:"))]
    return json.loads(res.stdout), lines


def test_the_shaft_frame_gets_no_frame_warning(tmp_path: Path) -> None:
    s = pivoting()
    path = tmp_path / "shaft.mcap"
    lab = Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, metadata={"source": "lab"})
    write_session(lab, path)
    doc, lines = analyze(path)
    assert lines == []
    assert doc["n_behind_wrist"] == 0
    assert np.linalg.norm(np.asarray(doc["fulcrum_mm"]) - TRUE_A_MM) < 1.0
    assert analyze_session(s).behind_wrist_note is None


@pytest.mark.parametrize("bend_deg", [10.0, 30.0, 60.0])
def test_a_tip_frame_after_a_bending_wrist_is_named(tmp_path: Path, bend_deg: float) -> None:
    shaft = pivoting()
    path = tmp_path / "tip.mcap"
    write_session(tip_frame(shaft, bend_deg), path)
    doc, lines = analyze(path)
    n = shaft.n_samples
    assert lines == [
        f"warning: A lies behind the wrist on {n} of {n} lines: not a physical fulcrum (a "
        "reversed --probe-axis, or a pose that is not the instrument's shaft frame: a tip frame "
        "after a bending wrist misplaces the fulcrum, see data_schema/README.md)"
    ]
    assert doc["n_behind_wrist"] == n
    # what the warning is about: the fulcrum fitted on these lines is far from the true one
    assert np.linalg.norm(np.asarray(doc["fulcrum_mm"]) - TRUE_A_MM) > 5.0


def test_the_lab_note_and_the_frame_warning_are_separate_lines(tmp_path: Path) -> None:
    # a rosbag2 folder written by rosbags, without events or metadata of ours: the lab note
    # (stderr, before the summary), then the frame warning (in the summary)
    s = tip_frame(pivoting(n=300), 30.0)
    streams = [st for st in pose_streams(s) if st[0] != "/biopsy/events"]
    path = write_bag(tmp_path / "tip", "sqlite3", streams)
    _, lines = analyze(path)
    assert lines[0] == NOTE
    assert lines[1].startswith("warning: A lies behind the wrist on 300 of 300 lines")
    assert len(lines) == 2


def test_the_report_carries_the_frame_warning_among_its_notes() -> None:
    from fulcrum_analysis.report.patient import result_from_session

    shaft = pivoting(n=300)
    assert analyze_session(shaft).behind_wrist_note is None
    note = analyze_session(tip_frame(shaft, 30.0)).behind_wrist_note
    assert note is not None and note.startswith("A lies behind the wrist on 300 of 300 lines")
    assert note in result_from_session(tip_frame(shaft, 30.0)).notes
    assert not any("behind the wrist" in n for n in result_from_session(shaft).notes)
