"""--salvage: the complete chunks of a damaged recording, and what was lost (issue 9 item 3)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io import LoadOptions, describe_file, read_session, validate_file
from fulcrum_analysis.io.mcap import McapReader, Op
from fulcrum_analysis.report.patient import PatientOptions, PatientResult, analyze_patient
from tests.test_io_fuzz import small_session
from tests.test_io_hostile import chunked

runner = CliRunner()


def damaged(tmp_path: Path, how: str) -> tuple[Path, list[int], bytes]:
    """A copy of the chunked session, damaged in its third chunk (or cut inside its fourth)."""
    data, offsets = chunked(tmp_path)
    at = offsets[2] + 60  # inside the third chunk's records
    if how == "cut":
        bad = data[: offsets[3] + 30]
    elif how == "flip":
        bad = data[:at] + bytes([data[at] ^ 0xFF]) + data[at + 1 :]
    elif how == "missing-byte":
        bad = data[:at] + data[at + 1 :]
    else:  # a stray DataEnd over the start of the third chunk
        bad = data[: offsets[2]] + struct.pack("<BQI", Op.DATA_END, 4, 0) + data[offsets[2] + 13 :]
    path = tmp_path / f"{how}.mcap"
    path.write_bytes(bad)
    return path, offsets, data


def chunk_stamps(data: bytes, offsets: list[int], k: int) -> tuple[int, int]:
    """Log-time range of chunk k of the good file (its header)."""
    return struct.unpack_from("<QQ", data, offsets[k] + 9)


@pytest.mark.parametrize("how", ["flip", "missing-byte", "stray-data-end"])
def test_salvage_reads_every_complete_chunk_around_a_damaged_one(tmp_path: Path, how: str) -> None:
    path, offsets, data = damaged(tmp_path, how)
    with pytest.raises(
        CorruptFileError, match="; --salvage would recover 7 complete chunks of 8: "
    ):
        read_session(path)
    s = read_session(path, salvage=True)
    ref = small_session()
    t0, t1 = chunk_stamps(data, offsets, 2)
    keep = (ref.stamp_ns < t0) | (ref.stamp_ns > t1)
    # planted truth: exactly the samples outside the lost chunk, unchanged
    np.testing.assert_array_equal(s.stamp_ns, ref.stamp_ns[keep])
    np.testing.assert_allclose(s.wrist_mm, ref.wrist_mm[keep], atol=1e-9)
    assert s.events == ref.events
    rep = s.salvage
    assert rep is not None and rep.lost_anything
    assert (rep.chunks_read, rep.chunks_lost) == (7, 1)
    assert rep.lost_ns == ((t0, t1),)
    lost_s = f"{(t0 - ref.start_ns) * 1e-9:.3f} to {(t1 - ref.start_ns) * 1e-9:.3f} s"
    listed = "" if how == "missing-byte" else f" of {ref.n_samples}"  # the summary is unusable
    assert rep.summary().startswith(
        f"recovered 7 of 8 chunks, {int(keep.sum())}{listed} pose samples (0 to "
        f"{ref.duration_s:.3f} s), 1 biopsy events; lost 1 chunk"
    )
    assert f"(log time {lost_s}); first damage: " in rep.summary()


def test_salvage_of_a_cut_recording_says_where_it_ends(tmp_path: Path) -> None:
    path, offsets, data = damaged(tmp_path, "cut")
    ref = small_session()
    t0, t1 = chunk_stamps(data, offsets, 3)
    s = read_session(path, salvage=True)
    keep = ref.stamp_ns < t0
    np.testing.assert_array_equal(s.stamp_ns, ref.stamp_ns[keep])
    assert s.metadata["patient_id"] == "F"
    assert s.salvage is not None
    assert s.salvage.summary() == (
        f"recovered 3 of 4 chunks, {int(keep.sum())} pose samples (0 to "
        f"{(ref.stamp_ns[keep][-1] - ref.start_ns) * 1e-9:.3f} s), 1 biopsy events; lost 1 "
        f"chunk, {len(path.read_bytes()) - offsets[3]} damaged bytes (log time "
        f"{(t0 - ref.start_ns) * 1e-9:.3f} to {(t1 - ref.start_ns) * 1e-9:.3f} s); first "
        "damage: file is truncated (or was not closed by its writer): no MCAP footer and "
        "closing magic at the end"
    )


def test_an_intact_file_salvaged_loses_nothing(tmp_path: Path) -> None:
    _, offsets = chunked(tmp_path)
    s = read_session(tmp_path / "good.mcap", salvage=True)
    assert s.salvage is not None and not s.salvage.lost_anything
    assert s.salvage.summary() == (
        f"recovered {len(offsets)} chunks, 60 pose samples (0 to 0.059 s), 1 biopsy events; "
        "nothing lost"
    )
    assert validate_file(tmp_path / "good.mcap", options=LoadOptions(salvage=True)).notes == ()


def test_salvage_on_the_command_line(tmp_path: Path) -> None:
    path, _, _ = damaged(tmp_path, "flip")
    refused = runner.invoke(app, ["validate", str(path)])
    assert refused.exit_code == 1
    assert "; --salvage would recover 7 complete chunks of 8: 106 messages" in refused.stdout
    assert "mcap recover" not in refused.stdout
    ok = runner.invoke(app, ["validate", "--salvage", str(path)])
    assert ok.exit_code == 0, ok.stdout
    expected = validate_file(path, options=LoadOptions(salvage=True))
    assert ok.stdout == f"ok: {path} ({expected.notes[0]})\n"
    assert expected.notes[0].startswith("salvaged: recovered 7 of 8 chunks, 52 of 60 pose ")
    info = runner.invoke(app, ["info", "--salvage", str(path)])
    assert info.exit_code == 0
    assert "salvage:     7 chunks read, 1 lost, 0 damaged bytes skipped\n" in info.stdout
    with McapReader(path, salvage=True) as r:
        lost = r.scan().salvage
    assert lost is not None
    assert f"  lost chunk at offset {lost.lost_chunks[0].offset}: chunk at offset " in info.stdout
    assert describe_file(path, salvage=True).message_count == 106
    res = runner.invoke(app, ["analyze", "--salvage", str(path)])
    assert res.exit_code == 0, res.output
    report = read_session(path, salvage=True).salvage
    assert report is not None
    assert f"salvage: {path}: {report.summary()}\n" in res.stderr


def test_report_notes_what_a_salvaged_session_lost(tmp_path: Path) -> None:
    path, _, _ = damaged(tmp_path, "flip")
    refused = analyze_patient(path, PatientOptions(window_s=None))
    assert not isinstance(refused, PatientResult)
    assert "--salvage would recover 7 complete chunks of 8" in refused.error
    res = analyze_patient(path, PatientOptions(window_s=None, load=LoadOptions(salvage=True)))
    assert isinstance(res, PatientResult)
    report = read_session(path, salvage=True).salvage
    assert report is not None
    assert f"salvaged: {report.summary()}" in res.notes
