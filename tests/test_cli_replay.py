"""``fulcrum-analysis replay``: the estimators of J replayed on a recorded session."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from fulcrum_analysis.replay import replay_session
from tests.test_replay import astigmatic_tissue, session_through

runner = CliRunner()


@pytest.fixture(scope="module")
def lab_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "lab.mcap"
    write_session(session_through(astigmatic_tissue(), np.random.default_rng(7)), path)
    return path


@pytest.mark.slow
def test_csv_to_stdout_equals_the_library(lab_file: Path) -> None:
    from fulcrum_analysis.io import read_session

    res = runner.invoke(app, ["replay", str(lab_file), "--csv", "-"])
    assert res.exit_code == 0, res.output
    printed = pd.read_csv(io.StringIO(res.stdout))
    expected = replay_session(read_session(lab_file)).to_frame()
    assert list(printed["predictor"]) == ["lever", "eq3", "rls", "kalman", "broyden"]
    np.testing.assert_allclose(printed["rms_mm"], expected["rms_mm"], rtol=1e-5)


def test_table_names_the_best_predictor_and_writes_csv(lab_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "scores.csv"
    res = runner.invoke(app, ["replay", str(lab_file), "--csv", str(out)])
    assert res.exit_code == 0, res.output
    frame = pd.read_csv(out)
    best = frame.loc[frame["rms_mm"].idxmin(), "label"]
    assert f"best predictor: {best}" in res.stdout
    # supports stiff along different axes make no lever: an on-line J predicts the tip better
    assert best != frame.loc[0, "label"]


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    res = runner.invoke(app, ["replay", str(tmp_path / "none.mcap")])
    assert res.exit_code == 1
    assert res.stderr.strip().splitlines() == [f"error: {tmp_path / 'none.mcap'}: does not exist"]


def test_refuses_to_write_over_its_input(lab_file: Path) -> None:
    before = lab_file.read_bytes()
    res = runner.invoke(app, ["replay", str(lab_file), "--csv", str(lab_file)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {lab_file}: is the input file; choose another output (inputs are never modified)"
    )
    assert lab_file.read_bytes() == before


def test_zero_horizon_is_a_usage_error(lab_file: Path) -> None:
    res = runner.invoke(app, ["replay", str(lab_file), "--horizon-s", "0"])
    assert res.exit_code == 2
    assert "--horizon-s" in res.stderr
