"""The command line starts without the heavy libraries: they are imported by the command that runs.

A test of what is imported, not of time (benchmarks/bench_cli_start.py measures the time).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import typer.main
from typer.testing import CliRunner

from fulcrum_analysis.cli import app

ROOT = Path(__file__).resolve().parents[1]
HEAVY = "{'matplotlib','pandas','scipy','rosbags','trimesh','yourdfpy'}"


def _python(code: str, *args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-c", code, *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd, timeout=120)


def test_importing_the_cli_imports_no_heavy_library() -> None:
    code = (
        "import fulcrum_analysis.cli, sys; "
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY}))"
    )
    assert _python(code).stdout.strip() == "[]"


def test_a_missing_file_is_refused_before_the_analysis_is_imported(tmp_path: Path) -> None:
    code = (
        "import sys\nfrom fulcrum_analysis.cli import app\n"
        "try:\n    app(['analyze', 'missing.mcap'])\nexcept SystemExit as e:\n"
        f"    print(e.code, sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY}))"
    )
    res = _python(code, cwd=tmp_path)
    assert (res.stdout, res.stderr) == ("1 []\n", "error: missing.mcap: does not exist\n")


def _commands(group: Any, path: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Every command under ``group`` (typer's own click: a group has ``commands``)."""
    found = []
    for name, cmd in group.commands.items():
        found.append((*path, name))
        if hasattr(cmd, "commands"):
            found += _commands(cmd, (*path, name))
    return found


ROOT_GROUP: Any = typer.main.get_command(app)
COMMANDS = _commands(ROOT_GROUP)


def test_every_command_is_still_there() -> None:
    assert {" ".join(c) for c in COMMANDS} >= {
        "info", "validate", "analyze", "replay", "convert", "report", "demo",
        "simulate", "simulate cohort", "simulate control",
    }  # fmt: skip


@pytest.mark.parametrize("path", COMMANDS, ids=" ".join)
def test_help_lists_every_option_of_the_command(path: tuple[str, ...]) -> None:
    cmd = ROOT_GROUP
    for name in path:
        cmd = cmd.commands[name]
    res = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    options = [o for p in cmd.params if p.param_type_name == "option" for o in p.opts]
    assert [o for o in options if o not in res.output] == []


def test_analyze_keeps_its_options() -> None:
    """The options that the commands' modules declare lazily-imported values for."""
    cmd = ROOT_GROUP.commands["analyze"]
    names = {o for p in cmd.params for o in p.opts}
    assert names >= {
        "--json", "--estimator", "--window-s", "--seed", "--fulcrum-from", "--cross-exclude-s",
        "--kinematic-sd", "--pose-topic", "--tip-topic", "--events-topic", "--pose-frames",
        "--probe-axis", "--tip-offset-mm", "--robot", "--joints-topic", "--salvage", "--source",
    }  # fmt: skip
    res = CliRunner().invoke(app, ["analyze", "--help"], env={"COLUMNS": "200"})
    assert "[default: /joint_states]" in res.output and "lsq|robust" in res.output
