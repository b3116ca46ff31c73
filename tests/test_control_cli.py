"""``fulcrum-analysis simulate control`` and the control study's figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.io import read_session
from fulcrum_analysis.report.control_figures import cross_figure, table1_figure, tip_steps_figure
from fulcrum_analysis.report.control_outputs import check_control_dir, write_control_study
from fulcrum_analysis.sim.control import ControlStudy
from tests._control_study import control_study_of

NAMES = ("constant", "eq3")


@pytest.fixture(scope="module")
def study(control_study_seed0: ControlStudy) -> ControlStudy:
    # run_control_study(seed=0, estimators=NAMES), from the run's one default study
    return control_study_of(control_study_seed0, NAMES)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("control") / "study"
    result = CliRunner().invoke(
        app, ["simulate", "control", "-o", str(out), "--estimators", ",".join(NAMES)]
    )
    assert result.exit_code == 0, result.output
    return out, result.output


@pytest.mark.slow
def test_cli_prints_table1(cli_run: tuple[Path, str], study: ControlStudy) -> None:
    _, output = cli_run
    assert "Table 1" in output and "mean error" in output
    for run in study.runs:
        assert f"{run.mean_error_mm:.2f} mm" in output
        assert f"{run.mean_error_pct:.1f} %" in output
        for s in run.steps:
            assert f"{s.displacement_mm:.2f} mm" in output


@pytest.mark.slow
def test_cli_writes_the_csv(cli_run: tuple[Path, str], study: ControlStudy) -> None:
    out, _ = cli_run
    table = pd.read_csv(out / "table1.csv")
    assert len(table) == 9
    assert list(table["direction"][:8]) == ["+x", "-x", "-x", "+x", "+z", "-z", "-z", "+z"]
    for run in study.runs:
        np.testing.assert_allclose(
            table[f"{run.estimator}_displacement_norm_error_mm"][:8],
            [s.error_mm for s in run.steps],
            rtol=1e-9,
        )
        assert table[f"{run.estimator}_displacement_norm_error_mm"].iloc[8] == pytest.approx(
            run.mean_error_mm
        )


@pytest.mark.slow
def test_cli_writes_the_figures(cli_run: tuple[Path, str]) -> None:
    out, _ = cli_run
    for stem in ("fig11-12_tip_steps", "fig13_cross", "table1"):
        png = (out / f"{stem}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        svg = (out / f"{stem}.svg").read_text()
        assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert not list(out.glob(".*.tmp")), "temporary files left behind"


@pytest.mark.slow
def test_cli_writes_a_session_per_run(cli_run: tuple[Path, str], study: ControlStudy) -> None:
    out, _ = cli_run
    files = sorted((out / "sessions").glob("*.mcap"))
    assert [f.name for f in files] == ["lab-cross-constant.mcap", "lab-cross-eq3.mcap"]
    back = read_session(out / "sessions" / "lab-cross-eq3.mcap", truth=True)
    run = study.run("eq3")
    assert back.n_samples == run.t_s.size
    assert back.metadata["source"] == "lab" and back.metadata["estimator"] == "eq3"
    np.testing.assert_allclose(back.tip_mm, run.tip_mm, atol=1e-6)
    np.testing.assert_allclose(back.wrist_mm, run.wrist_mm, atol=1e-6)
    np.testing.assert_allclose(back.truth["fulcrum"].values, run.fulcrum_true_mm, atol=1e-6)


def test_cli_bad_input_is_one_line_exit_1(tmp_path: Path) -> None:
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", "control", "-o", str(tmp_path), "--estimators", "x,rls"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        "error: estimators: expected one of 'constant', 'eq3', 'rls', 'kalman', 'broyden', "
        "'constant_fit', got 'x'"
    ]
    # the former name of the Eq. 3 estimator: told its new one ("paper" is the published numbers)
    res = runner.invoke(app, ["simulate", "control", "-o", str(tmp_path), "--estimators", "paper"])
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [
        "error: estimators: the estimator 'paper' is now 'eq3' (the toolkit's estimator of "
        "Eq. 3; 'paper' names the paper's published numbers only)"
    ]
    assert not any(tmp_path.iterdir())
    afile = tmp_path / "a-file"
    afile.write_text("")
    res = runner.invoke(app, ["simulate", "control", "-o", str(afile)])
    assert res.exit_code == 1
    assert res.output.strip() == (
        f"error: {afile}: exists and is not a directory; choose another -o"
    )
    res = runner.invoke(app, ["simulate", "control", "--structure", "dense"])
    assert res.exit_code == 2  # a usage error (tests/test_cli_options.py)
    assert "Traceback" not in res.output
    assert "Invalid value for '--structure'" in res.stderr


def _not_ours(directory: Path) -> str:
    return (
        f"{directory}: exists and is not the output of an earlier control study (no table1.csv "
        "written by `simulate control`): refusing to write into it; choose a new or empty output "
        "directory"
    )


def test_cli_refuses_a_user_directory_before_running(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.sim import control as sim_control

    def fail(*args: object, **kw: object) -> None:
        raise AssertionError("the study ran although the output directory is refused")

    monkeypatch.setattr(sim_control, "run_control_study", fail)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("x")
    res = CliRunner().invoke(app, ["simulate", "control", "-o", str(mine)])
    assert res.exit_code == 1
    assert res.stderr == f"error: {_not_ours(mine)}\n"
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]
    assert (mine / "notes.txt").read_text() == "x"


def test_write_control_study_refuses_a_directory_that_is_not_a_study(
    tmp_path: Path, study: ControlStudy
) -> None:
    (tmp_path / "table1.csv").write_text("patient,error_mm\n1,2.5\n")  # someone else's table
    with pytest.raises(InvalidInputError) as err:
        write_control_study(study, tmp_path, sessions=False)
    assert str(err.value) == _not_ours(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["table1.csv"]
    assert (tmp_path / "table1.csv").read_text() == "patient,error_mm\n1,2.5\n"
    afile = tmp_path / "table1.csv"
    with pytest.raises(InvalidInputError) as err:
        check_control_dir(afile)
    assert str(err.value) == (
        f"{afile}: exists and is not a directory: choose another output directory"
    )


@pytest.mark.slow
def test_an_earlier_study_directory_is_written_again(
    cli_run: tuple[Path, str], tmp_path: Path, study: ControlStudy
) -> None:
    check_control_dir(cli_run[0])  # the CLI's own output is accepted
    check_control_dir(tmp_path)  # and so is an empty directory
    out = tmp_path / "again"
    first = write_control_study(study, out, sessions=False)
    png = (out / "table1.png").read_bytes()
    again = write_control_study(study, out, sessions=False)  # a rerun replaces its own files
    assert again == first and (out / "table1.png").read_bytes() == png
    assert again.table_csv.read_text() == study.table().to_csv(index=False)


# -- the figures --------------------------------------------------------------------------------


def _gids(fig: object) -> list[str]:
    out = []
    for ax in fig.axes:  # type: ignore[attr-defined]
        for artist in [*ax.lines, *ax.patches]:
            gid = artist.get_gid()
            if gid:
                out.append(gid)
    return out


def test_tip_steps_figure(study: ControlStudy) -> None:
    fig = tip_steps_figure(study)
    assert len(fig.axes) == 4
    gids = _gids(fig)
    for name in NAMES:
        assert gids.count(f"tip-{name}") == 2 and gids.count(f"jac-{name}") == 2
    assert gids.count("desired") == 2 and gids.count("jac-true") == 2
    # the J panel of the constant run is flat at the lever's value
    jx = next(ln for ln in fig.axes[2].lines if ln.get_gid() == "jac-constant")
    np.testing.assert_allclose(jx.get_ydata(), study.initial_jacobian[0, 0])
    one = tip_steps_figure(study, axes=("z",), estimators=("eq3",))
    assert len(one.axes) == 2 and _gids(one).count("tip-eq3") == 1
    with pytest.raises(InvalidInputError, match=r"axes: expected 'x' and/or 'z', got \['y'\]"):
        tip_steps_figure(study, axes=("y",))
    with pytest.raises(InvalidInputError, match=r"the study ran constant, eq3; asked for"):
        tip_steps_figure(study, estimators=("rls",))


def test_cross_figure(study: ControlStudy) -> None:
    fig = cross_figure(study)
    gids = _gids(fig)
    assert gids.count("probe-axis") == 2 * 9  # two side views, initial + 8 steady states
    assert gids.count("measured-fulcrum") == 2 and gids.count("fitted-fulcrum") == 2
    desired = next(ln for ln in fig.axes[0].lines if ln.get_gid() == "desired")
    assert len(desired.get_xdata()) == 8
    # the probe axes of the x steps, in the x-y view, do not pass through the measured fulcrum
    m = study.measured_fulcrum_mm
    axes_lines = [ln for ln in fig.axes[1].lines if ln.get_gid() == "probe-axis"]
    xs = []
    for ln in axes_lines:
        (x0, x1), (y0, y1) = ln.get_xdata(), ln.get_ydata()
        xs.append(x0 + (m[1] - y0) * (x1 - x0) / (y1 - y0))  # where it crosses y = A_y
    assert np.ptp(xs) > 1.0


def test_table1_figure(study: ControlStudy) -> None:
    fig = table1_figure(study)
    gids = _gids(fig)
    for name in NAMES:
        assert gids.count(f"bar-{name}") == 9
    heights = [p.get_height() for p in fig.axes[0].patches if p.get_gid() == "bar-eq3"]
    assert heights[-1] == pytest.approx(study.run("eq3").mean_error_mm)
