"""Atomic outputs: complete or absent, never half-written, and with the usual file mode."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from fulcrum_analysis._atomic import atomic_path, write_bytes_atomic, write_text_atomic
from fulcrum_analysis.io import write_session
from fulcrum_analysis.session import Session


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_finished_file_gets_the_mode_of_a_plain_open(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        write_text_atomic(tmp_path / "a.txt", "ä\n")
        with open(tmp_path / "plain.txt", "w"):
            pass
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.txt") == _mode(tmp_path / "plain.txt") == 0o640
    assert (tmp_path / "a.txt").read_bytes() == "ä\n".encode()


def test_failure_leaves_the_previous_file_and_no_temporary(tmp_path: Path) -> None:
    target = write_bytes_atomic(tmp_path / "out.bin", b"old")
    with pytest.raises(RuntimeError, match="interrupted"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_written_session_is_readable_by_others(tmp_path: Path) -> None:
    n = 3
    axis = np.tile([0.0, 1.0, 0.0], (n, 1))
    s = Session(stamp_ns=np.arange(n) + 1, wrist_mm=np.zeros((n, 3)), axis=axis,
                tip_mm=250.0 * axis, metadata={"patient_id": "P"})  # fmt: skip
    old = os.umask(0o022)
    try:
        write_session(s, tmp_path / "s.mcap")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "s.mcap") == 0o644


def test_replace_directory_swaps_whole_and_gets_the_usual_mode(tmp_path: Path) -> None:
    import tempfile

    from fulcrum_analysis._atomic import replace_directory

    target = tmp_path / "report"
    target.mkdir()
    (target / "old.txt").write_text("old")
    stage = Path(tempfile.mkdtemp(dir=tmp_path))
    (stage / "new.txt").write_text("new")
    old = os.umask(0o022)
    try:
        replace_directory(stage, target)
    finally:
        os.umask(old)
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert _mode(target) == 0o755
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]  # nothing left aside


def test_errors_name_the_target_not_the_temporary(tmp_path: Path) -> None:
    with pytest.raises(IsADirectoryError) as err:
        write_text_atomic(tmp_path, "x")
    assert err.value.filename == str(tmp_path)
    missing = tmp_path / "no-such-dir" / "out.json"
    with pytest.raises(FileNotFoundError) as err2:
        write_text_atomic(missing, "x")
    assert err2.value.filename == str(missing)
    assert "cannot write" in str(err2.value)


def _failed_only_report(out: Path) -> None:
    from fulcrum_analysis.report.cohort import write_report
    from fulcrum_analysis.report.patient import FailedSession

    write_report([FailedSession("x.mcap", "", "x.mcap: broken")], out, workers=1)


def test_a_report_removes_what_an_interrupted_run_left_beside_it(tmp_path: Path) -> None:
    out = tmp_path / "rep"
    _failed_only_report(out)
    # what a run killed during its writing or its swap leaves (tempfile.mkdtemp's names) ...
    for name in (".rep.tmp-abcd_123", ".rep.old-k2j4h5g6/previous"):
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "index.html").write_text("half")
    # ... and names that are not ours
    for name in (".rep.tmp-notours", ".other.tmp-abcd_123", "rep.tmp-abcd_123"):
        (tmp_path / name).mkdir()
    _failed_only_report(out)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".other.tmp-abcd_123", ".rep.tmp-notours", "rep", "rep.tmp-abcd_123"
    ]  # fmt: skip


def test_leftovers_of_a_run_cut_inside_the_swap_give_the_earlier_directory_back(
    tmp_path: Path,
) -> None:
    from fulcrum_analysis._atomic import remove_leftovers

    aside = tmp_path / ".rep.old-k2j4h5g6"
    (aside / "previous").mkdir(parents=True)
    (aside / "previous" / "index.html").write_text("earlier report")
    (tmp_path / ".rep.tmp-abcd_123").mkdir()  # the new one, never swapped in
    removed = remove_leftovers(tmp_path / "rep")
    assert [p.name for p in removed] == [".rep.old-k2j4h5g6", ".rep.tmp-abcd_123"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    assert (tmp_path / "rep" / "index.html").read_text() == "earlier report"


def test_a_run_waits_for_another_that_writes_the_same_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fulcrum_analysis._atomic as atomic

    monkeypatch.setattr(atomic, "LOCK_WAIT_S", 0.3)
    with atomic.staged_directory(tmp_path / "rep") as stage:
        (stage / "a.txt").write_text("first")
        with pytest.raises(BlockingIOError) as err:
            with atomic.staged_directory(tmp_path / "rep"):
                pass
    assert err.value.filename == str(tmp_path / "rep")
    assert err.value.strerror == (
        "another run is writing it (waited 0.3 s on .rep.lock); run again once it has "
        "finished, or choose another output directory"
    )
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == [
        ".fulcrum-analysis-files", "a.txt"
    ]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]  # the lock file is gone too


def test_work_directories_of_a_process_that_ended_are_removed_by_the_next_run(
    tmp_path: Path,
) -> None:
    import subprocess
    import sys

    from fulcrum_analysis._atomic import work_directory

    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                           capture_output=True, text=True, check=True)  # fmt: skip
    dead = tmp_path / f".demo.sessions-{int(ended.stdout)}-k2j4h5g6"  # a demo killed with -9
    alive = tmp_path / f".demo.sessions-{os.getppid()}-k2j4h5g6"  # a demo still running
    for d in (dead, alive):
        (d / "patient-01.mcap").parent.mkdir()
        (d / "patient-01.mcap").write_bytes(b"a session")
    with work_directory(tmp_path / "demo", "sessions") as work:
        assert work.name.startswith(f".demo.sessions-{os.getpid()}-")
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive.name, work.name])
    assert [p.name for p in tmp_path.iterdir()] == [alive.name]
