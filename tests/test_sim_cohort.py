"""Cohorts: seeding, executors, files, and the ``simulate cohort`` command."""

from __future__ import annotations

import concurrent.futures
import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import InvalidInputError, SimulationError
from fulcrum_analysis.io import read_session
from fulcrum_analysis.sim.cohort import (
    patient_seeds,
    regenerate_session,
    simulate_cohort,
    simulate_patient,
)
from fulcrum_analysis.sim.procedure import ProcedureParams
from fulcrum_analysis.sites import SYSTEMATIC_SITES

FAST = ProcedureParams(
    rate_hz=10.0,
    survey_s=(10.0, 15.0),
    survey_points=3,
    move_s=(1.5, 2.5),
    pause_s=(0.5, 1.0),
    via_points=(0, 1),
    hold_s=(4.0, 6.0),
)
runner = CliRunner()


@pytest.mark.slow
def test_same_seed_same_bytes_whatever_the_executor(tmp_path: Path) -> None:
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as serial:
        a = simulate_cohort(tmp_path / "a", 3, seed=11, procedure=FAST, executor=serial)
    with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
        b = simulate_cohort(tmp_path / "b", 3, seed=11, procedure=FAST, executor=pool)
    assert [p.name for p in a] == ["patient-01.mcap", "patient-02.mcap", "patient-03.mcap"]
    assert [p.name for p in b] == [p.name for p in a]
    for pa, pb in zip(a, b, strict=True):
        assert pa.read_bytes() == pb.read_bytes()
    # patient i depends on (seed, i) only, not on the size of the cohort
    c = simulate_cohort(tmp_path / "c", 1, seed=11, procedure=FAST)
    assert c[0].read_bytes() == a[0].read_bytes()
    # and the patients of one cohort differ from each other
    assert a[0].read_bytes() != a[1].read_bytes()
    # no temporary files left behind
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == [
        "foxglove-layout.json",
        *(p.name for p in a),
    ]


def test_another_seed_gives_other_patients() -> None:
    one = simulate_patient(0, seed=1, procedure=FAST)
    two = simulate_patient(0, seed=2, procedure=FAST)
    p1, p2 = json.loads(one.metadata["sim_params"]), json.loads(two.metadata["sim_params"])
    assert p1["tissue"] != p2["tissue"] and p1["prostate"] != p2["prostate"]
    assert one.patient_id == "SYN-S1-P01" and two.patient_id == "SYN-S2-P01"
    n = min(one.n_samples, two.n_samples)
    assert np.abs(one.wrist_mm[:n] - two.wrist_mm[:n]).max() > 1.0


def test_patient_seeds_are_independent_streams() -> None:
    draws = [
        np.random.default_rng(seq).uniform(size=4) for i in range(3) for seq in patient_seeds(0, i)
    ]
    assert len({tuple(d) for d in draws}) == len(draws)
    again = np.random.default_rng(patient_seeds(0, 2)[1]).uniform(size=4)
    np.testing.assert_array_equal(again, draws[5])


@pytest.mark.slow
def test_written_sessions_read_back_with_truth(tmp_path: Path) -> None:
    (path,) = simulate_cohort(tmp_path, 1, seed=4, procedure=FAST)
    direct = simulate_patient(0, seed=4, procedure=FAST)
    back = read_session(path, truth=True)
    np.testing.assert_array_equal(back.stamp_ns, direct.stamp_ns)
    np.testing.assert_allclose(back.wrist_mm, direct.wrist_mm, atol=1e-9)
    np.testing.assert_allclose(back.tip_mm, direct.tip_mm, atol=1e-9)
    np.testing.assert_allclose(back.axis, direct.axis, atol=1e-9)
    assert back.events == direct.events
    assert set(back.truth) == {"fulcrum", "anal_rest", "tip", "locked"}
    np.testing.assert_allclose(
        back.truth["fulcrum"].values, direct.truth["fulcrum"].values, atol=1e-9
    )
    # the robot's mode: locked (1) at every core, free (0) at the start
    locked = back.truth["locked"]
    np.testing.assert_array_equal(locked.values, direct.truth["locked"].values)
    at = np.searchsorted(locked.stamp_ns, [e.stamp_ns for e in back.events])
    assert locked.values[0, 0] == 0.0 and (locked.values[at - 1, 0] == 1.0).all()
    assert dict(back.metadata) == dict(direct.metadata)


def test_cohort_arguments_are_checked(tmp_path: Path) -> None:
    with pytest.raises(SimulationError, match=re.escape("n_patients: expected an integer >= 1")):
        simulate_cohort(tmp_path, 0)
    with pytest.raises(SimulationError, match=re.escape("seed: expected an integer >= 0, got -1")):
        simulate_cohort(tmp_path, 1, seed=-1)
    assert list(tmp_path.iterdir()) == []


def test_cli_simulate_cohort(tmp_path: Path) -> None:
    out = tmp_path / "cohort"
    result = runner.invoke(
        app,
        ["simulate", "cohort", str(out), "--patients", "2", "--seed", "3", "--rate-hz", "5",
         "--workers", "1"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[:2] == [str(out / "patient-01.mcap"), str(out / "patient-02.mcap")]
    assert lines[2].startswith(f"wrote 2 session(s) (seed 3) to {out} in ")
    s = read_session(out / "patient-02.mcap")
    assert s.patient_id == "SYN-S3-P02"
    assert [e.site for e in s.events] == [*SYSTEMATIC_SITES, "T1", "T2", "T3"]
    assert s.metadata["sample_rate_hz"] == "5"
    assert 10 * 60 <= s.duration_s <= 25 * 60


def test_cli_simulate_cohort_bad_input(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("x")
    result = runner.invoke(app, ["simulate", "cohort", str(blocker), "--patients", "1"])
    assert result.exit_code == 1
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"error: {blocker}: ") and "Traceback" not in result.output
    assert blocker.read_text() == "x"
    usage = runner.invoke(app, ["simulate", "cohort", str(tmp_path / "x"), "--patients", "0"])
    assert usage.exit_code == 2
    assert not (tmp_path / "x").exists()


class _NoWork(concurrent.futures.Executor):
    """An executor that fails the test if any simulation is submitted to it."""

    def submit(self, *args: object, **kwargs: object) -> concurrent.futures.Future[object]:
        raise AssertionError("simulation started although the output directory is refused")


def _refused(directory: Path, listing: str, n: int) -> str:
    return (
        f"{directory}: already holds {n} .mcap file(s) ({listing}): refusing to overwrite them or "
        "mix a new cohort with them; choose a new or empty directory, or pass overwrite=True "
        "(--force) to replace the patient-NN.mcap files of an earlier run"
    )


def test_cohort_refuses_a_directory_holding_sessions_before_simulating(tmp_path: Path) -> None:
    (tmp_path / "recording.MCAP").write_bytes(b"a real recording")
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InvalidInputError) as err:
        simulate_cohort(tmp_path, 2, seed=1, procedure=FAST, executor=_NoWork())
    assert str(err.value) == _refused(tmp_path, "recording.MCAP", 1)
    assert (tmp_path / "recording.MCAP").read_bytes() == b"a real recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", "recording.MCAP"]
    for i in range(1, 5):
        (tmp_path / f"patient-{i:02d}.mcap").write_bytes(b"earlier")
    with pytest.raises(InvalidInputError) as err:
        simulate_cohort(tmp_path, 2, seed=1, procedure=FAST, executor=_NoWork())
    assert str(err.value) == _refused(
        tmp_path, "patient-01.mcap, patient-02.mcap, patient-03.mcap, ... (5 in all)", 5
    )
    assert all((tmp_path / f"patient-{i:02d}.mcap").read_bytes() == b"earlier" for i in (1, 4))


@pytest.mark.slow
def test_cohort_in_a_directory_without_sessions_is_written(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "sub.mcap").mkdir()  # not a session file: report does not read it either
    (path,) = simulate_cohort(tmp_path, 1, seed=4, procedure=FAST)
    assert path == tmp_path / "patient-01.mcap"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "foxglove-layout.json",
        "notes.txt",
        "patient-01.mcap",
        "sub.mcap",
    ]


def test_cohort_overwrite_removes_only_the_earlier_run_s_extra_patients(tmp_path: Path) -> None:
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as serial:
        simulate_cohort(tmp_path, 3, seed=1, procedure=FAST, executor=serial)
    (tmp_path / "recording.mcap").write_bytes(b"a real recording")
    (tmp_path / "patient-smith.mcap").write_bytes(b"not a name of the simulator")
    (tmp_path / "notes.txt").write_text("mine")
    # a failed run removes nothing it did not rewrite
    with pytest.raises(AssertionError, match="simulation started"):
        simulate_cohort(tmp_path, 2, seed=2, procedure=FAST, executor=_NoWork(), overwrite=True)
    assert (tmp_path / "patient-03.mcap").is_file()
    removed: list[Path] = []
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as serial:
        paths = simulate_cohort(
            tmp_path, 2, seed=2, procedure=FAST, executor=serial, overwrite=True,
            on_remove=removed.append,
        )  # fmt: skip
    assert removed == [tmp_path / "patient-03.mcap"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "foxglove-layout.json", "notes.txt", "patient-01.mcap", "patient-02.mcap",
        "patient-smith.mcap", "recording.mcap",
    ]  # fmt: skip
    assert [read_session(p).patient_id for p in paths] == ["SYN-S2-P01", "SYN-S2-P02"]
    assert (tmp_path / "recording.mcap").read_bytes() == b"a real recording"
    assert (tmp_path / "patient-smith.mcap").read_bytes() == b"not a name of the simulator"


def test_cohort_refuses_a_file_as_output_directory(tmp_path: Path) -> None:
    afile = tmp_path / "some-file.mcap"
    afile.write_bytes(b"a real recording")
    message = (
        f"{afile}: exists and is not a directory: the cohort is written as patient-01.mcap ... "
        "into a directory; give the path of a new or empty directory"
    )
    with pytest.raises(InvalidInputError) as err:
        simulate_cohort(afile, 1, procedure=FAST, executor=_NoWork())
    assert str(err.value) == message
    result = runner.invoke(app, ["simulate", "cohort", str(afile), "--patients", "1"])
    assert result.exit_code == 1
    assert result.stderr == f"error: {message}\n"
    assert afile.read_bytes() == b"a real recording"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["some-file.mcap"]


def test_cli_simulate_cohort_refuses_sessions_unless_force(tmp_path: Path) -> None:
    out = tmp_path / "cohort"
    args = ["simulate", "cohort", str(out), "--seed", "3", "--rate-hz", "5", "--workers", "1"]
    first = runner.invoke(app, [*args, "--patients", "2"])
    assert first.exit_code == 0, first.output
    before = (out / "patient-01.mcap").read_bytes()
    again = runner.invoke(app, [*args, "--patients", "1", "--seed", "4"])
    assert again.exit_code == 1
    assert again.stderr == ("error: " + _refused(out, "patient-01.mcap, patient-02.mcap", 2) + "\n")
    assert (out / "patient-01.mcap").read_bytes() == before
    (out / "recording.mcap").write_bytes(b"a real recording")
    forced = runner.invoke(app, [*args, "--patients", "1", "--seed", "4", "--force"])
    assert forced.exit_code == 0, forced.output
    lines = forced.stdout.splitlines()
    assert lines[:2] == [
        str(out / "patient-01.mcap"),
        f"removed {out / 'patient-02.mcap'} (left by an earlier, larger run)",
    ]
    assert lines[2].startswith(f"wrote 1 session(s) (seed 4) to {out} in ")
    assert forced.stderr == (
        f"note: {out} also holds 1 .mcap file(s) not written by this run (recording.mcap): "
        f"`fulcrum-analysis report {out}` would include them\n"
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "foxglove-layout.json",
        "patient-01.mcap",
        "recording.mcap",
    ]
    assert read_session(out / "patient-01.mcap").patient_id == "SYN-S4-P01"


def test_simulate_app_is_importable_for_other_commands() -> None:
    from fulcrum_analysis.cli.simulate import simulate_app

    names = {c.name for c in simulate_app.registered_commands}
    assert "cohort" in names


def test_regenerate_session_from_metadata() -> None:
    original = simulate_patient(1, seed=6, procedure=FAST, rectal_support=False)
    again = regenerate_session(original.metadata)
    np.testing.assert_array_equal(again.wrist_mm, original.wrist_mm)
    np.testing.assert_array_equal(again.tip_mm, original.tip_mm)
    assert again.events == original.events
    assert len(again.truth["fulcrum"].values) == len(original.truth["fulcrum"].values)
    with pytest.raises(SimulationError, match=r"metadata: expected the sim_params of"):
        regenerate_session({"patient_id": "x"})
    meta = dict(original.metadata)
    params = json.loads(meta["sim_params"])
    params["sim_version"] = "0"
    meta["sim_params"] = json.dumps(params)
    with pytest.raises(SimulationError, match=r"version 0; this is .* version 1"):
        regenerate_session(meta)
