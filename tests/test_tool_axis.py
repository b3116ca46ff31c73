"""Any tool axis: ``--probe-axis X,Y,Z``, the tip offset's direction as the axis, recorded pivots.

A tracked pointer's tip lies a few degrees off every axis of its marker frame; taking the nearest
frame axis puts the fulcrum centimetres off. The recorded pivot calibrations vendored in
``tests/data/pivot`` (scikit-surgerycore, LSQRRecipes) are analysed through the command line with
``--tip-offset-mm`` alone and compared with each project's published pivot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import LoadOptions, read_session
from fulcrum_analysis.io.robot import RobotSpec
from fulcrum_analysis.io.session_io import probe_axis_vector

from ._bags import pose_streams, write_bag
from .test_io_bags import small_session

runner = CliRunner()

# what the source projects' own tests assert (tests/data/README.md)
SKS_OFFSET = (-14.476, 395.143, -7.558)
SKS_PIVOT = np.array([-805.285, -85.448, -2112.066])
LSQR_OFFSET = (-17.7799, 1.1113, -156.865)
LSQR_PIVOT = np.array([146.901, -62.9689, -1042.14])
#: small_session's probe axes all pass through this point, 150 mm beyond W
PLANTED = np.array([0.0, 400.0, 0.0])


def _csv(path: Path, t: list[str], position_mm: np.ndarray, quat: np.ndarray) -> Path:
    rows = ["t,wx,wy,wz,qx,qy,qz,qw"]
    for stamp, p, q in zip(t, position_mm.tolist(), quat.tolist(), strict=True):
        rows.append(",".join([stamp, *(repr(v) for v in p), *(repr(v) for v in q)]))
    path.write_text("\n".join(rows) + "\n")
    return path


def _convert_and_analyze(tmp_path: Path, csv: Path, *options: str) -> tuple[dict, str]:
    out = tmp_path / (csv.stem + ".mcap")
    res = runner.invoke(
        app, ["convert", str(csv), "-o", str(out), "--units", "mm", "--time-unit", "ns", *options]
    )
    assert res.exit_code == 0, res.output
    doc = runner.invoke(app, ["analyze", str(out), "--json", "-"])
    assert doc.exit_code == 0, doc.output
    return json.loads(doc.stdout), res.stderr


@pytest.fixture(scope="module")
def sksurgery_csv(fixtures_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw = np.loadtxt(
        fixtures_dir / "pivot" / "sksurgery-pivot-poses.csv", delimiter=",", skiprows=1, dtype=str
    )
    m = raw[:, 1:].astype(np.float64).reshape(-1, 4, 4)
    quat = Rotation.from_matrix(m[:, :3, :3]).as_quat()
    return _csv(tmp_path_factory.mktemp("sks") / "sks.csv", list(raw[:, 0]), m[:, :3, 3], quat)


def test_recorded_pointer_pivot_with_the_tip_offset_alone(sksurgery_csv: Path, tmp_path) -> None:
    """scikit-surgerycore's pointer: the fulcrum of the lines along its calibrated tip offset is
    the published pivot to 0.1 mm; its nearest frame axis (+y, 2.4 degrees off) misses by cm."""
    doc, note = _convert_and_analyze(
        tmp_path, sksurgery_csv, "--tip-offset-mm", "-14.476,395.143,-7.558"
    )
    assert np.linalg.norm(np.array(doc["fulcrum_mm"]) - SKS_PIVOT) < 0.1
    assert "degrees off" not in note

    doc, note = _convert_and_analyze(
        tmp_path, sksurgery_csv, "--tip-offset-mm", "-14.476,395.143,-7.558", "--probe-axis", "+y"
    )
    assert np.linalg.norm(np.array(doc["fulcrum_mm"]) - SKS_PIVOT) > 10.0
    assert note.splitlines()[0] == (
        "note: --tip-offset-mm -14.476,395.143,-7.558 lies 2.37 degrees off --probe-axis +y: the "
        "fulcrum is fitted on the axis you named, the tip (and its error) is W + R offset; omit "
        "--probe-axis to fit on the offset's direction"
    )


def test_lsqrrecipes_pivot_with_the_tip_offset_alone(fixtures_dir: Path, tmp_path) -> None:
    """LSQRRecipes publishes its pivot to 1 mm a component: the fulcrum is within that."""
    data = np.loadtxt(fixtures_dir / "pivot" / "lsqrrecipes-pivot-clean.txt")
    t = [str(10**18 + i * 20_000_000) for i in range(data.shape[0])]  # the file has no times
    csv = _csv(tmp_path / "lsqr.csv", t, data[:, :3], data[:, 3:])
    doc, _ = _convert_and_analyze(tmp_path, csv, "--tip-offset-mm", ",".join(map(str, LSQR_OFFSET)))
    assert np.abs(np.array(doc["fulcrum_mm"]) - LSQR_PIVOT).max() < 1.0


def test_any_probe_axis_in_a_ros1_bag(tmp_path: Path) -> None:
    """A tool frame whose probe axis is no frame axis: --probe-axis X,Y,Z (any length), or the
    tip offset alone, recovers the planted fulcrum; the loading record says which axis."""
    session = small_session()
    tool = Rotation.from_euler("xyz", [0.3, -0.5, 0.2]).as_quat()
    axis = Rotation.from_quat(tool).inv().apply([0.0, 0.0, 1.0])  # u in the tool frame
    streams = [st for st in pose_streams(session, tool=tool) if st[0] != "/probe/tip"]
    path = write_bag(tmp_path / "tool.bag", "ros1", streams)
    offset = ",".join(repr(v) for v in (300.0 * axis).tolist())
    named = ",".join(repr(v) for v in (7.0 * axis).tolist())
    for options in (
        ["--probe-axis", named, "--tip-offset-mm", offset],
        ["--tip-offset-mm", offset],
    ):
        res = runner.invoke(app, ["analyze", str(path), "--json", "-", *options])
        assert res.exit_code == 0, res.output
        assert "note:" not in res.stderr  # the offset lies on the axis
        doc = json.loads(res.stdout)
        np.testing.assert_allclose(doc["fulcrum_mm"], PLANTED, atol=1e-6)
        np.testing.assert_allclose(doc["loading"]["probe_axis_unit"], axis, atol=1e-12)
    assert doc["loading"]["probe_axis"] is None
    assert doc["loading"]["probe_axis_from"] == "tip offset"
    got = read_session(path, options=LoadOptions(tip_offset_mm=tuple(300.0 * axis)))
    np.testing.assert_allclose(got.axis, session.axis, atol=1e-12)
    np.testing.assert_allclose(got.tip_mm, session.tip_mm, atol=1e-9)

    nearest = "+z" if abs(axis[2]) >= max(abs(axis[:2])) else "+x"
    res = runner.invoke(app, ["analyze", str(path), "--json", "-", "--probe-axis", nearest,
                              "--probe-length-mm", "300"])  # fmt: skip
    assert np.linalg.norm(np.array(json.loads(res.stdout)["fulcrum_mm"]) - PLANTED) > 10.0


def test_converted_file_records_the_axis_and_offset(tmp_path: Path) -> None:
    session = small_session()
    tool = Rotation.from_euler("xyz", [0.0, 0.1, 0.0]).as_quat()
    streams = [st for st in pose_streams(session, tool=tool) if st[0] != "/probe/tip"]
    path = write_bag(tmp_path / "tool", "sqlite3", streams)
    out = tmp_path / "tool.mcap"
    named = "-0.0998334,0,0.9950042"  # the tool's axis, 0.1 rad from +z
    res = runner.invoke(app, ["convert", str(path), "-o", str(out), "--tip-offset-mm", "0,0,300",
                              "--probe-axis", named])  # fmt: skip
    assert res.exit_code == 0, res.output
    meta = read_session(out).metadata
    assert meta["convert_probe_axis"] == named
    assert meta["convert_tip_offset_mm"] == "0.0,0.0,300.0"
    # the offset lies 5.73 degrees off the axis named: said once, in one line
    said = [ln for ln in res.stderr.splitlines() if "degrees off" in ln]
    assert len(said) == 1 and said[0].startswith("note: --tip-offset-mm 0,0,300 lies 5.73 degr")
    offset = f"{-300 * math.sin(0.1)!r},0,{300 * math.cos(0.1)!r}"
    res = runner.invoke(app, ["convert", str(path), "-o", str(out), "--tip-offset-mm", offset])
    assert res.exit_code == 0, res.output
    text = read_session(out).metadata["convert_probe_axis"]
    assert text.endswith(" (the tip offset's direction)")
    unit = [float(v) for v in text.split(" ")[0].split(",")]
    np.testing.assert_allclose(unit, [-math.sin(0.1), 0.0, math.cos(0.1)], atol=1e-15)
    # the converted file's +z is that axis: the same session as the bag read with the offset
    tip = (-300 * math.sin(0.1), 0.0, 300 * math.cos(0.1))
    again = read_session(path, options=LoadOptions(tip_offset_mm=tip))
    np.testing.assert_allclose(read_session(out).axis, again.axis, atol=1e-12)
    np.testing.assert_allclose(again.axis, session.axis, atol=1e-12)


def test_probe_axis_values() -> None:
    assert probe_axis_vector("-y") == (0.0, -1.0, 0.0)
    np.testing.assert_allclose(probe_axis_vector(" 3, 0 ,-4"), (0.6, 0.0, -0.8), atol=1e-15)
    np.testing.assert_allclose(probe_axis_vector("1e308,1e308,0"), (0.5**0.5, 0.5**0.5, 0.0))
    with pytest.raises(InvalidInputError) as err:
        probe_axis_vector("0,0,0")
    assert str(err.value) == "probe axis '0,0,0' is the zero vector: it has no direction"
    for bad in ("1,nan,0", "1,2", "z", "1,inf,0", "a,b,c"):
        with pytest.raises(InvalidInputError) as err:
            probe_axis_vector(bad)
        assert str(err.value) == (
            f"probe axis {bad!r}: expected one of +z, -z, +x, -x, +y, -y or a direction X,Y,Z "
            "(three finite numbers)"
        )
    with pytest.raises(InvalidInputError, match=r"^tip offset \(0, 0, 0\) mm: a tip on the wrist"):
        LoadOptions(tip_offset_mm=(0.0, 0.0, 0.0))
    LoadOptions(tip_offset_mm=(0.0, 0.0, 0.0), probe_axis="+z")  # a named axis needs no offset
    # with --robot the offset is from the probe link's origin, not W: no axis from it, no angle
    robot = RobotSpec("arm.urdf", "base", "probe")
    on_robot = LoadOptions(tip_offset_mm=(5.0, 0.0, 0.0), probe_axis="+z", robot=robot)
    assert on_robot.axis_offset_angle_deg() is None
    assert LoadOptions(tip_offset_mm=(5.0, 0.0, 0.0), robot=robot).probe_axis_unit() == (0, 0, 1)
    pose = LoadOptions(tip_offset_mm=(5.0, 0.0, 5.0), probe_axis="+z")
    assert pose.axis_offset_angle_deg() == pytest.approx(45.0, abs=1e-12)


@pytest.mark.parametrize(
    ("value", "says"),
    [("0,0,0", "is the zero vector"), ("1,nan,0", "three finite numbers")],
)
def test_bad_probe_axis_on_the_command_line(tmp_path: Path, value: str, says: str) -> None:
    path = write_bag(tmp_path / "s.bag", "ros1", pose_streams(small_session(50)))
    res = runner.invoke(app, ["analyze", str(path), "--probe-axis", value])
    assert res.exit_code == 2
    assert says in " ".join(res.output.split())
