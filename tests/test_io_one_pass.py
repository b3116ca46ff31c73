"""Each recording is opened once and read once per command (issue 23).

The opens and the bytes read of every file under the test's folder (recordings, the URDF),
counted in-process around typer's CliRunner: ``open`` and ``io.open`` (``pathlib`` opens through
the latter), ``os.pread`` and the MCAP reader's ``mmap`` (whose whole mapping counts as read).
One pass is one open and between 0.99 and 1.05 times the file's size read: the report's SHA-256
comes from the bytes the reader reads (``io/_digest``), not from a read of its own.

Counted: an MCAP file through ``analyze``, ``validate``, ``report`` and ``report
--kinematic-sd`` (a joint log, and its URDF read once), an MCAP file the report refuses (its
``--salvage`` hint walks the open file), and a ROS 1 bag, a CSV of poses and a PLUS file
through ``analyze``, ``validate`` and ``report``.

Not counted, and why:

- a rosbag2 folder: SQLite (through apsw, in C) reads its database file itself, page by page
  in b-tree order, outside Python's ``open`` (a digest while reading would need an SQLite VFS
  of ours serving pages from a mapping, and a database shrinking while mapped would then crash
  the process: docs/design/reading.md), and rosbags reads ``metadata.yaml`` beside our own
  look at it; the report hashes the folder's files after reading them
  (``io._digest.file_sha256``: a second pass).
- an MCAP file refused in the middle of its data section (a chunk whose CRC does not match):
  the hint's salvaging walk reads again what the refused walk had read before the damage (the
  walk keeps no copy of the chunks it handed on, and the hint's counts need every chunk;
  counting them in every walk costs 20-37 % more CPU on every read, docs/design/reading.md). A
  truncated file, the common refusal (a recording cut off), is refused from its footer and its
  hint's walk is the one pass, counted here.
- the ``--kinematic-sd`` file (a few lines of YAML): read by the command to refuse a bad file
  before any session is read, then by each session's task (its constants and its noise).
"""

from __future__ import annotations

import builtins
import collections
import io
import json
import mmap
import os
import shutil
import types
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from fulcrum_analysis.io.mcap import _salvage_walk as _mcap
from tests._bags import pose_streams, write_bag
from tests._report_sessions import make_session
from tests._robots import FREE_WRIST
from tests.test_csv_loading import write_csv
from tests.test_plus import write_plus

runner = CliRunner()


class _Counts:
    def __init__(self, root: Path) -> None:
        self.root = os.path.realpath(root)
        self.opens: collections.Counter[str] = collections.Counter()
        self.read: collections.Counter[str] = collections.Counter()
        self.fds: dict[int, str] = {}

    def mine(self, path: Any) -> str | None:
        if isinstance(path, int):
            return None
        p = os.path.realpath(os.fspath(path))
        return p if p.startswith(self.root + os.sep) and os.path.isfile(p) else None


class _CountingFile:
    def __init__(self, f: Any, name: str, counts: _Counts) -> None:
        self._f, self._name, self._counts = f, name, counts

    def read(self, *a: Any) -> Any:
        b = self._f.read(*a)
        self._counts.read[self._name] += len(b)
        return b

    def readline(self, *a: Any) -> Any:
        b = self._f.readline(*a)
        self._counts.read[self._name] += len(b)
        return b

    def readinto(self, buf: Any) -> int:
        n = self._f.readinto(buf)
        self._counts.read[self._name] += n or 0
        return n

    def __iter__(self) -> Iterator[Any]:
        for line in self._f:
            self._counts.read[self._name] += len(line)
            yield line

    def __enter__(self) -> _CountingFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self._f.close()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


@contextmanager
def counting(root: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[_Counts]:
    """Count the opens and reads of the files under ``root`` inside the block."""
    counts = _Counts(root)
    real_open, real_pread, real_mmap = builtins.open, os.pread, mmap.mmap

    def open_(file: Any, mode: str = "r", *a: Any, **k: Any) -> Any:
        f = real_open(file, mode, *a, **k)
        name = counts.mine(file) if "r" in mode else None
        if name is None:
            return f
        counts.opens[name] += 1
        counts.fds[f.fileno()] = name
        return _CountingFile(f, name, counts)

    def pread(fd: int, n: int, offset: int) -> bytes:
        b = real_pread(fd, n, offset)
        if fd in counts.fds:
            counts.read[counts.fds[fd]] += len(b)
        return b

    def mmap_(fd: int, length: int, *a: Any, **k: Any) -> Any:
        m = real_mmap(fd, length, *a, **k)
        if fd in counts.fds:
            counts.read[counts.fds[fd]] += len(m)
        return m

    with monkeypatch.context() as m:
        m.setattr(builtins, "open", open_)
        m.setattr(io, "open", open_)  # pathlib's Path.open
        m.setattr(os, "pread", pread)
        shim = types.SimpleNamespace(mmap=mmap_, ACCESS_READ=mmap.ACCESS_READ)
        m.setattr(_mcap, "mmap", shim)  # the reader's own, not the module everyone uses
        yield counts


def _one_pass(counts: _Counts, *paths: Path, whole: bool = True) -> None:
    """One open and at most one pass; ``whole``: every byte read (a digest was taken)."""
    for p in paths:
        name = os.path.realpath(p)
        size = p.stat().st_size
        least = 0.99 * size if whole else 1
        assert counts.opens[name] == 1, (p.name, dict(counts.opens))
        assert least <= counts.read[name] <= 1.05 * size, (p.name, counts.read[name], size)


@pytest.fixture()
def files(tmp_path: Path) -> dict[str, Path]:
    good = tmp_path / "cohort" / "patient-01.mcap"
    good.parent.mkdir()
    write_session(make_session("patient-01", n=800, seed=1), good, chunk_size=8192)
    bad = tmp_path / "cohort" / "patient-02.mcap"
    data = good.read_bytes()
    bad.write_bytes(data[: len(data) * 2 // 3])  # no footer: refused, a salvage hint worded
    return {"good": good, "bad": bad}


def test_analyze_opens_and_reads_the_file_once(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with counting(tmp_path, monkeypatch) as counts:
        res = runner.invoke(app, ["analyze", str(files["good"])])
    assert res.exit_code == 0, res.output
    _one_pass(counts, files["good"])


def test_validate_is_one_pass(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with counting(tmp_path, monkeypatch) as counts:
        res = runner.invoke(app, ["validate", str(files["good"])])
    assert res.exit_code == 0, res.output
    assert res.output.startswith(f"ok: {files['good']}"), res.output
    _one_pass(counts, files["good"])
    # the chunks are still CRC-checked in that pass: a flipped byte inside one is found
    data = bytearray(files["good"].read_bytes())
    data[len(data) // 3] ^= 0xFF
    files["bad"].write_bytes(bytes(data))
    res = runner.invoke(app, ["validate", str(files["bad"])])
    assert res.exit_code == 1, res.output
    assert "CRC mismatch" in res.output, res.output


@pytest.mark.slow
def test_report_and_a_refused_file_are_read_once(
    files: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with counting(tmp_path, monkeypatch) as counts:
        res = runner.invoke(app, ["report", str(files["bad"].parent), "-o", str(tmp_path / "r"),
                                  "-j", "1", "--window-s", "15"])  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    (failed,) = summary["failed"]
    assert "file is truncated" in failed["error"], failed
    assert "--salvage" in failed["error"], failed
    _one_pass(counts, files["good"], files["bad"])
    # the digests are those of the files' bytes
    import hashlib

    sha = {p["file"]: p["sha256"] for p in summary["provenance"]["inputs"]}
    for f in files.values():
        assert sha[f.name] == hashlib.sha256(f.read_bytes()).hexdigest()


@pytest.mark.slow
def test_report_with_the_kinematic_budget_reads_the_joint_log_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cohort = tmp_path / "joints"
    args = ["simulate", "cohort", str(cohort), "-n", "1", "--rate-hz", "10", "--log", "joints"]
    assert runner.invoke(app, [*args, "--workers", "1"]).exit_code == 0
    log = cohort / "patient-01.mcap"
    urdf = shutil.copy(FREE_WRIST, tmp_path / "arm.urdf")
    sd = tmp_path / "sd.yaml"
    sd.write_text("encoder_offset_sd_deg: 0.1\nlink_length_sd_mm: 0.2\nencoder_noise_sd_deg: 0.1\n")
    out = tmp_path / "report"
    robot = ["--robot", str(urdf), "--base-link", "robot_base", "--probe-link", "probe_tip"]
    with counting(tmp_path, monkeypatch) as counts:
        res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "-j", "1", *robot,
                                  "--kinematic-sd", str(sd)])  # fmt: skip
    assert res.exit_code == 0, res.output
    _one_pass(counts, log, Path(urdf))
    (row,) = json.loads((out / "summary.json").read_text())["kinematic_budget"]["sessions"]
    assert row["file"] == "patient-01.mcap" and 0 < row["rms_kinematic_sd_mm"]
    with counting(tmp_path, monkeypatch) as counts:  # analyze: the same one read
        res = runner.invoke(app, ["analyze", str(log), *robot, "--kinematic-sd", str(sd)])
    assert res.exit_code == 0, res.output
    assert "kinematic budget: mean |eps|" in res.output
    _one_pass(counts, log)


@pytest.fixture()
def containers(tmp_path: Path, fixtures_dir: Path) -> dict[str, Path]:
    """A ROS 1 bag, a CSV of poses and a PLUS file, in one cohort folder."""
    (tmp_path / "bags").mkdir()  # a cohort of bags; one of lab recordings (a probe length)
    cohort = tmp_path / "lab"
    cohort.mkdir()
    session = make_session("patient-03", n=800, seed=3)
    bag = write_bag(tmp_path / "bags" / "patient-03.bag", "ros1", pose_streams(session))
    csv = write_csv(make_session("pivot", n=600, seed=4), cohort / "pivot.csv")
    data = np.loadtxt(
        fixtures_dir / "pivot" / "sksurgery-pivot-poses.csv", delimiter=",", skiprows=1, dtype=str
    )
    stamp_s = (data[:, 0].astype(np.int64) - data[0, 0].astype(np.int64)) / 1e9 + 100.0
    plus = write_plus(cohort / "pointer.mha", stamp_s, data[:, 1:].astype(np.float64),
                      pixels=4096)  # fmt: skip
    return {"bag": bag, "csv": csv, "plus": plus}


LENGTH = ["--probe-length-mm", "300"]


@pytest.mark.parametrize("kind", ["bag", "csv", "plus"])
def test_analyze_and_validate_read_other_containers_once(
    containers: dict[str, Path], kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = containers[kind]
    extra = [] if kind == "bag" else LENGTH
    for command in (["analyze", str(f), "--window-s", "4", *extra], ["validate", str(f), *extra]):
        with counting(tmp_path, monkeypatch) as counts:
            res = runner.invoke(app, command)
        assert res.exit_code == 0, (command, res.output)
        _one_pass(counts, f, whole=False)  # no digest: what is not needed is not read


@pytest.mark.slow
def test_report_reads_other_containers_once(
    containers: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hashlib

    for cohort, extra in ((tmp_path / "bags", []), (tmp_path / "lab", LENGTH)):
        out = tmp_path / f"report-{cohort.name}"
        with counting(tmp_path, monkeypatch) as counts:
            res = runner.invoke(app, ["report", str(cohort), "-o", str(out), "-j", "1",
                                      "--window-s", "4", *extra])  # fmt: skip
        assert res.exit_code == 0, res.output
        summary = json.loads((out / "summary.json").read_text())
        assert not summary["failed"], summary["failed"]
        mine = [f for f in containers.values() if f.parent == cohort]
        _one_pass(counts, *mine)
        sha = {p["file"]: p["sha256"] for p in summary["provenance"]["inputs"]}
        for f in mine:  # the digest while reading is that of the file's bytes
            assert sha[f.name] == hashlib.sha256(f.read_bytes()).hexdigest()
