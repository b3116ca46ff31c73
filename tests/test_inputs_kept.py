"""No output replaces or enters an input, under any name (issue 22, inputs destroyed).

Every file a command reads is an input: a recording file or folder and each of the folder's
members, a URDF, an events CSV, a --kinematic-sd file. Each refusal is one line, exit 1, and
every input keeps its bytes (digests before and after).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from tests._bags import pose_streams, write_bag
from tests.test_io_fuzz import small_session

runner = CliRunner()
KEEP = "(inputs are never modified)"


def digests(*paths: Path) -> dict[str, str]:
    """The sha256 of every file under ``paths``."""
    out: dict[str, str] = {}
    for path in paths:
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        out |= {str(f): hashlib.sha256(f.read_bytes()).hexdigest() for f in files}
    return out


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("kept")
    streams = pose_streams(small_session())
    return {kind: write_bag(base / kind, kind, streams) for kind in ("sqlite3", "mcap")}


def inside(out: Path, folder: Path) -> str:
    return (
        f"error: {out}: is inside the input folder {folder}; choose an output outside it {KEEP}\n"
    )


def refused(args: list[str], *inputs: Path) -> str:
    before = digests(*inputs)
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    assert digests(*inputs) == before
    assert result.stdout == ""
    return result.stderr


@pytest.mark.parametrize("member", ["metadata.yaml", "sqlite3.db3"])
def test_analyze_json_onto_a_member_of_the_bag_is_refused(
    bags: dict[str, Path], member: str
) -> None:
    bag = bags["sqlite3"]
    out = bag / member
    assert out.is_file()
    err = refused(["analyze", str(bag), "--json", str(out)], bag)
    assert err == inside(out, bag)


def test_replay_csv_and_convert_into_the_bag_are_refused(bags: dict[str, Path]) -> None:
    bag = bags["sqlite3"]
    out = bag / "sqlite3.db3"
    err = refused(["replay", str(bag), "--csv", str(out)], bag)
    assert err == inside(out, bag)
    mcap_bag = bags["mcap"]
    data = mcap_bag / "mcap.mcap"
    assert data.is_file()
    err = refused(["convert", str(mcap_bag), "-o", str(data)], mcap_bag)
    assert err == (inside(data, mcap_bag))
    new = mcap_bag / "new.json"  # a new file in the folder enters the recording: refused too
    err = refused(["analyze", str(mcap_bag), "--json", str(new)], mcap_bag)
    assert err == (inside(new, mcap_bag))
    assert not new.exists()


def test_symlinks_and_hard_links_to_inputs_are_refused(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    bag = bags["sqlite3"]
    via_link = tmp_path / "alias"
    via_link.symlink_to(bag)  # the folder under another name
    out = via_link / "metadata.yaml"
    err = refused(["analyze", str(bag), "--json", str(out)], bag)
    assert err == inside(out, bag)
    hard = tmp_path / "out.json"
    os.link(bag / "sqlite3.db3", hard)  # the database under a second name, outside the folder
    err = refused(["analyze", str(bag), "--json", str(hard)], bag)
    assert err == (
        f"error: {hard}: is the input file {bag / 'sqlite3.db3'} (the same file under another "
        f"name); choose another output {KEEP}\n"
    )
    session = tmp_path / "s.mcap"
    assert runner.invoke(app, ["convert", str(bag), "-o", str(session)]).exit_code == 0
    sym = tmp_path / "s-link.json"
    sym.symlink_to(session)
    err = refused(["analyze", str(session), "--json", str(sym)], session)
    assert err == f"error: {sym}: is the input file {session}; choose another output {KEEP}\n"
    hard2 = tmp_path / "s-hard.csv"
    os.link(session, hard2)
    err = refused(["replay", str(session), "--csv", str(hard2)], session)
    assert err == f"error: {hard2}: is the input file {session}; choose another output {KEEP}\n"


def test_the_robot_model_events_and_budget_files_are_inputs(tmp_path: Path) -> None:
    from tests._robots import FREE_WRIST

    urdf = tmp_path / "robot.urdf"
    urdf.write_bytes(FREE_WRIST.read_bytes())
    session = tmp_path / "s.mcap"
    write_session(small_session(), session)
    robot = ["--robot", str(urdf), "--base-link", "robot_base", "--probe-link", "probe_tip"]
    err = refused(["analyze", str(session), *robot, "--json", str(urdf)], urdf, session)
    assert err == f"error: {urdf}: is the input file; choose another output {KEEP}\n"
    err = refused(["replay", str(session), *robot, "--csv", str(urdf)], urdf, session)
    assert err == f"error: {urdf}: is the input file; choose another output {KEEP}\n"
    sd = tmp_path / "sd.yaml"
    sd.write_text("encoder_offset_sd_deg: 0.01\n")
    err = refused(
        ["analyze", str(session), *robot, "--kinematic-sd", str(sd), "--json", str(sd)], sd
    )
    assert err == f"error: {sd}: is the input file; choose another output {KEEP}\n"
    csv = tmp_path / "poses.csv"
    csv.write_text("t,wx,wy,wz,ux,uy,uz\n")
    events = tmp_path / "events.csv"
    events.write_text("t,site\n")
    err = refused(["convert", str(csv), "--events", str(events), "-o", str(events)], events, csv)
    assert err == f"error: {events}: is the input file; choose another output {KEEP}\n"


def test_a_report_may_sit_beside_the_sessions_but_not_replace_them(tmp_path: Path) -> None:
    cohort = tmp_path / "cohort"
    cohort.mkdir()
    write_session(small_session(), cohort / "p1.mcap")
    # the cohort inside the report directory: --force would delete it with the old report
    err = refused(["report", str(cohort), "-o", str(tmp_path), "--force"], cohort)
    assert err == (
        f"error: {tmp_path}: holds the input session {cohort / 'p1.mcap'}; replacing the report "
        "would delete it: choose an output directory outside the sessions' folder\n"
    )
    err = refused(["report", str(cohort), "-o", str(cohort), "--force"], cohort)
    assert err == f"error: {cohort}: is the input folder; choose another output {KEEP}\n"
    beside = runner.invoke(app, ["report", str(cohort), "-o", str(cohort / "rep"), "-j", "1"])
    assert beside.exit_code == 0, beside.output
