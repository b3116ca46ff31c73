"""One registry of the fulcrum estimators (issue 24): an estimator added to
``fulcrum_analysis.core.fulcrum.FULCRUM_ESTIMATORS``, and nowhere else, is offered by
``analyze --estimator`` and ``report --estimator`` (choices and help), fits A in
``analyze_session`` (under every definition that uses the chosen estimator) and in a report's
options; a name outside the registry is refused in one wording, the library's and the command
line's alike.

As in tests/test_estimator_registry.py, the toy is registered in a child process before the
command line is imported (the help is built when it is); in this process it is added to the
registry for one test and taken out after (``monkeypatch.setitem``).

The fulcrum definitions likewise: a definition of a subset of the samples added to
``fulcrum_analysis.core.definitions.DEFINITIONS`` is computed by the analysis, can be the primary
one, and is offered by ``analyze --fulcrum-from``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.core import definitions, fulcrum
from fulcrum_analysis.core.definitions import Definition, SampleChoice, Samples
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report.patient import PatientOptions

from .test_analysis import planted_session

REPO = Path(__file__).resolve().parents[1]


def _first_half(
    wrist_mm: npt.ArrayLike, axis: npt.ArrayLike, seed: int
) -> tuple[fulcrum.FulcrumFit, None]:
    """Least squares on the first half of the lines: a fit that says it was used (its ``n``)."""
    w, u = np.asarray(wrist_mm), np.asarray(axis)
    k = len(w) // 2
    return fulcrum.fit_fulcrum(w[:k], u[:k]), None


TOY = fulcrum.FulcrumEstimator("toy", "a toy (least squares on the first half)", _first_half)


def _first_half_samples(samples: Samples) -> SampleChoice:
    middle = samples.stamp_ns[samples.stamp_ns.size // 2]
    return SampleChoice(samples.stamp_ns < middle, "in the first half of the session")


TOY_DEFINITION = Definition(
    "first_half", "the first half of the samples", "the first half of the samples",
    _first_half_samples,
)  # fmt: skip

_CHILD = r"""
import json, sys
from tests.test_fulcrum_estimator_registry import TOY, TOY_DEFINITION
from fulcrum_analysis.core import definitions, fulcrum

fulcrum.FULCRUM_ESTIMATORS["toy"] = TOY  # the one entry
definitions.DEFINITIONS["first_half"] = TOY_DEFINITION  # and the one entry of a definition

from typer.testing import CliRunner
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from tests.test_analysis import planted_session

session, _, _ = planted_session(n=2000)
write_session(session, "toy.mcap")
run = CliRunner()
env = {"COLUMNS": "200"}
def words(res):  # the help's words, without rich's box
    return " ".join(res.output.replace("\u2502", " ").split())
analyzed = run.invoke(app, ["analyze", "toy.mcap", "--estimator", "toy", "--json", "-"], env=env)
bad = run.invoke(app, ["analyze", "toy.mcap", "--estimator", "mean"], env=env)
half = run.invoke(app, ["analyze", "toy.mcap", "--fulcrum-from", "first_half", "--json", "-"])
print(json.dumps({
    "analyze_help": words(run.invoke(app, ["analyze", "--help"], env=env)),
    "report_help": words(run.invoke(app, ["report", "--help"], env=env)),
    "exit_code": analyzed.exit_code,
    "doc": json.loads(analyzed.stdout),
    "bad_exit_code": bad.exit_code,
    "bad": words(bad),
    "half_exit_code": half.exit_code,
    "half": json.loads(half.stdout) if half.exit_code == 0 else half.output,
}))
"""


def test_a_fulcrum_estimator_added_to_the_registry_is_offered_and_used(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-c", _CHILD], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout.splitlines()[-1])
    for text in (got["analyze_help"], got["report_help"]):
        assert "lsq|robust|toy" in text
        assert "toy: a toy (least squares on the first half)" in text
    assert got["exit_code"] == 0
    assert got["doc"]["estimator"] == "toy" and got["doc"]["n_lines"] == 1000
    assert got["doc"]["robust"] is None
    assert got["bad_exit_code"] == 2
    assert (
        "Invalid value for '--estimator': expected one of 'lsq', 'robust', 'toy', got 'mean'"
        in (got["bad"])
    )
    # the definition's one entry is offered by --fulcrum-from and is the primary one
    assert got["half_exit_code"] == 0, got["half"]
    assert got["half"]["fulcrum_from"] == "first_half"


def test_analyze_session_and_the_report_options_use_the_registry(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(fulcrum.FULCRUM_ESTIMATORS, "toy", TOY)
    session, _, _ = planted_session(n=2000)
    res = analyze_session(session, estimator="toy")
    assert res.estimator == "toy" and res.fit.n == 1000 and res.robust is None
    survey = res.definitions["survey"]  # a definition fitted with the chosen estimator
    assert survey.fit is not None and survey.fit.n == survey.n_samples // 2
    assert PatientOptions(estimator="toy").estimator == "toy"


def test_a_name_outside_the_registry_is_refused_in_one_wording() -> None:
    session, _, _ = planted_session(n=500)
    message = "^estimator: expected one of 'lsq', 'robust', got 'toy'$"
    with pytest.raises(InvalidInputError, match=message):
        analyze_session(session, estimator="toy")
    with pytest.raises(InvalidInputError, match=message):
        PatientOptions(estimator="toy")
    with pytest.raises(InvalidInputError, match=message):
        fulcrum.fulcrum_estimator("toy")
    assert "toy" not in fulcrum.FULCRUM_ESTIMATORS  # the other test's entry was taken out


def test_the_command_line_offers_the_fulcrum_definitions_of_their_registry() -> None:
    from typer.testing import CliRunner

    from fulcrum_analysis.cli import app
    from fulcrum_analysis.core.definitions import DEFINITIONS

    res = CliRunner().invoke(app, ["analyze", "--help"], env={"COLUMNS": "200"})
    text = " ".join(res.output.replace("\u2502", " ").split())
    assert "|".join(DEFINITIONS) in text
    assert all(f"{d.name} ({d.summary})" in text for d in DEFINITIONS.values())
    bad = CliRunner().invoke(
        app, ["analyze", "x.mcap", "--fulcrum-from", "none"], env={"COLUMNS": "200"}
    )
    assert bad.exit_code == 2
    words = " ".join(bad.output.replace("\u2502", " ").split())
    names = ", ".join(f"'{name}'" for name in DEFINITIONS)
    assert f"Invalid value for '--fulcrum-from': expected one of {names}, got 'none'" in words


def test_a_definition_added_to_the_registry_is_computed_and_can_be_primary(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setitem(definitions.DEFINITIONS, "first_half", TOY_DEFINITION)
    session, _, _ = planted_session(n=2000)
    res = analyze_session(session, fulcrum_from="first_half")
    half = res.definitions["first_half"]
    assert list(res.definitions) == ["all", "survey", "holds", "sites", "cross", "first_half"]
    assert half.n_samples == 1000 and half.fit is not None and half.fit.n == 1000
    assert res.fulcrum_from == "first_half" and res.fit is half.fit
    monkeypatch.delitem(definitions.DEFINITIONS, "first_half")
    with pytest.raises(InvalidInputError, match=r"^fulcrum_from: expected one of 'all', "):
        analyze_session(session, fulcrum_from="first_half")
