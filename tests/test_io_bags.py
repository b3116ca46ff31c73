"""Lab recordings: rosbag2 folders (sqlite3, mcap), ROS 1 bags, TF trees, tool conventions.

The round trips take the default cohort's first patient (``simulate_patient(0, 0)``, the
``patient-01.mcap`` of ``simulate cohort``) sampled at 30 Hz instead of 150 (23,000 poses: the
same procedure, its 15 cores and its fulcrum; rosbags' serialisers write a message in Python, and
the full rate made this module half a minute of the suite), write it with rosbags' own
serialisers and writers in each layout a lab may have, and check that ``analyze`` finds the same
fulcrum A and the same tip errors eps as on the toolkit's own file, to 1e-6 mm.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import CorruptFileError, SessionFormatError, UnknownSiteError
from fulcrum_analysis.io import (
    LoadOptions,
    axis_to_quaternion,
    load_csv_session,
    read_session,
    validate_file,
    write_session,
)
from fulcrum_analysis.session import BiopsyEvent, Session
from fulcrum_analysis.sim.cohort import simulate_patient
from fulcrum_analysis.sim.procedure import ProcedureParams

from ._bags import _T as T
from ._bags import KINDS, TF, pose_streams, write_bag
from ._bags import _ser as ser
from ._bags import _transform as transform

runner = CliRunner()


@pytest.fixture(scope="module")
def first(tmp_path_factory: pytest.TempPathFactory) -> tuple[Session, Path]:
    session = simulate_patient(0, 0, procedure=ProcedureParams(rate_hz=30.0))
    path = tmp_path_factory.mktemp("cohort") / "patient-01.mcap"
    write_session(session, path)
    return session, path


@pytest.fixture(scope="module")
def reference(first: tuple[Session, Path]) -> dict:
    return analyze_json(first[1])


def analyze_json(path: Path, *options: str) -> dict:
    res = runner.invoke(app, ["analyze", str(path), "--json", "-", *options])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def assert_same_analysis(doc: dict, ref: dict) -> None:
    np.testing.assert_allclose(doc["fulcrum_mm"], ref["fulcrum_mm"], rtol=0, atol=1e-6)
    assert [s["site"] for s in doc["sites"]] == [s["site"] for s in ref["sites"]]
    got = np.array([s["error_mm"] for s in doc["sites"]])
    want = np.array([s["error_mm"] for s in ref["sites"]])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert doc["n_samples"] == ref["n_samples"]


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_bag_round_trip_gives_the_same_fulcrum_and_errors(
    first: tuple[Session, Path], reference: dict, tmp_path: Path, kind: str
) -> None:
    session, _ = first
    path = write_bag(
        tmp_path / ("run.bag" if kind == "ros1" else "run"), kind, pose_streams(session)
    )
    doc = analyze_json(path)
    assert_same_analysis(doc, reference)
    assert doc["patient_id"] == "run"  # from the file or folder name: a bag has no metadata


@pytest.mark.slow
def test_tf_round_trip_with_the_probe_along_minus_x(
    first: tuple[Session, Path], reference: dict, tmp_path: Path
) -> None:
    session, _ = first
    streams = pose_streams(session, tf=True, probe_axis="-x")
    path = write_bag(tmp_path / "tf", "sqlite3", streams)
    doc = analyze_json(path, "--pose-frames", "robot_base", "probe", "--probe-axis", "-x")
    assert_same_analysis(doc, reference)
    assert doc["loading"] == {
        "pose_frames": ["robot_base", "probe"],
        "probe_axis": "-x",
        "probe_axis_unit": [-1.0, 0.0, 0.0],
        "probe_axis_from": "probe axis",
        "tip_offset_mm": None,
        "time": "header",
        "robot": None,
        "source": None,
        "pose_transform": None,
    }


@pytest.mark.slow
def test_probe_along_minus_x_on_the_pose_topic(
    first: tuple[Session, Path], reference: dict, tmp_path: Path
) -> None:
    session, _ = first
    path = write_bag(tmp_path / "mx.bag", "ros1", pose_streams(session, probe_axis="-x"))
    assert_same_analysis(analyze_json(path, "--probe-axis", "-x"), reference)


def small_session(n: int = 400, seed: int | None = None) -> Session:
    t = np.arange(n) / 50.0
    axis = np.stack([0.2 * np.sin(t), np.ones(n), 0.2 * np.cos(0.7 * t)], axis=1)
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = np.array([0.0, 400.0, 0.0]) - 150.0 * axis
    if seed is not None:  # sessions that differ (a cohort of copies has no spread)
        wrist = wrist + np.random.default_rng(seed).normal(scale=0.5, size=wrist.shape)
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 20_000_000
    events = (BiopsyEvent(int(stamp[n // 4]), "RBL"), BiopsyEvent(int(stamp[3 * n // 4]), "LAM"))
    return Session(stamp, wrist, axis, wrist + 300.0 * axis, events, {"patient_id": "S"})


def test_tip_offset_replaces_the_tip_topic(tmp_path: Path) -> None:
    s = small_session()
    streams = [st for st in pose_streams(s, probe_axis="-x") if st[0] != "/probe/tip"]
    path = write_bag(tmp_path / "off", "mcap", streams)
    got = read_session(path, options=LoadOptions(probe_axis="-x", tip_offset_mm=(-300.0, 0, 0)))
    np.testing.assert_allclose(got.tip_mm, s.tip_mm, atol=1e-9)
    doc = analyze_json(path, "--probe-axis", "-x", "--tip-offset-mm", "-300,0,0")
    assert doc["loading"]["tip_offset_mm"] == [-300.0, 0.0, 0.0]
    res = runner.invoke(app, ["analyze", str(path), "--probe-axis", "-x"])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: no /probe/tip topic and no probe_length_m in the "
        "fulcrum_analysis.session metadata: cannot compute the tip; record /probe/tip or add "
        "probe_length_m (metres)"
    )
    length = read_session(path, options=LoadOptions(probe_axis="-x", probe_length_mm=300.0))
    np.testing.assert_allclose(length.tip_mm, s.tip_mm, atol=1e-9)


def test_patient_id_option_and_what_validate_and_info_say(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "lab-7.bag", "ros1", pose_streams(small_session()))
    assert read_session(path).patient_id == "lab-7"
    assert read_session(path, options=LoadOptions(patient_id="P9")).patient_id == "P9"
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 0
    assert res.stdout.strip() == f"ok: {path} (inferred: patient_id, source)"
    info = runner.invoke(app, ["info", str(path)])
    assert info.exit_code == 0
    assert "profile:     ros1 bag" in info.stdout
    assert "  (0) /probe/pose" in info.stdout
    assert "loading infers patient_id" in info.stdout


@pytest.mark.slow
def test_a_cohort_folder_may_mix_kinds(tmp_path: Path) -> None:
    cohort = tmp_path / "cohort"
    cohort.mkdir()
    write_session(small_session(seed=1), cohort / "a.mcap")
    write_bag(cohort / "b.bag", "ros1", pose_streams(small_session(seed=2)))
    write_bag(cohort / "c", "sqlite3", pose_streams(small_session(seed=3)))
    res = runner.invoke(app, ["report", str(cohort), "-o", str(tmp_path / "rep"), "--workers", "1"])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    text = json.dumps(summary)
    for name in ("a.mcap", "b.bag", '"c"'):
        assert name in text


def test_log_time_for_recorders_that_leave_headers_empty(tmp_path: Path) -> None:
    s = small_session()
    # the header stamps of the pose and tip payloads zeroed (bytes 4..12 of the CDR payload)
    zeroed = []
    for topic, ty, msgs in pose_streams(s):
        if topic in ("/probe/pose", "/probe/tip"):
            msgs = [(ns, raw[:4] + bytes(8) + raw[12:]) for ns, raw in msgs]
        zeroed.append((topic, ty, msgs))
    path = write_bag(tmp_path / "zero", "sqlite3", zeroed)
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: topic /probe/pose: every header stamp is 0 (the recorder left them "
        "empty): use the log time as sample time with --time log"
    )
    got = read_session(path, options=LoadOptions(time="log"))
    np.testing.assert_array_equal(got.stamp_ns, s.stamp_ns)
    assert [e.site for e in got.events] == ["RBL", "LAM"]


# -- bad input ---------------------------------------------------------------------------------


def test_corrupt_sqlite3_file(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "bad", "sqlite3", pose_streams(small_session(50)))
    (db,) = path.glob("*.db3")
    db.write_bytes(b"this is not an SQLite database" * 100)
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 1
    message = f"not a readable rosbag2 folder: Cannot open database {db}: file is not a database"
    assert res.stderr.strip() == f"error: {path}: {message}"
    assert validate_file(path).problems == (message,)


def test_truncated_sqlite3_table(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "trunc", "sqlite3", pose_streams(small_session(50)))
    (db,) = path.glob("*.db3")
    with sqlite3.connect(db) as con:
        con.execute("DROP TABLE messages")
    with pytest.raises(CorruptFileError) as err:
        read_session(path)
    assert str(err.value) == (
        f"{path}: not a readable rosbag2 folder: Cannot open database {db} or database missing "
        "tables."
    )


def test_bag_without_the_pose_connection(tmp_path: Path) -> None:
    streams = [s for s in pose_streams(small_session(50)) if s[0] != "/probe/pose"]
    path = write_bag(tmp_path / "nopose.bag", "ros1", streams)
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: no /probe/pose topic (geometry_msgs/msg/PoseStamped, the probe pose); "
        "topics found: /biopsy/events, /probe/tip; name the pose topic with --pose-topic"
    )


def _tf_bag(tmp_path: Path, edges: list[tuple[str, str]], static: list[tuple[str, str]]) -> Path:
    stamps = [10**9 + i * 10**7 for i in range(20)]
    q = (0.0, 0.0, 0.0, 1.0)
    dyn = [
        (ns, ser(T[TF](transforms=[transform(ns, p, c, (0.1, 0, 0), q) for p, c in edges]), ""))
        for ns in stamps
    ]
    sta = [
        (
            stamps[0],
            ser(
                T[TF](transforms=[transform(stamps[0], p, c, (0, 0, 0.1), q) for p, c in static]),
                "",
            ),
        )
    ]
    return write_bag(tmp_path / "tf.bag", "ros1", [("/tf", TF, dyn), ("/tf_static", TF, sta)])


def test_tf_chain_with_a_loop(tmp_path: Path) -> None:
    path = _tf_bag(tmp_path, [("flange", "probe")], [("probe", "flange")])
    res = runner.invoke(app, ["analyze", str(path), "--pose-frames", "robot_base", "probe"])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: the TF tree has a loop (probe -> flange -> probe): every frame needs "
        "one parent and no frame may be its own ancestor"
    )


def test_tf_chain_with_a_missing_link(tmp_path: Path) -> None:
    path = _tf_bag(tmp_path, [("flange", "probe")], [("world", "robot_base")])
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=LoadOptions(pose_frames=("robot_base", "probe")))
    assert err.value.message == (
        "no chain of transforms from 'robot_base' to 'probe' in /tf and /tf_static; frames "
        "found: flange, probe, robot_base, world"
    )


def _tf_pair_bag(tmp_path: Path, dyn_q: tuple[float, ...], static: list[tuple[float, ...]]) -> Path:
    """robot_base -> flange on /tf_static (one message per rotation of ``static``, 0.1 m up;
    0.2 m for a rotation other than the first), flange -> probe on /tf at 20 stamps, its
    rotation ``dyn_q`` from the 6th on (unit before)."""
    stamps = [10**9 + i * 10**7 for i in range(20)]
    unit = (0.0, 0.0, 0.0, 1.0)
    dyn = [
        (ns, ser(T[TF](transforms=[transform(ns, "flange", "probe", (0.1, 0, i * 1e-3),
                                             dyn_q if i >= 5 else unit)]), ""))
        for i, ns in enumerate(stamps)
    ]  # fmt: skip
    lift = [(0.0, 0.0, 0.1 if q == static[0] else 0.2) for q in static]
    sta = [
        (stamps[k], ser(T[TF](transforms=[transform(stamps[k], "robot_base", "flange",
                                                    lift[k], q)]), ""))
        for k, q in enumerate(static)
    ]  # fmt: skip
    return write_bag(tmp_path / "tf.bag", "ros1", [("/tf", TF, dyn), ("/tf_static", TF, sta)])


@pytest.mark.parametrize(
    ("dyn_q", "static_q", "problem"),
    [
        ((0.0, 0.0, 0.0, 2.0), (0.0, 0.0, 0.0, 1.0),
         "topic /tf: transform flange -> probe: rotation quaternion at stamp 1050000000 ns has "
         "norm 2, expected 1 within 0.001 (tf2 drops such a transform)"),
        ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.5),
         "topic /tf_static: transform robot_base -> flange: rotation quaternion at stamp "
         "1000000000 ns has norm 0.5, expected 1 within 0.001 (tf2 drops such a transform)"),
    ],
    ids=["tf-norm-2", "tf-static-norm-0.5"],
)  # fmt: skip
def test_a_tf_rotation_off_unit_norm_is_refused_as_a_pose_is(
    tmp_path: Path, dyn_q: tuple[float, ...], static_q: tuple[float, ...], problem: str
) -> None:
    path = _tf_pair_bag(tmp_path, dyn_q, [static_q])
    res = runner.invoke(app, ["analyze", str(path), "--pose-frames", "robot_base", "probe"])
    assert res.exit_code == 1
    assert res.stderr == f"error: {path}: {problem}\n"
    # within the pose topic's tolerance: normalised and read
    (tmp_path / "near").mkdir()
    near = _tf_pair_bag(tmp_path / "near", (0.0, 0.0, 0.0, 1.0005), [(0.0, 0.0, 0.0, 0.9995)])
    opts = LoadOptions(pose_frames=("robot_base", "probe"), probe_length_mm=250.0)
    read_session(near, options=opts)


def test_two_tf_static_values_for_one_edge_are_a_note(tmp_path: Path) -> None:
    unit, turned = (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.6, 0.8)
    opts = LoadOptions(pose_frames=("robot_base", "probe"), probe_length_mm=250.0)
    (tmp_path / "two").mkdir()
    session = read_session(_tf_pair_bag(tmp_path / "two", unit, [unit, turned]), options=opts)
    assert (
        "topic /tf_static: transform robot_base -> flange published with 2 different values; "
        "the latest (stamp 1010000000 ns) holds"
    ) in session.notes
    # the latest: 0.2 m up, turned 73.7 degrees about z (cos 0.28, sin 0.96), flange -> probe
    # 0.1 m along its x
    np.testing.assert_allclose(session.wrist_mm[0], [28.0, 96.0, 200.0], atol=1e-9)
    (tmp_path / "same").mkdir()
    same = read_session(_tf_pair_bag(tmp_path / "same", unit, [unit, unit]), options=opts)
    assert not [n for n in same.notes if "/tf_static" in n]  # a republished same value: no note


def _digests(path: Path) -> dict[str, str]:
    files = sorted(path.iterdir()) if path.is_dir() else [path]
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files}


@pytest.mark.parametrize("kind", KINDS)
def test_two_tf_values_at_one_stamp_are_a_note_the_first_by_arrival_holding(
    tmp_path: Path, kind: str
) -> None:
    # flange -> probe on /tf at 20 stamps, pivoting about (0, 0, 300) mm; stamps 5 and 9 get a
    # second, later sample 50 mm higher, stamp 13 one that arrives first; stamp 2 is
    # republished with its value (no conflict)
    n = 20
    stamps = [10**9 + i * 10**7 for i in range(n)]
    turn = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    u = np.stack([0.2 * np.cos(turn), 0.2 * np.sin(turn), np.ones(n)], axis=1)
    u /= np.linalg.norm(u, axis=1)[:, None]
    q = axis_to_quaternion(u)
    flange = np.array([0.0, 0.0, 0.1])  # robot_base -> flange on /tf_static, 0.1 m up
    w = np.array([0.0, 0.0, 0.3]) - 0.1 * u - flange  # the probe in the flange
    up = np.array([0.0, 0.0, 0.05])

    def tf(ns: int, p: np.ndarray, r: np.ndarray) -> bytes:
        return ser(T[TF](transforms=[transform(ns, "flange", "probe", tuple(p), tuple(r))]), "")

    dyn = [(ns, tf(ns, w[i], q[i])) for i, ns in enumerate(stamps)]
    dyn += [(stamps[k] + 1000, tf(stamps[k], w[k] + up, q[k])) for k in (5, 9)]
    dyn += [(stamps[13] - 1000, tf(stamps[13], w[13] + up, q[13]))]
    dyn += [(stamps[2] + 1000, tf(stamps[2], w[2], q[2]))]
    lift = transform(stamps[0], "robot_base", "flange", tuple(flange), (0.0, 0.0, 0.0, 1.0))
    sta = [(stamps[0], ser(T[TF](transforms=[lift]), ""))]
    name = "tf.bag" if kind == "ros1" else "tf"
    path = write_bag(tmp_path / name, kind, [("/tf", TF, dyn), ("/tf_static", TF, sta)])
    note = (
        "topic /tf: transform flange -> probe: 3 stamp(s) carry different values (the first at "
        "1050000000 ns); at each the first by arrival holds and the 3 later sample(s) are "
        "dropped, as tf2 does (TF_REPEATED_DATA)"
    )
    before = _digests(path)
    res = runner.invoke(
        app, ["analyze", str(path), "--pose-frames", "robot_base", "probe",
              "--probe-length-mm", "250"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines().count(f"note: {note}") == 1
    assert _digests(path) == before
    opts = LoadOptions(pose_frames=("robot_base", "probe"), probe_length_mm=250.0)
    session = read_session(path, options=opts)
    assert [x for x in session.notes if x.startswith("topic /tf:")] == [note]
    assert session.stamp_ns.tolist() == stamps  # one sample per stamp
    want = (w + flange) * 1000
    want[13] += up * 1000  # the sample that arrived first
    np.testing.assert_allclose(session.wrist_mm, want, atol=1e-9)


def test_tf_chain_interpolates_a_second_dynamic_edge(tmp_path: Path) -> None:
    # base -> a moves at 100 Hz, a -> probe at 50 Hz: composed at the busier edge's stamps
    fast = [10**9 + i * 10**7 for i in range(101)]
    slow = fast[::2]
    q0 = (0.0, 0.0, 0.0, 1.0)
    dyn = [(ns, ser(T[TF](transforms=[transform(ns, "base", "a", (i * 1e-3, 0, 0), q0)]), ""))
           for i, ns in enumerate(fast)]  # fmt: skip
    dyn += [(ns, ser(T[TF](transforms=[transform(ns, "a", "probe", (0, j * 2e-3, 0.2), q0)]), ""))
            for j, ns in enumerate(slow)]  # fmt: skip
    dyn.sort()
    from fulcrum_analysis.io._mapping import read_streams
    from fulcrum_analysis.io._tf import Transforms, chain
    from fulcrum_analysis.io.sources import open_source

    path = write_bag(tmp_path / "two.bag", "ros1", [("/tf", TF, dyn)])
    opts = LoadOptions(pose_frames=("base", "probe"))
    with open_source(path) as src:
        streams = read_streams(src, opts)
    stamp, pos, quat = chain(
        Transforms.join(streams.transforms["/tf"]), Transforms.join([]), "base", "probe", ""
    )
    np.testing.assert_array_equal(stamp, fast)
    i = np.arange(101)
    np.testing.assert_allclose(pos[:, 0], i * 1e-3, atol=1e-12)
    np.testing.assert_allclose(pos[:, 1], i * 1e-3, atol=1e-12)  # interpolated halfway
    np.testing.assert_allclose(quat, np.tile(q0, (101, 1)), atol=1e-12)


# -- CSV and convert ---------------------------------------------------------------------------


def write_csv(session: Session, path: Path, *, mm: bool = False, axis: bool = False) -> Path:
    """Poses as a controller would export them: t in ns, W (and T) in m or mm, q or u."""
    scale = 1.0 if mm else 1e-3
    cols = {"t": session.stamp_ns.astype(str)}
    for j, c in enumerate("xyz"):
        cols[f"w{c}"] = [repr(v) for v in (session.wrist_mm[:, j] * scale).tolist()]
    if axis:
        for j, c in enumerate("xyz"):
            cols[f"u{c}"] = [repr(v) for v in session.axis[:, j].tolist()]
    else:
        q = axis_to_quaternion(session.axis)
        for j, c in enumerate("xyzw"):
            cols[f"q{c}"] = [repr(v) for v in q[:, j].tolist()]
    for j, c in enumerate("xyz"):
        cols[f"t{c}"] = [repr(v) for v in (session.tip_mm[:, j] * scale).tolist()]
    lines = [",".join(cols)] + [",".join(row) for row in zip(*cols.values(), strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_events_csv(session: Session, path: Path) -> Path:
    rows = ["t,site"] + [f"{e.stamp_ns},{e.site}" for e in session.events]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.slow
def test_csv_round_trip_through_convert(
    first: tuple[Session, Path], reference: dict, tmp_path: Path
) -> None:
    session, _ = first
    csv = write_csv(session, tmp_path / "poses.csv")
    ev = write_events_csv(session, tmp_path / "events.csv")
    out = tmp_path / "poses.mcap"
    args = ["convert", str(csv), "--events", str(ev), "--time-unit", "ns", "-o", str(out)]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith(f"wrote {out}: {session.n_samples} samples")
    doc = analyze_json(out)
    assert_same_analysis(doc, reference)
    got = read_session(out)
    assert got.metadata["patient_id"] == "poses" and got.metadata["source"] == "clinical"
    assert got.metadata["inferred"] == "patient_id,source"


def test_csv_in_mm_and_ms_with_the_axis_columns(tmp_path: Path) -> None:
    s = small_session()
    path = write_csv(s, tmp_path / "ax.csv", mm=True, axis=True)
    text = path.read_text().splitlines()
    # the t column in ms (exact: the stamps are whole ms)
    start = int(s.stamp_ns[0])
    rows = [text[0]] + [
        ",".join([str((int(r.split(",")[0]) - start) // 1_000_000), *r.split(",")[1:]])
        for r in text[1:]
    ]
    path.write_text("\n".join(rows) + "\n")
    got = load_csv_session(path, units="mm", time_unit="ms")[0]
    np.testing.assert_array_equal(got.stamp_ns, s.stamp_ns - start)
    np.testing.assert_allclose(got.wrist_mm, s.wrist_mm, atol=1e-9)
    np.testing.assert_allclose(got.axis, s.axis, atol=1e-12)
    np.testing.assert_allclose(got.tip_mm, s.tip_mm, atol=1e-9)
    assert got.metadata["source"] == "lab"  # no events CSV: not a clinical session


@pytest.mark.slow
def test_convert_a_bag_then_open_it_as_a_session(
    first: tuple[Session, Path], tmp_path: Path
) -> None:
    path = write_bag(tmp_path / "lab.bag", "ros1", pose_streams(small_session()))
    out = tmp_path / "lab.mcap"
    res = runner.invoke(app, ["convert", str(path), "-o", str(out), "--patient-id", "L1"])
    assert res.exit_code == 0, res.output
    a, b = read_session(path), read_session(out)
    np.testing.assert_array_equal(a.wrist_mm, b.wrist_mm)
    np.testing.assert_array_equal(a.tip_mm, b.tip_mm)
    assert b.patient_id == "L1" and validate_file(out).ok


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t,wx,wy,wz,qx,qy,qz,qw\n", "holds a header and no data (line 1 only): expected one "
         "row per pose"),
        ("", "is empty: expected a header line (t, wx, wy, wz, qx, qy, qz, qw) and one row per "
         "pose"),
        ("t,wx,wz,qx,qy,qz,qw\n0,0,0,0,0,0,1\n", "line 1: missing column wy (columns found: t, "
         "wx, wz, qx, qy, qz, qw); see data_schema/README.md, CSV input"),
        ("t,wx,wy,wz,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n1,0,abc,0,0,0,0,1\n",
         "line 3, column wy: 'abc' is not a finite number"),
        ("t,wx,wy,wz,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n2,0,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n",
         "line 4: time 1 is not after line 3's 2: rows must be in strictly increasing time "
         "order"),
    ],
)  # fmt: skip
def test_bad_csv(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    res = runner.invoke(app, ["convert", str(path), "-o", str(tmp_path / "out.mcap")])
    assert res.exit_code == 1
    assert res.stderr.strip() == f"error: {path}: {message}"
    assert not (tmp_path / "out.mcap").exists()


def test_bad_events_csv_names_the_line(tmp_path: Path) -> None:
    s = small_session()
    csv = write_csv(s, tmp_path / "p.csv")
    ev = tmp_path / "ev.csv"
    ev.write_text(f"t,site\n{s.stamp_ns[10]},RBL\n{s.stamp_ns[20]},XYZ\n")
    with pytest.raises(UnknownSiteError) as err:
        load_csv_session(csv, events=ev, time_unit="ns")
    assert str(err.value).startswith(f"{ev}: line 3: ")


@pytest.mark.parametrize(
    "args",
    [["--tip-offset-mm", "1,2"], ["--tip-offset-mm", "1,nan,2"], ["--probe-axis", "z"],
     ["--probe-length-mm", "-3"], ["--time", "wall"], ["--pose-frames", "base"]],
)  # fmt: skip
def test_bad_loading_options_are_usage_errors(first: tuple[Session, Path], args: list) -> None:
    res = runner.invoke(app, ["analyze", str(first[1]), *args])
    assert res.exit_code == 2, res.output


def test_truncated_and_foreign_ros1_bags(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "cut.bag", "ros1", pose_streams(small_session(200)))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {path}: not a readable ROS 1 bag: Bag index looks damaged: ('Header could not "
        "be read from file.',)"
    )
    other = tmp_path / "notes.bag"
    other.write_text("hello")
    with pytest.raises(CorruptFileError) as err:
        read_session(other)
    assert str(err.value) == f"{other}: not a readable ROS 1 bag: File magic is invalid."


def test_truncated_file_of_a_rosbag2_mcap_folder(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "m", "mcap", pose_streams(small_session(200)))
    (mcap,) = path.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError) as err:
        read_session(path)
    assert str(err.value).startswith(f"{path}: not a readable rosbag2 folder: ")


def test_a_transform_stamped_pose_topic(tmp_path: Path) -> None:
    s = small_session()
    q = axis_to_quaternion(s.axis)
    msgs = [
        (ns, ser(transform(ns, "robot_base", "probe", p, r), ""))
        for ns, p, r in zip(
            s.stamp_ns.tolist(), (s.wrist_mm / 1000).tolist(), q.tolist(), strict=True
        )
    ]
    streams = [st for st in pose_streams(s) if st[0] != "/probe/pose"]
    streams.append(("/probe/pose", "geometry_msgs/msg/TransformStamped", msgs))
    for kind in ("ros1", "sqlite3"):
        path = write_bag(tmp_path / ("t.bag" if kind == "ros1" else "t"), kind, streams)
        got = read_session(path)
        np.testing.assert_allclose(got.wrist_mm, s.wrist_mm, atol=1e-9)
        np.testing.assert_allclose(got.axis, s.axis, atol=1e-12)
