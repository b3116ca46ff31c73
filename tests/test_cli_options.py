"""Bad option values are usage errors (exit 2) naming the option, in one wording (issue 9 item 12).

The wording is :func:`fulcrum_analysis.core.checks.option_problem`'s, shared with the library's
:func:`~fulcrum_analysis.core.checks.check_option`.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.core.checks import (
    AT_LEAST_ONE,
    POSITIVE,
    Range,
    check_option,
    option_problem,
)
from fulcrum_analysis.errors import InvalidInputError, SimulationError
from fulcrum_analysis.io import write_session
from tests._report_sessions import make_session

runner = CliRunner()


@pytest.fixture(scope="module")
def session_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sessions")
    write_session(make_session("p1", n=600), d / "p1.mcap")
    return d


def _usage_error(args: list[str]) -> str:
    """The message of typer's error box, on one line."""
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    box = res.stderr[res.stderr.index("Error") :]
    return " ".join(re.sub(r"[─│╭╮╰╯]", " ", box.removeprefix("Error")).split())


WINDOW = "expected a number > 0 or 'off', got"
NUMBER, INTEGER, ONE_OF = "expected a number", "expected an integer", "expected one of"
CASES = [
    ("analyze {f} --window-s 0", f"'--window-s': {WINDOW} '0'"),
    ("analyze {f} --window-s -5", f"'--window-s': {WINDOW} '-5'"),
    ("analyze {f} --window-s nan", f"'--window-s': {WINDOW} 'nan'"),
    ("report {d} -o {o} --window-s 0", f"'--window-s': {WINDOW} '0'"),
    ("report {d} -o {o} --window-s nan", f"'--window-s': {WINDOW} 'nan'"),
    ("report {d} -o {o} -j 0", f"'--workers' / '-j': {INTEGER} >= 1, got 0"),
    ("analyze {f} --seed -1", f"'--seed': {INTEGER} >= 0, got -1"),
    ("analyze {f} --cross-exclude-s nan", f"'--cross-exclude-s': {NUMBER} >= 0, got nan"),
    ("replay {f} --horizon-s 0", f"'--horizon-s': {NUMBER} > 0, got 0.0"),
    ("replay {f} --min-motion-mm nan", f"'--min-motion-mm': {NUMBER} >= 0, got nan"),
    ("simulate cohort {o} --rate-hz inf", f"'--rate-hz': {NUMBER} >= 1, got inf"),
    ("simulate cohort {o} -n 0", f"'--patients' / '-n': {INTEGER} >= 1, got 0"),
    ("simulate control -o {o} --law fast", f"'--law': {ONE_OF} 'rate', 'step', got 'fast'"),
    (
        "simulate control -o {o} --structure x",
        f"'--structure': {ONE_OF} 'diagonal', 'full', got 'x'",
    ),
    ("demo -o {o} --patients 0", f"'--patients': {INTEGER} >= 1, got 0"),
]


@pytest.mark.parametrize(("args", "message"), CASES)
def test_bad_option_values_are_usage_errors_naming_the_option(
    args: str, message: str, session_dir: Path, tmp_path: Path
) -> None:
    names = {"f": session_dir / "p1.mcap", "d": session_dir, "o": tmp_path / "out"}
    assert _usage_error(args.format(**names).split()) == f"Invalid value for {message}"
    assert not (tmp_path / "out").exists()  # refused before any work


@pytest.mark.slow
def test_window_s_means_the_same_in_analyze_and_report(session_dir: Path, tmp_path: Path) -> None:
    for window, expected in (("off", None), ("20", 20.0)):
        res = runner.invoke(app, ["analyze", str(session_dir / "p1.mcap"), "--json", "-",
                                  "--window-s", window])  # fmt: skip
        assert res.exit_code == 0, res.output
        moving = json.loads(res.stdout)["moving_fulcrum"]
        assert (moving if moving is None else moving["window_s"]) == expected
        out = tmp_path / f"rep-{window}"
        res = runner.invoke(app, ["report", str(session_dir), "-o", str(out), "-j", "1",
                                  "--window-s", window])  # fmt: skip
        assert res.exit_code == 0, res.output
        shown = json.loads((out / "summary.json").read_text())["provenance"]
        assert shown["moving-fulcrum window (s)"] == ("off" if expected is None else "20")


def test_check_option_wording() -> None:
    assert check_option("window_s", 2.5, POSITIVE) == 2.5
    assert check_option("law", "rate", ("rate", "step")) == "rate"
    for value in (0.0, -1.0, math.nan, math.inf, "2", True):
        with pytest.raises(InvalidInputError) as err:
            check_option("window_s", value, POSITIVE)
        assert str(err.value) == f"window_s: expected a number > 0, got {value!r}"
    with pytest.raises(InvalidInputError) as err:
        check_option("law", "fast", ("rate", "step"))
    assert str(err.value) == "law: expected one of 'rate', 'step', got 'fast'"
    # a value of the wrong kind is refused in the same words, never with a TypeError
    estimators = {"constant": None, "eq3": None}
    for odd in (["eq3"], {"eq3": 1}, np.array(["eq3", "constant"])):
        assert option_problem(odd, estimators) == (
            f"expected one of 'constant', 'eq3', got {odd!r}"
        )
    assert option_problem(np.array(["eq3"]), ("eq3",)) is not None  # an array is no name
    assert option_problem(np.int64(3), Range(low=1, high=3, integer=True)) is None
    assert option_problem(4, Range(low=1, high=3, integer=True)) == (
        "expected an integer >= 1 and <= 3, got 4"
    )
    with pytest.raises(SimulationError) as sim_err:  # the library's own error classes
        check_option("n_patients", 2.0, AT_LEAST_ONE, error=SimulationError)
    assert str(sim_err.value) == "n_patients: expected an integer >= 1, got 2.0"
