"""Recordings without biopsy events (pivot calibrations, phantom trials): lab sessions (issue 20).

A bag, rosbag2 folder or CSV that carries no metadata record of ours makes no clinical claim: it
is read as a lab session (``source=lab``), one note says so, and ``analyze`` gives the fulcrum,
its uncertainty, the line fit and the moving fulcrum, with no per-site number. The recordings
are written by rosbags' own writers (tests/_bags.py) or as plain text.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import LoadOptions, axis_to_quaternion, read_session, write_session
from fulcrum_analysis.session import Session

from ._bags import _T as T
from ._bags import POSE, TF, pose_streams, quat_multiply, quat_rotate, write_bag
from ._bags import _header as header
from ._bags import _point as point
from ._bags import _quat as quat
from ._bags import _ser as ser
from ._bags import _transform as transform

runner = CliRunner()

NOTE = (
    "note: no /biopsy/events topic: analysed as a lab recording (fulcrum, its uncertainty, the "
    "moving fulcrum, no per-site errors)"
)
TRUE_A_MM = np.array([12.0, 380.0, -25.0])


def pivoting(n: int = 600, seed: int = 3) -> Session:
    """A probe pivoting about TRUE_A_MM (wrist noise 0.2 mm), no events, no metadata."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 50.0
    axis = np.stack([0.3 * np.sin(0.9 * t), np.ones(n), 0.25 * np.cos(0.6 * t)], axis=1)
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    depth = 150.0 + 10.0 * np.sin(0.3 * t)
    wrist = TRUE_A_MM - depth[:, None] * axis + rng.normal(scale=0.2, size=(n, 3))
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 20_000_000
    return Session(stamp, wrist, axis, wrist + 300.0 * axis)


def analyze(path: Path, *options: str) -> tuple[dict, str]:
    res = runner.invoke(app, ["analyze", str(path), "--json", "-", *options])
    assert res.exit_code == 0, res.output
    # with --json -, the summary follows the notes on stderr: the notes alone are returned
    notes = [line for line in res.stderr.splitlines() if line.startswith(("note:", "warning:"))]
    return json.loads(res.stdout), "\n".join(notes)


def assert_lab_document(doc: dict) -> None:
    assert doc["source"] == "lab"
    assert doc["sites"] == [] and doc["n_sites"] == 0
    assert doc["error_basis"] is None
    assert doc["mean_error_norm_mm"] is None and doc["median_error_norm_mm"] is None
    assert doc["max_error_norm_mm"] is None
    for name in ("rmse", "sd", "min"):
        assert doc[f"{name}_error_norm_mm"] is None


def test_a_rosbag2_folder_without_events_is_analysed_as_a_lab_recording(tmp_path: Path) -> None:
    s = pivoting()
    streams = [st for st in pose_streams(s) if st[0] != "/biopsy/events"]
    path = write_bag(tmp_path / "pivot", "sqlite3", streams)
    doc, err = analyze(path, "--window-s", "4")
    assert err.splitlines() == [NOTE]
    assert_lab_document(doc)
    # the planted pivot, within 4 sd of the fit's own uncertainty
    sd = np.asarray(doc["fulcrum_sd_iid_lower_bound_mm"])
    assert (np.abs(np.asarray(doc["fulcrum_mm"]) - TRUE_A_MM) < 4 * sd + 1e-9).all()
    assert doc["moving_fulcrum"]["determined"]
    res = runner.invoke(app, ["analyze", str(path), "--window-s", "4"])
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert "lab recording (no biopsy sites)" in out and "fulcrum A " in out
    assert "line fit       rms distance" in out and "moving fulcrum (4 s window)" in out
    assert "tip error" not in out  # no per-site (nor per-sample) tip error for a lab recording


def test_a_csv_without_events_is_analysed_as_a_lab_recording(tmp_path: Path) -> None:
    s = pivoting(n=300)
    q = axis_to_quaternion(s.axis)
    rows = ["t,wx,wy,wz,qx,qy,qz,qw"] + [
        ",".join(repr(float(v)) for v in (k * 0.02, *(s.wrist_mm[k] / 1000), *q[k]))
        for k in range(s.n_samples)
    ]
    path = tmp_path / "pivot.csv"
    path.write_text("\n".join(rows) + "\n")
    out = tmp_path / "pivot.mcap"  # a CSV is read by convert (units, time unit), then analysed
    res = runner.invoke(app, ["convert", str(path), "--probe-length-mm", "300", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [NOTE]
    assert read_session(out).metadata["source"] == "lab"
    doc, err = analyze(out)
    assert err == ""  # our file has an (empty) events topic and says source=lab: nothing to note
    assert_lab_document(doc)
    bag = write_bag(
        tmp_path / "same", "mcap", [st for st in pose_streams(s) if st[0] != "/biopsy/events"]
    )
    ref, _ = analyze(bag)
    np.testing.assert_allclose(doc["fulcrum_mm"], ref["fulcrum_mm"], rtol=0, atol=1e-6)


def _rotation(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices of unit quaternions x y z w (written out, not the package's)."""
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


def test_a_ros1_bag_with_tf_and_no_events_equals_an_independent_composition(
    tmp_path: Path,
) -> None:
    s = pivoting(n=400, seed=8)
    n = s.n_samples
    pose_q = axis_to_quaternion(s.axis)
    twist = np.stack([np.zeros(n), np.zeros(n), np.sin(np.arange(n) / 40), np.ones(n)], 1)
    pose_q = quat_multiply(pose_q, twist / np.linalg.norm(twist, axis=1)[:, None])
    static_p = np.array([0.05, -0.1, 0.2])
    static_q = np.array([0.2, -0.1, 0.3, 0.9]) / np.linalg.norm([0.2, -0.1, 0.3, 0.9])
    inv = np.tile(static_q * np.array([-1.0, -1.0, -1.0, 1.0]), (n, 1))
    dyn_p = quat_rotate(inv, s.wrist_mm / 1000.0 - static_p)
    dyn_q = quat_multiply(inv, pose_q)
    stamps = s.stamp_ns.tolist()
    static = T[TF](transforms=[transform(stamps[0], "robot_base", "flange", static_p, static_q)])
    dynamic = [
        (ns, ser(T[TF](transforms=[transform(ns, "flange", "probe", p, r)]), "cdr"))
        for ns, p, r in zip(stamps, dyn_p.tolist(), dyn_q.tolist(), strict=True)
    ]
    streams = [("/tf_static", TF, [(stamps[0], ser(static, "cdr"))]), ("/tf", TF, dynamic)]
    path = write_bag(tmp_path / "tf.bag", "ros1", streams)
    doc, err = analyze(path, "--pose-frames", "robot_base", "probe", "--probe-length-mm", "300")
    assert err.splitlines() == [NOTE]
    assert_lab_document(doc)
    # independently: compose base->flange with flange->probe, take +z, fit the point nearest
    # every line by least squares (numpy only)
    rs = _rotation(static_q[None, :])[0]
    wrist_mm = 1000.0 * (static_p + dyn_p @ rs.T)
    axis = (rs @ _rotation(dyn_q))[:, :, 2]
    proj = np.eye(3) - axis[:, :, None] * axis[:, None, :]
    a_mm = np.linalg.solve(proj.sum(0), np.einsum("nij,nj->i", proj, wrist_mm))
    np.testing.assert_allclose(doc["fulcrum_mm"], a_mm, rtol=0, atol=1e-6)
    assert np.linalg.norm(a_mm - TRUE_A_MM) < 1.0  # and it is the planted pivot


def test_metadata_saying_clinical_still_requires_events_and_source_overrides(
    tmp_path: Path,
) -> None:
    s = pivoting(n=200)
    clinical = Session(
        s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm,
        metadata={"patient_id": "P1", "source": "clinical"},
    )  # fmt: skip
    path = tmp_path / "clin.mcap"
    write_session(clinical, path)  # our writer writes an (empty) events topic: no note
    assert read_session(path).notes == ()
    bag = write_bag(
        tmp_path / "lab", "mcap", [st for st in pose_streams(s) if st[0] != "/biopsy/events"]
    )
    res = runner.invoke(app, ["validate", str(bag), "--source", "clinical"])
    assert res.exit_code == 1
    assert res.stdout.strip() == (
        f"invalid: {bag}: no /biopsy/events topic in a clinical session (source=clinical): the "
        "biopsy events are required; topics found: /probe/pose, /probe/tip; --source lab "
        "analyses it without them (no per-site errors)"
    )
    res = runner.invoke(app, ["validate", str(bag)])
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == (
        f"ok: {bag} (inferred: patient_id, source; no /biopsy/events topic: analysed as a lab "
        "recording (fulcrum, its uncertainty, the moving fulcrum, no per-site errors))"
    )
    out = tmp_path / "conv.mcap"
    res = runner.invoke(app, ["convert", str(bag), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [NOTE]
    assert read_session(out).metadata["source"] == "lab"
    doc, _ = analyze(bag, "--source", "lab")
    assert doc["loading"]["source"] == "lab" and doc["source"] == "lab"


def _pose_bag(path: Path, s: Session, header_ns: np.ndarray) -> Path:
    """A rosbag2 folder of the pose alone, logged on s's stamps, headers stamped ``header_ns``."""
    q = axis_to_quaternion(s.axis)
    msgs = [
        (
            int(log),
            ser(
                T[POSE](
                    header=header(int(ns), "robot_base"),
                    pose=T["geometry_msgs/msg/Pose"](position=point(p), orientation=quat(r)),
                ),
                "cdr",
            ),
        )
        for log, ns, p, r in zip(
            s.stamp_ns, header_ns, (s.wrist_mm / 1000).tolist(), q.tolist(), strict=True
        )
    ]
    return write_bag(path, "mcap", [("/probe/pose", POSE, msgs)])


def test_a_header_stamp_stepping_back_by_less_than_a_microsecond_is_ordered_with_a_note(
    tmp_path: Path,
) -> None:
    s = pivoting(n=300)
    stamp = s.stamp_ns.copy()
    stamp[100] = stamp[99] - 280  # taken before the previous one, published after: 280 ns back
    stamp[200] = stamp[199] - 40
    path = _pose_bag(tmp_path / "jitter", s, stamp)
    res = runner.invoke(app, ["analyze", str(path), "--probe-length-mm", "300"])
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == [
        "note: topic /probe/pose: header stamps step back 2 time(s), by at most 280 ns (under "
        "1000 ns: recorder jitter): the samples are taken in stamp order",
        NOTE,
    ]
    got = read_session(path, options=LoadOptions(probe_length_mm=300.0))
    order = np.argsort(stamp, kind="stable")
    np.testing.assert_array_equal(got.stamp_ns, stamp[order])
    np.testing.assert_allclose(got.wrist_mm, s.wrist_mm[order], rtol=0, atol=1e-9)


def test_a_larger_step_back_is_refused_naming_the_option_that_reads_it(tmp_path: Path) -> None:
    s = pivoting(n=300)
    stamp = s.stamp_ns.copy()
    stamp[100] = stamp[99] - 1000  # 1 microsecond back: not jitter
    path = _pose_bag(tmp_path / "back", s, stamp)
    res = runner.invoke(app, ["analyze", str(path), "--probe-length-mm", "300"])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: topic /probe/pose: header stamps go backwards at message 100 "
        f"({stamp[100]} ns after {stamp[99]} ns); samples must be in strictly increasing time "
        "order; --time log takes the log (receive) time as sample time instead"
    )
    doc, _ = analyze(path, "--probe-length-mm", "300", "--time", "log")
    assert doc["n_samples"] == 300 and doc["loading"]["time"] == "log"


def test_ros1_topics_have_a_rate_and_match_names_without_the_leading_slash(tmp_path: Path) -> None:
    s = pivoting(n=200)  # 50 Hz
    renamed = {"/probe/pose": "groundtruth", "/probe/tip": "probe/tip"}
    streams = [(renamed[t], ty, msgs) for t, ty, msgs in pose_streams(s) if t != "/biopsy/events"]
    path = write_bag(tmp_path / "gt.bag", "ros1", streams)
    res = runner.invoke(app, ["info", str(path)])
    assert res.exit_code == 0, res.output
    lines = [
        line.split("  geometry")[0].split() for line in res.stdout.splitlines() if "msgs" in line
    ]
    assert lines == [
        ["(0)", "groundtruth", "200", "msgs", "(50.0", "Hz)"],
        ["(1)", "probe/tip", "200", "msgs", "(50.0", "Hz)"],
    ]
    doc, err = analyze(path, "--pose-topic", "/groundtruth")  # and probe/tip is /probe/tip
    assert err.splitlines() == [NOTE]
    ref, _ = analyze(
        write_bag(
            tmp_path / "same", "mcap", [st for st in pose_streams(s) if st[0] != "/biopsy/events"]
        )
    )
    np.testing.assert_allclose(doc["fulcrum_mm"], ref["fulcrum_mm"], rtol=0, atol=1e-9)


def test_convert_records_the_options_it_applied(tmp_path: Path) -> None:
    s = pivoting(n=200)
    q = axis_to_quaternion(s.axis)
    rows = ["t,wx,wy,wz,qx,qy,qz,qw"] + [
        ",".join(repr(float(v)) for v in (k * 20, *s.wrist_mm[k], *q[k])) for k in range(200)
    ]
    path = tmp_path / "p.csv"
    path.write_text("\n".join(rows) + "\n")
    out = tmp_path / "p.mcap"
    args = ["convert", str(path), "-o", str(out), "--units", "mm", "--time-unit", "ms",
            "--tip-offset-mm", "0,0,250", "--probe-axis", "+z"]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = read_session(out).metadata
    assert {k: v for k, v in meta.items() if k.startswith("convert_")} == {
        "convert_pose": "csv columns",
        "convert_probe_axis": "+z",
        "convert_tip_offset_mm": "0.0,0.0,250.0",
        "convert_time": "header",
        "convert_units": "mm",
        "convert_time_unit": "ms",
    }
    bag = write_bag(
        tmp_path / "tf", "mcap", [st for st in pose_streams(s, tf=True) if st[0] != "/probe/tip"]
    )
    out2 = tmp_path / "tf.mcap"
    args = ["convert", str(bag), "-o", str(out2), "--pose-frames", "robot_base", "probe",
            "--time", "log", "--probe-length-mm", "300"]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    meta = read_session(out2).metadata
    assert {k: v for k, v in meta.items() if k.startswith("convert_")} == {
        "convert_pose": "tf robot_base -> probe",
        "convert_probe_axis": "+z",
        "convert_tip_offset_mm": "none",
        "convert_time": "log",
    }


@pytest.mark.slow
def test_a_cohort_mixing_clinical_and_lab_sessions_reports_the_lab_one_apart(
    tmp_path: Path,
) -> None:
    from fulcrum_analysis.session import BiopsyEvent

    cohort = tmp_path / "cohort"
    cohort.mkdir()
    for k, seed in enumerate((1, 2)):
        s = pivoting(n=600, seed=seed)
        st = s.stamp_ns
        events = (BiopsyEvent(int(st[150]), "RBL"), BiopsyEvent(int(st[450]), "LAM"))
        meta = {"patient_id": f"P{k + 1}", "source": "clinical", "probe_length_m": "0.3"}
        clinical = Session(st, s.wrist_mm, s.axis, s.tip_mm, events, meta)
        write_session(clinical, cohort / f"p{k + 1}.mcap")
    lab = pivoting(n=600, seed=5)
    write_bag(cohort / "pivot", "sqlite3",
              [st for st in pose_streams(lab) if st[0] != "/biopsy/events"])  # fmt: skip
    out = tmp_path / "report"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "-j", "1", "--window-s", "4"])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert [p["patient"] for p in summary["patients"]] == ["P1", "P2"]
    assert summary["cohort"]["n_patients"] == 2 and summary["cohort"]["n_sites"] == 4
    (entry,) = summary["lab_sessions"]
    assert entry["patient"] == "pivot" and entry["n_samples"] == 600
    ref, _ = analyze(cohort / "pivot", "--window-s", "4")
    np.testing.assert_allclose(
        [entry["ax_mm"], entry["ay_mm"], entry["az_mm"]], ref["fulcrum_mm"], rtol=0, atol=1e-9
    )
    assert entry["line_rms_mm"] == ref["line_rms_mm"]
    patients_csv = (out / "tables" / "patients.csv").read_text()
    assert "pivot" not in patients_csv and "P1" in patients_csv
    assert "pivot" not in (out / "tables" / "sites.csv").read_text()
    assert "pivot" in (out / "tables" / "lab_sessions.csv").read_text()
    html = (out / "index.html").read_text()
    lab_at = html.index("Lab recordings (no biopsy events)")
    assert html.index("pivot", html.index("<body")) > lab_at  # named in its section only
    assert "distance of the probe axis from A over time" in html
    assert any(p.name.endswith("-distance.png") for p in (out / "figures").iterdir())
    from tests._report_links import broken_links, file_links

    assert "tables/lab_sessions.csv" in file_links(out / "index.html")
    assert broken_links(out / "index.html") == []
