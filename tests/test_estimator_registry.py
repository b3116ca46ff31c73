"""One registry of the estimators of J (issue 24): an estimator added to
``fulcrum_analysis.core.jacobian.ESTIMATORS``, and nowhere else, is in the command line's help,
the control study, the replay, Table 1's columns, and the figures with its own colour and label.

The toy is registered in a child process before the rest of the package is imported, as an
estimator added to the table in the source would be.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from tests import _background

REPO = Path(__file__).resolve().parents[1]

_TOY = r"""
import json, sys
import numpy as np
from fulcrum_analysis.core import jacobian

class Toy(jacobian.ConstantJacobian):
    name = "toy"
    label = "a toy estimator (a constant J)"
    colour = "#123456"

jacobian.ESTIMATORS["toy"] = Toy  # the one entry

from matplotlib.colors import to_hex
from typer.testing import CliRunner
from fulcrum_analysis.cli import app
from fulcrum_analysis.replay import REPLAY_ESTIMATORS
from fulcrum_analysis.report.control_figures import table1_figure, tip_steps_figure
from fulcrum_analysis.report.control_section import control_summary, table1_frame
from fulcrum_analysis.sim.control import ESTIMATORS, run_control_study

help_text = CliRunner().invoke(app, ["simulate", "control", "--help"], env={"COLUMNS": "200"})
study = run_control_study(0, estimators=("constant", "toy"))
fig = table1_figure(study)
bars = {to_hex(p.get_facecolor()) for ax in fig.axes for p in ax.patches}
legends = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
steps = tip_steps_figure(study)
lines = {to_hex(l.get_color()) for ax in steps.axes for l in ax.get_lines()}
print(json.dumps({
    "help": " ".join(help_text.output.split()),
    "study": list(ESTIMATORS),
    "replay": list(REPLAY_ESTIMATORS),
    "columns": list(table1_frame(study).columns),
    "bars": sorted(bars),
    "legends": legends,
    "lines": sorted(lines),
    "labels": control_summary(study)["labels"],
    "toy_mean_mm": study.mean_error_mm()["toy"],
    "constant_mean_mm": study.mean_error_mm()["constant"],
}))
"""


def _toy_run(folder: Path) -> _background.Command:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    return _background.Command([sys.executable, "-c", _TOY], cwd=folder, env=env, timeout=300)


@pytest.mark.slow  # a child process that imports everything and runs the control study
@_background.command(_toy_run)
def test_an_estimator_added_to_the_registry_appears_everywhere(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    done, _ = _background.result(request.node.nodeid, _toy_run, tmp_path)
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.splitlines()[-1])
    assert "Comma-separated estimators: constant, eq3, rls, kalman, broyden, toy," in got["help"]
    assert got["study"] == ["constant", "eq3", "rls", "kalman", "broyden", "toy", "constant_fit"]
    assert got["replay"] == ["lever", "eq3", "rls", "kalman", "broyden", "toy"]
    assert "toy_displacement_norm_error_mm" in got["columns"]
    assert "#123456" in got["bars"] and "#123456" in got["lines"]
    assert any(t.startswith("a toy estimator (a constant J)") for t in got["legends"])
    assert got["labels"]["toy"] == "a toy estimator (a constant J)"
    # the toy is a constant J from the same start: the same run as the constant baseline
    assert got["toy_mean_mm"] == got["constant_mean_mm"]


def test_a_variant_of_an_estimator_that_is_not_registered_is_not_listed(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from fulcrum_analysis.core import jacobian

    # a copy without it (deleting the entry would put it back last: the order is Table 1's)
    without = {k: v for k, v in jacobian.ESTIMATORS.items() if k != "constant"}
    monkeypatch.setattr(jacobian, "ESTIMATORS", without)
    assert jacobian.study_estimators() == ("eq3", "rls", "kalman", "broyden")
    assert jacobian.STUDY_VARIANTS["constant_fit"].start == "fitted"
