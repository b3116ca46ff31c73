"""Damaged files: whatever the damage, the loader returns a Session or a FulcrumAnalysisError."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from fulcrum_analysis.errors import FulcrumAnalysisError
from fulcrum_analysis.io import (
    _cdr,
    _schemas,
    check_metadata,
    describe_file,
    read_session,
    validate_file,
    write_session,
)
from fulcrum_analysis.session import BiopsyEvent, Session


def small_session() -> Session:
    n = 60
    rng = np.random.default_rng(9)
    stamp = 10**9 + np.arange(n, dtype=np.int64) * 10**6
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = rng.normal(size=(n, 3))
    return Session(
        stamp,
        wrist,
        axis,
        wrist + 250 * axis,
        events=(BiopsyEvent(int(stamp[3]), "LBL"),),
        metadata={"patient_id": "F", "source": "lab", "probe_length_m": "0.25"},
    )


def crcless_file(path: Path) -> Path:
    """The same session through the mcap Writer without any CRC: damage goes unnoticed by CRCs."""
    s = small_session()
    q = np.tile([0.0, 0.0, 0.0, 1.0], (s.n_samples, 1))
    pose = _cdr.encode_pose_stamped(s.stamp_ns, s.wrist_mm / 1000, q, "robot_base")
    with path.open("wb") as f:
        w = McapWriter(f, chunk_size=1500, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile="ros2", library="fuzz")
        sid = w.register_schema(
            _schemas.POSE_STAMPED, "ros2msg", _schemas.full_text(_schemas.POSE_STAMPED).encode()
        )
        cid = w.register_channel("/probe/pose", "cdr", sid)
        for i, t in enumerate(s.stamp_ns.tolist()):
            w.add_message(cid, log_time=t, data=pose[i].tobytes(), publish_time=t, sequence=i)
        w.add_metadata("fulcrum_analysis.session", dict(s.metadata))
        w.finish()
    return path


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["ours", "crcless"])
def test_random_damage_never_escapes_as_another_exception(tmp_path: Path, kind: str) -> None:
    good = tmp_path / "good.mcap"
    if kind == "ours":
        write_session(small_session(), good, compression="none", chunk_size=1500)
    else:
        crcless_file(good)
    data = good.read_bytes()
    rng = np.random.default_rng(123)
    bad = tmp_path / "bad.mcap"
    outcomes = {"read": 0, "refused": 0}
    for trial in range(150):
        damaged = bytearray(data)
        if trial % 3 == 0:  # flip a few bytes
            for at in rng.integers(8, len(data), size=int(rng.integers(1, 4))):
                damaged[int(at)] ^= int(rng.integers(1, 256))
        elif trial % 3 == 1:  # overwrite 8 bytes with 0xFF (huge lengths)
            at = int(rng.integers(8, len(data) - 8))
            damaged[at : at + 8] = b"\xff" * 8
        else:  # cut out a slice
            at = int(rng.integers(8, len(data) - 8))
            del damaged[at : at + int(rng.integers(1, 40))]
        bad.write_bytes(bytes(damaged))
        refusal: str | None = None
        try:
            session = read_session(bad)
            outcomes["read"] += 1
        except FulcrumAnalysisError as err:
            assert "\n" not in str(err) and str(err).startswith(f"{bad}: ")
            outcomes["refused"] += 1
            refusal = err.message
        try:
            describe_file(bad)
        except FulcrumAnalysisError:
            pass
        # validate agrees with the loader: what read_session refuses is invalid (validate
        # checks every chunk first, so it may name another damage); what it reads is invalid
        # only for its metadata record (damaged values)
        result = validate_file(bad)
        if refusal is not None:
            assert not result.ok and result.problems
        else:
            assert set(result.problems) <= set(check_metadata(dict(session.metadata)))
    assert outcomes["refused"] > 50


@pytest.mark.slow
def test_seeded_fuzzing_of_several_sessions(tmp_path: Path) -> None:
    """20,000 mutants (bit flips, insertions, deletions, truncations, forged lengths,
    duplicated ranges, splices) of five valid sessions: each is read or refused with a
    FulcrumAnalysisError, nothing else (warnings are errors here). benchmarks/fuzz_loader.py
    runs the same for longer and prints times and memory."""
    from tests._fuzz import fuzz

    stats = fuzz(tmp_path, seed=2026, inputs=20_000)
    assert stats.inputs == 20_000
    assert set(stats.outcomes) <= {"read", "CorruptFileError", "SessionFormatError",
                                   "UnknownSiteError", "MissingFileError"}  # fmt: skip
    assert stats.outcomes["read"] > 200  # mutants that keep a session (a flipped pose bit)
    assert stats.outcomes["CorruptFileError"] > 10_000


@pytest.mark.parametrize("fmt", ["ros1", "rosbag2", "urdf", "csv"])
def test_seeded_fuzzing_of_the_other_formats(tmp_path: Path, fmt: str) -> None:
    """Forty mutants (byte flips, truncations, deletions, duplicated spans; in a rosbag2 folder
    of metadata.yaml or the db file) of a ROS 1 bag, a rosbag2 sqlite3 folder (both by
    rosbags' writers), the bundled robot model and a CSV of poses: each loads or is a one-line
    FulcrumAnalysisError, never another exception (issue 22). benchmarks/fuzz_loader.py
    ``--formats`` prints the counts by outcome."""
    from tests._fuzz_formats import fuzz_format

    stats = fuzz_format(fmt, tmp_path, seed=22, inputs=40)
    assert stats.crashes == []
    assert stats.inputs == 40 and "crash" not in stats.outcomes
    refused = stats.inputs - stats.outcomes["loaded"]
    assert refused >= 20, stats.outcomes  # most mutants are damage the loader names
