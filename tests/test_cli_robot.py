"""The joint-space options on the command line: simulate --log joints, --robot, --kinematic-sd."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import jsonschema
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from tests._robots import FREE_WRIST

runner = CliRunner()
ROBOT_ARGS = [
    "--robot",
    str(FREE_WRIST),
    "--base-link",
    "robot_base",
    "--probe-link",
    "probe_tip",
]


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("cli-robot")
    out = {}
    for log in ("poses", "joints"):
        args = ["simulate", "cohort", str(base / log), "-n", "1", "--rate-hz", "10"]
        result = runner.invoke(app, [*args, "--log", log, "--workers", "1"])
        assert result.exit_code == 0, result.output
        out[log] = base / log / "patient-01.mcap"
    sd = base / "sd.yaml"
    sd.write_text("encoder_offset_sd_deg: 0.1\nlink_length_sd_mm: 0.2\nencoder_noise_sd_deg: 0.1\n")
    out["sd"] = sd
    return out


def test_analyze_joint_log_equals_pose_file(
    cohort: dict[str, Path], tmp_path: Path, repo_dir: Path
) -> None:
    pose_json, joint_json = tmp_path / "pose.json", tmp_path / "joint.json"
    result = runner.invoke(app, ["analyze", str(cohort["poses"]), "--json", str(pose_json)])
    assert result.exit_code == 0, result.output
    args = ["analyze", str(cohort["joints"]), *ROBOT_ARGS, "--json", str(joint_json)]
    result = runner.invoke(app, [*args, "--kinematic-sd", str(cohort["sd"])])
    assert result.exit_code == 0, result.output
    assert "kinematic budget: mean |eps|" in result.output
    noise = json.loads(joint_json.read_text())["kinematic_budget"]["rms_encoder_noise_sd_mm"]
    assert f"per-sample encoder noise {noise:.3f} mm rms of it (" in " ".join(result.output.split())
    assert (
        "the budget covers constant joint offsets (encoder zeros), link lengths, per-sample "
        "encoder noise (independent from sample to sample), as the sd file states them; not "
        "joint compliance and backlash" in " ".join(result.output.split())
    )
    pose, joint = json.loads(pose_json.read_text()), json.loads(joint_json.read_text())
    schema = json.loads((repo_dir / "data_schema" / "analyze-output.schema.json").read_text())
    jsonschema.validate(joint, schema, cls=jsonschema.Draft202012Validator)
    for a, b in zip(joint["fulcrum_mm"], pose["fulcrum_mm"], strict=True):
        assert abs(a - b) < 1e-6
    for a, b in zip(joint["sites"], pose["sites"], strict=True):
        assert a["site"] == b["site"]
        assert max(abs(x - y) for x, y in zip(a["error_mm"], b["error_mm"], strict=True)) < 1e-6
    budget = joint["kinematic_budget"]
    assert [s["site"] for s in budget["sites"]] == [s["site"] for s in pose["sites"]]
    assert 0 < budget["rms_kinematic_sd_mm"] < budget["mean_error_norm_mm"]
    # 0.1 deg of per-sample noise on the wrist encoders: most of the kinematic part
    assert 0.1 < budget["rms_encoder_noise_sd_mm"] <= budget["rms_kinematic_sd_mm"]
    for s in budget["sites"]:
        assert s["kinematic_sd_mm"] ** 2 == pytest.approx(
            s["parameter_sd_mm"] ** 2 + s["encoder_noise_sd_mm"] ** 2
        )
    assert joint["loading"]["robot"]["probe_link"] == "probe_tip"


def test_robot_free_wrist_is_the_bundled_example_with_its_links(
    cohort: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--robot free-wrist`` works from any folder (no source tree): the bundled URDF and its
    links, the same analysis as the URDF named by path."""
    named, bundled = tmp_path / "named.json", tmp_path / "bundled.json"
    args = ["analyze", str(cohort["joints"]), "--json"]
    assert runner.invoke(app, [*args, str(named), *ROBOT_ARGS]).exit_code == 0
    monkeypatch.chdir(tmp_path)  # no data_schema/ here
    result = runner.invoke(app, [*args, str(bundled), "--robot", "free-wrist"])
    assert result.exit_code == 0, result.output
    a, b = json.loads(named.read_text()), json.loads(bundled.read_text())
    assert a["fulcrum_mm"] == b["fulcrum_mm"] and a["sites"] == b["sites"]
    assert b["loading"]["robot"]["base_link"] == "robot_base"
    assert b["loading"]["robot"]["probe_link"] == "probe_tip"
    (tmp_path / "free-wrist").write_text("<robot/>")  # a file of that name is the user's model
    result = runner.invoke(app, [*args, "-", "--robot", "free-wrist", "--base-link", "a",
                                 "--probe-link", "b"])  # fmt: skip
    assert result.exit_code == 1 and result.stderr.startswith("error: free-wrist: "), result.output


def test_robot_usage_errors(cohort: dict[str, Path]) -> None:
    f = str(cohort["joints"])
    result = runner.invoke(app, ["analyze", f, "--robot", str(FREE_WRIST)])
    assert result.exit_code == 2
    assert "--robot needs --base-link" in result.output
    result = runner.invoke(app, ["analyze", f, "--probe-link", "probe_tip"])
    assert result.exit_code == 2
    assert "--probe-link needs --robot URDF" in result.output
    result = runner.invoke(app, ["analyze", f, "--kinematic-sd", str(cohort["sd"])])
    assert result.exit_code == 2
    assert "needs --robot" in result.output


def test_robot_data_errors_are_one_line(cohort: dict[str, Path], tmp_path: Path) -> None:
    f = str(cohort["joints"])
    broken = tmp_path / "broken.urdf"
    broken.write_text(FREE_WRIST.read_text()[:500])
    args = ["analyze", f, "--robot", str(broken), "--base-link", "robot_base"]
    result = runner.invoke(app, [*args, "--probe-link", "probe_tip"])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"error: {broken}: not a URDF robot model that parses (")
    assert result.stderr.count("\n") == 1
    result = runner.invoke(app, ["analyze", f, *ROBOT_ARGS[:-1], "wrist_yoke_typo"])
    assert result.exit_code == 1
    assert result.stderr.startswith(f"error: {FREE_WRIST}: no link 'wrist_yoke_typo' (the probe")
    # a pose file read as a joint log: the missing topic is named
    result = runner.invoke(app, ["analyze", str(cohort["poses"]), *ROBOT_ARGS])
    assert result.exit_code == 1
    assert "no /joint_states topic (sensor_msgs/msg/JointState" in result.stderr


@pytest.mark.slow
def test_validate_and_replay_take_the_robot(cohort: dict[str, Path]) -> None:
    f = str(cohort["joints"])
    result = runner.invoke(app, ["validate", f, *ROBOT_ARGS])
    assert result.exit_code == 0, result.output
    assert result.output.startswith(f"ok: {f}")
    result = runner.invoke(app, ["replay", f, *ROBOT_ARGS])
    assert result.exit_code == 0, result.output


@pytest.mark.slow
def test_report_with_the_kinematic_budget(cohort: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "report"
    args = ["report", str(cohort["joints"].parent), "-o", str(out), "--workers", "1"]
    result = runner.invoke(app, [*args, *ROBOT_ARGS, "--kinematic-sd", str(cohort["sd"])])
    assert result.exit_code == 0, result.output
    page = (out / "index.html").read_text()
    assert "Kinematic error budget" in page
    from tests._report_links import broken_links, file_links

    assert "tables/kinematic_budget.csv" in file_links(out / "index.html")
    assert broken_links(out / "index.html") == []
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["kinematic_budget"]["sessions"]
    assert [r["file"] for r in rows] == ["patient-01.mcap"]
    assert 0 < rows[0]["rms_kinematic_sd_mm"] < rows[0]["mean_error_norm_mm"]
    result = runner.invoke(app, [*args, "--kinematic-sd", str(cohort["sd"])])
    assert result.exit_code == 2
    assert "needs --robot" in result.output


@pytest.mark.slow
def test_a_report_with_the_kinematic_budget_is_redrawn_from_its_records(
    cohort: dict[str, Path], tmp_path: Path
) -> None:
    out, again = tmp_path / "report", tmp_path / "again"
    args = ["report", str(cohort["joints"].parent), "-o", str(out), "--workers", "1"]
    result = runner.invoke(app, [*args, *ROBOT_ARGS, "--kinematic-sd", str(cohort["sd"])])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["report", "--from-results", str(out), "-o", str(again), "-j", "1"])
    assert result.exit_code == 0, result.output
    a, b = (json.loads((d / "summary.json").read_text()) for d in (out, again))
    for doc in (a, b):
        del doc["provenance"]["created_utc"], doc["provenance"]["command_line"]
    assert a == b and a["kinematic_budget"]["sessions"][0]["rms_kinematic_sd_mm"] > 0
    assert "Kinematic error budget" in (again / "index.html").read_text()
    records = sorted(p.relative_to(out).as_posix() for p in (out / "results").iterdir())
    assert len(records) == 1 and records == sorted(
        p.relative_to(again).as_posix() for p in (again / "results").iterdir()
    )
    for rel in ("tables/kinematic_budget.csv", "tables/sites.csv", *records):
        assert (out / rel).read_bytes() == (again / rel).read_bytes(), rel


def test_without_the_robot_extra_a_robot_model_is_a_one_line_error(
    cohort: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    urdf = tmp_path / "arm.urdf"  # a copy: no model cached for this file
    urdf.write_bytes(FREE_WRIST.read_bytes())
    monkeypatch.setitem(sys.modules, "yourdfpy", None)  # `import yourdfpy` raises ImportError
    args = ["analyze", str(cohort["joints"]), "--robot", str(urdf)]
    result = runner.invoke(app, [*args, "--base-link", "robot_base", "--probe-link", "probe_tip"])
    assert result.exit_code == 1
    assert result.stderr == (
        f"error: {urdf}: reading a robot model needs the optional URDF parser yourdfpy: "
        "python -m pip install 'fulcrum-analysis[robot]'\n"
    )
