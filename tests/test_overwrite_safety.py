"""Replacing an earlier output never deletes a file the toolkit did not write (issue 9, item 13),
and a run cleans up after a killed one (item 9) and waits for a running one (item 10)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from fulcrum_analysis._pool import SerialThreadExecutor
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from tests._report_sessions import make_session

runner = CliRunner()


@pytest.mark.slow
def test_report_over_an_earlier_report_keeps_the_user_s_files_unless_force(
    tmp_path: Path,
) -> None:
    cohort = tmp_path / "cohort"
    cohort.mkdir()
    write_session(make_session("p1", n=600), cohort / "p1.mcap")
    out = tmp_path / "rep"
    args = ["report", str(cohort), "-o", str(out), "-j", "1"]
    assert runner.invoke(app, args).exit_code == 0
    (out / "notes.md").write_text("what I saw")
    (out / "nb").mkdir()
    (out / "nb" / "analysis.ipynb").write_text("{}")
    again = runner.invoke(app, args)
    assert again.exit_code == 1
    assert again.stderr == (
        f"error: {out}: holds 2 file(s) that fulcrum-analysis did not write (nb/analysis.ipynb, "
        "notes.md): replacing the directory would delete them; move them elsewhere, or pass "
        "force=True (--force) to delete them\n"
    )
    assert (out / "notes.md").read_text() == "what I saw"
    assert (out / "nb" / "analysis.ipynb").is_file()
    (out / "nb" / "analysis.ipynb").unlink()  # one left: refused still
    assert runner.invoke(app, args).exit_code == 1
    forced = runner.invoke(app, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert not (out / "notes.md").exists() and (out / "index.html").is_file()
    assert runner.invoke(app, args).exit_code == 0  # its own files only: replaced as before


def test_simulate_cohort_force_replaces_only_sessions_it_wrote(tmp_path: Path) -> None:
    out = tmp_path / "cohort"
    args = ["simulate", "cohort", str(out), "--rate-hz", "5", "-j", "1", "--force"]
    assert runner.invoke(app, [*args, "-n", "2"]).exit_code == 0
    (out / "patient-02.mcap").write_text("my notes, saved under the wrong name")
    write_session(make_session("clinical"), out / "patient-03.mcap")  # a session, not ours
    refused = runner.invoke(app, [*args, "-n", "1"])
    assert refused.exit_code == 1
    assert refused.stderr == (
        f"error: {out}: holds 2 file(s) named like the sessions of a cohort that are not "
        "sessions this simulator wrote (patient-02.mcap, patient-03.mcap; their metadata has no "
        "sim_params of fulcrum_analysis.sim.cohort.simulate_patient): refusing to replace or "
        "remove them, even with overwrite=True (--force); move them elsewhere or choose another "
        "directory\n"
    )
    assert (out / "patient-02.mcap").read_text() == "my notes, saved under the wrong name"
    assert sorted(p.name for p in out.iterdir()) == [
        "foxglove-layout.json", "patient-01.mcap", "patient-02.mcap", "patient-03.mcap"
    ]  # fmt: skip
    (out / "patient-02.mcap").unlink()
    (out / "patient-03.mcap").unlink()
    assert runner.invoke(app, [*args, "-n", "3"]).exit_code == 0
    forced = runner.invoke(app, [*args, "-n", "1"])  # its own sessions: replaced and removed
    assert forced.exit_code == 0, forced.output
    assert sorted(p.name for p in out.iterdir()) == ["foxglove-layout.json", "patient-01.mcap"]


def test_simulate_cohort_removes_what_a_killed_run_left_and_waits_for_a_running_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import fulcrum_analysis._atomic as atomic
    from fulcrum_analysis.sim.cohort import simulate_cohort
    from fulcrum_analysis.sim.procedure import ProcedureParams

    fast = ProcedureParams(rate_hz=5.0)
    out = tmp_path / "cohort"
    out.mkdir()
    # atomic_path's temporaries: of a worker killed while writing patient 2, and of another file
    (out / ".patient-02.mcap.k2j4h5g6.tmp").write_bytes(b"half a session")
    (out / ".notes.txt.k2j4h5g6.tmp").write_text("not ours")
    simulate_cohort(out, 1, procedure=fast, executor=SerialThreadExecutor())
    assert sorted(p.name for p in out.iterdir()) == [
        ".notes.txt.k2j4h5g6.tmp", "foxglove-layout.json", "patient-01.mcap"
    ]  # fmt: skip

    monkeypatch.setattr(atomic, "LOCK_WAIT_S", 0.2)
    with atomic.locked_beside(out):  # another run is writing the cohort
        with pytest.raises(BlockingIOError) as err:
            simulate_cohort(out, 1, procedure=fast, overwrite=True)
    assert f"error: {err.value.filename}: {err.value.strerror}" == (
        f"error: {out}: another run is writing it (waited 0.2 s on .cohort.lock); run again once "
        "it has finished, or choose another output directory"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cohort"]
