"""Every command's --help names its arguments and values plainly (no Python types, no braces)."""

from __future__ import annotations

import itertools
import re

import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app

runner = CliRunner()
COMMANDS = [
    [], ["info"], ["validate"], ["analyze"], ["replay"], ["convert"], ["report"], ["demo"],
    ["compare"],
    ["simulate"], ["simulate", "cohort"], ["simulate", "control"],
]  # fmt: skip


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "top")
def test_help_has_no_python_types(command: list[str]) -> None:
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert re.findall(r"<(?:bool|list\[[A-Za-z]+\]|Path|str|int|float)>", res.output) == []
    assert re.findall(r"Usage: .*\{", res.output) == []


def test_the_usage_names_the_arguments_in_capitals() -> None:
    res = runner.invoke(app, ["analyze", "--help"], env={"COLUMNS": "200"})
    assert re.search(r"Usage: .*analyze \[OPTIONS\] FILE\b", res.output)
    res = runner.invoke(app, ["validate", "--help"], env={"COLUMNS": "200"})
    assert re.search(r"Usage: .*validate \[OPTIONS\] FILES\.\.\.", res.output)
    assert "--estimator" in runner.invoke(app, ["analyze", "--help"]).output
    assert "lsq|robust" in runner.invoke(app, ["analyze", "--help"], env={"COLUMNS": "200"}).output


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "top")
def test_help_reads_at_80_columns(command: list[str]) -> None:
    """At 80 columns no option text is cut ('…'), no reST markup shows (````), and the
    description's paragraphs are wrapped to the width, not cut where the source lines end."""
    res = runner.invoke(app, [*command, "--help"], env={"COLUMNS": "80", "TERM": "dumb"})
    assert res.exit_code == 0, res.output
    assert "…" not in res.output and "``" not in res.output
    lines = res.output.split("╭", 1)[0].splitlines()
    for line, after in itertools.pairwise(lines):
        if line.strip() and after.strip() and not line.lstrip().startswith("Usage:"):
            assert len(line.rstrip()) >= 55, (line, after)  # a line cut short mid-paragraph
