"""PLUS sequence metafiles (tracked tools): the header's transforms read, the image data never.

The header is written here as PLUS writes it (MetaImage ``Key = Value`` lines, per-frame
``Seq_Frame####_<Tool>To<Reference>Transform``, ``...TransformStatus`` and ``...Timestamp``,
``ElementDataFile = LOCAL`` last, then the image bytes), from the recorded pointer poses of
scikit-surgerycore vendored in tests/data/pivot.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io import LoadOptions, read_session

runner = CliRunner()
SKS_OFFSET = "-14.476,395.143,-7.558"
SKS_PIVOT = np.array([-805.285, -85.448, -2112.066])
_FIXED = (
    "ObjectType = Image\nNDims = 3\nAnatomicalOrientation = RAI\nBinaryData = True\n"
    "BinaryDataByteOrderMSB = False\nCenterOfRotation = 0 0 0\nCompressedData = False\n"
    "DimSize = {dims}\nElementNumberOfChannels = 1\nElementSpacing = 1 1 1\n"
    "ElementType = MET_UCHAR\nOffset = 0 0 0\nTransformMatrix = 1 0 0 0 1 0 0 0 1\n"
    "UltrasoundImageOrientation = MF\nUltrasoundImageType = BRIGHTNESS\n"
)


@pytest.fixture(scope="module")
def poses(fixtures_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    data = np.loadtxt(
        fixtures_dir / "pivot" / "sksurgery-pivot-poses.csv", delimiter=",", skiprows=1, dtype=str
    )
    stamp_s = (data[:, 0].astype(np.int64) - data[0, 0].astype(np.int64)) / 1e9 + 100.0
    return stamp_s, data[:, 1:].astype(np.float64)


def write_plus(
    path: Path,
    stamp_s: np.ndarray,
    matrices: np.ndarray,
    *,
    status: dict | None = None,
    reference: bool = False,
    pixels: int = 4,
) -> Path:
    """A PLUS sequence metafile: one frame per pose (``status``: frame -> status text), a
    second tool (``ReferenceToTracker``) if ``reference``, ``pixels`` image bytes per frame."""
    status = status or {}
    n = stamp_s.size
    side = round(pixels**0.5)
    lines = [_FIXED.format(dims=f"{side} {side} {n}")]
    for i in range(n):
        f = f"Seq_Frame{i:04d}"
        lines.append(f"{f}_FrameNumber = {i}\n")
        lines.append(
            f"{f}_ProbeToTrackerTransform = {' '.join(repr(float(v)) for v in matrices[i])}\n"
        )
        lines.append(f"{f}_ProbeToTrackerTransformStatus = {status.get(i, 'OK')}\n")
        if reference:
            lines.append(f"{f}_ReferenceToTrackerTransform = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n")
            lines.append(f"{f}_ReferenceToTrackerTransformStatus = OK\n")
        lines.append(f"{f}_Timestamp = {float(stamp_s[i])!r}\n{f}_ImageStatus = OK\n")
    lines.append("ElementDataFile = LOCAL\n")
    # the image data, binary: never decoded (a NUL, bytes that are not UTF-8)
    path.write_bytes("".join(lines).encode() + bytes(range(256)) * (n * pixels // 256 + 1))
    return path


def test_tracked_pointer_pivot_from_a_plus_file(poses, tmp_path: Path) -> None:
    """The pointer's poses in a PLUS file, frames INVALID or MISSING among them, analysed with
    --tip-offset-mm alone: the published pivot to 0.1 mm, the skipped frames said in one line."""
    stamp_s, m = poses
    bad = m.copy()
    bad[[10, 20, 30], 3] += 500.0  # a tracker's garbage pose on the frames it flagged
    flagged = {10: "INVALID", 20: "MISSING", 30: "INVALID"}
    path = write_plus(tmp_path / "pivot.igs.mha", stamp_s, bad, status=flagged, reference=True)
    res = runner.invoke(app, ["analyze", str(path), "--json", "-", "--tip-offset-mm", SKS_OFFSET,
                              "--pose-transform", "ProbeToTracker"])  # fmt: skip
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert np.linalg.norm(np.array(doc["fulcrum_mm"]) - SKS_PIVOT) < 0.1
    assert doc["n_samples"] == 1151 - 3
    assert doc["patient_id"] == "pivot"  # PLUS's NAME.igs.mha
    assert doc["loading"]["pose_transform"] == "ProbeToTracker"
    note = (
        f"note: {path}: 3 of 1151 frames skipped, their ProbeToTrackerTransformStatus not OK "
        "(INVALID 2, MISSING 1)"
    )
    assert note in res.stderr.splitlines()
    # the same poses, read from the file and the CSV of tests/data, are the same lines
    options = LoadOptions(pose_transform="ProbeToTrackerTransform", tip_offset_mm=(0, 0, 1.0))
    session = read_session(path, options=options)
    keep = np.setdiff1d(np.arange(1151), [10, 20, 30])
    np.testing.assert_allclose(session.wrist_mm, m[keep][:, [3, 7, 11]], rtol=0, atol=1e-9)
    assert session.metadata["source"] == "lab"
    # convert writes it as a session; the note again, the counts kept in the file's metadata
    out = tmp_path / "pivot.mcap"
    res = runner.invoke(app, ["convert", str(path), "-o", str(out), "--tip-offset-mm", SKS_OFFSET,
                              "--pose-transform", "ProbeToTracker"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines()[0] == note  # then the lab session's note
    assert read_session(out).metadata["skipped_frames_status"] == "INVALID 2, MISSING 1"


def test_plus_file_transform_choice(poses, tmp_path: Path) -> None:
    stamp_s, m = poses
    path = write_plus(tmp_path / "two.mha", stamp_s[:50], m[:50], reference=True)
    res = runner.invoke(app, ["analyze", str(path), "--tip-offset-mm", SKS_OFFSET])
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {path}: holds 2 transforms (ProbeToTracker, ReferenceToTracker): choose the "
        "tool's with --pose-transform\n"
    )
    res = runner.invoke(app, ["analyze", str(path), "--pose-transform", "StylusToTracker"])
    assert res.stderr == (
        f"error: {path}: no StylusToTrackerTransform in the header; transforms found: "
        "ProbeToTracker, ReferenceToTracker\n"
    )
    one = write_plus(tmp_path / "one.mha", stamp_s[:50], m[:50])  # the only transform: default
    session = read_session(one, options=LoadOptions(tip_offset_mm=(-14.476, 395.143, -7.558)))
    assert session.n_samples == 50


def _hostile(tmp_path: Path, poses, edit) -> Path:
    stamp_s, m = poses
    path = write_plus(tmp_path / "h.mha", stamp_s[:20], m[:20])
    path.write_bytes(edit(path.read_bytes()))
    return path


@pytest.mark.parametrize(
    ("edit", "says"),
    [
        (lambda b: b[: b.index(b"Seq_Frame0007_Timestamp")],
         "ends at line 53 without ElementDataFile: not a complete PLUS sequence metafile header"),
        (lambda b: b.replace(b"Seq_Frame0003_ProbeToTrackerTransform = 0.23", b"Seq_Frame0003_"
                             b"ProbeToTrackerTransform = x.23", 1),
         "line 32: Seq_Frame0003_ProbeToTrackerTransform 'x.23"),
        (lambda b: b.replace(b" 0.0 0.0 0.0 1.0\nSeq_Frame0005_ProbeToTrackerTransformStatus",
                             b"\nSeq_Frame0005_ProbeToTrackerTransformStatus", 1),
         "numbers (a 4x4 matrix, row by row)"),
        (lambda b: b.replace(b"DimSize = 2 2 20", b"DimSize = 100000 100000 20", 1),
         "declares 200,000,000,000 bytes of image data (DimSize 100000 100000 20, MET_UCHAR) after "
         "the header, the file holds 256: truncated"),
        (lambda b: b.replace(b"DimSize = 2 2 20", b"DimSize = 2 two 20", 1),
         "line 8: DimSize '2 two 20' is not a list of whole numbers"),
        (lambda b: b.replace(b"Seq_Frame0002_Timestamp = ", b"Seq_Frame0002_Timestamp = soon", 1),
         "is not a time in seconds"),
        (lambda b: b.replace(b"Seq_Frame0002_Timestamp", b"Seq_Frame0002_Timestump", 1),
         "line 27: Seq_Frame0002_ProbeToTrackerTransform has no Seq_Frame0002_Timestamp"),
        (lambda b: b"\x89PNG\r\n\x1a\n" + b,
         "line 1 is not text: not a MetaImage header (or it ends without ElementDataFile)"),
        (lambda b: b"NDims = 3\n" + b, "line 1: a MetaImage header starts with 'ObjectType = ...'"),
        (lambda b: b"", "is empty without ElementDataFile"),
        (lambda b: b.replace(b"NDims = 3", b"NDims 3", 1), "line 2: expected 'Key = Value'"),
    ],
)  # fmt: skip
def test_hostile_plus_headers_are_one_line_errors(tmp_path: Path, poses, edit, says) -> None:
    path = _hostile(tmp_path, poses, edit)
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=LoadOptions(tip_offset_mm=(0.0, 0.0, 1.0)))
    message = str(err.value)
    assert message.startswith(f"{path}: ") and says in message, message
    assert "\n" not in message
    res = runner.invoke(app, ["analyze", str(path), "--tip-offset-mm", "0,0,1"])
    assert res.exit_code == 1
    assert res.stderr == f"error: {message}\n"


def test_a_scaled_transform_is_not_a_tool_pose(poses, tmp_path: Path) -> None:
    stamp_s, m = poses
    scaled = m[:20].copy()
    scaled[4, [0, 5, 10]] *= 0.2  # an ImageToProbe-like transform (pixel spacing)
    path = write_plus(tmp_path / "s.mha", stamp_s[:20], scaled)
    with pytest.raises(SessionFormatError) as err:
        read_session(path, options=LoadOptions(tip_offset_mm=(0.0, 0.0, 1.0)))
    assert str(err.value) == (
        f"{path}: line 37: Seq_Frame0004_ProbeToTrackerTransform: its rotation is not "
        "orthonormal (a scale?): not a rigid tool pose"
    )


def test_info_lists_the_transforms_of_a_plus_file(poses, tmp_path: Path) -> None:
    stamp_s, m = poses
    path = write_plus(tmp_path / "i.mha", stamp_s[:40], m[:40], status={3: "INVALID"},
                      reference=True)  # fmt: skip
    res = runner.invoke(app, ["info", str(path)])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert "profile:     PLUS sequence metafile (header only)" in lines
    assert f"duration:    {stamp_s[39] - stamp_s[0]:.3f} s" in lines
    listed = [ln.split() for ln in lines if ln.startswith("  (")]
    assert [(row[1], row[2]) for row in listed] == [
        ("ProbeToTrackerTransform", "40"),
        ("ReferenceToTrackerTransform", "40"),
    ]
    assert lines[lines.index("channels:    2") + 1].endswith("(39 of 40 frames OK)")
    path.write_bytes(path.read_bytes().replace(b"ElementDataFile", b"ElementDataFil"))
    res = runner.invoke(app, ["info", str(path)])
    assert res.exit_code == 1
    # without its ElementDataFile line the image bytes would be header lines: the first is not
    assert res.stderr == (
        f"error: {path}: line {15 + 7 * 40 + 2}: expected 'Key = Value', got "
        "'\\x00\\x01\\x02\\x03\\x04\\x05\\x06\\x07\\x08'\n"
    )


def test_validate_a_plus_file(poses, tmp_path: Path) -> None:
    stamp_s, m = poses
    path = write_plus(tmp_path / "v.mha", stamp_s[:40], m[:40], status={3: "INVALID"},
                      reference=True)  # fmt: skip
    res = runner.invoke(app, ["validate", str(path), "--tip-offset-mm", "0,0,1"])
    assert res.exit_code == 1
    assert res.stdout == (
        f"invalid: {path}: holds 2 transforms (ProbeToTracker, ReferenceToTracker): choose the "
        "tool's with --pose-transform\n"
    )
    res = runner.invoke(app, ["validate", str(path), "--tip-offset-mm", "0,0,1",
                              "--pose-transform", "ProbeToTracker"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith(f"ok: {path} (frame 'Tracker', not robot_base; ")
    assert "1 of 40 frames skipped, their ProbeToTrackerTransformStatus not OK (INVALID 1)" in (
        res.stdout
    )
