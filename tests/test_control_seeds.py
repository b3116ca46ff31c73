"""Table 1 over seeds: each seed draws its own lab plant; ``simulate control --seeds``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.sim.control import (
    ControlSeeds,
    plant_rng,
    run_control_seeds,
    run_control_study,
)
from fulcrum_analysis.sim.lab import PLANT_RANGES, LabApparatus, default_tissue, draw_tissue

NAMES = ("constant", "eq3")


@pytest.fixture(scope="module")
def over() -> ControlSeeds:
    return run_control_seeds([3, 4], NAMES)


def test_each_seed_draws_a_plant_within_the_stated_ranges() -> None:
    base = default_tissue()
    lo, hi = PLANT_RANGES["stiffness_factor"]
    d_lo, d_hi = PLANT_RANGES["depth_mm"]
    plants = [draw_tissue(plant_rng(s)) for s in range(20)]
    for p in plants:
        for sup, ref in zip(p.supports, base.supports, strict=True):
            k, k0 = np.diag(sup.stiffness_n_per_mm), np.diag(ref.stiffness_n_per_mm)
            assert ((k / k0 >= lo) & (k / k0 <= hi)).all()
            assert d_lo <= sup.y_mm - ref.y_mm <= d_hi
            assert np.count_nonzero(sup.stiffness_n_per_mm - np.diag(k)) == 0  # still diagonal
    depths = {round(p.supports[0].y_mm, 9) for p in plants}
    assert len(depths) == 20  # every seed its own plant
    again = draw_tissue(plant_rng(7)).to_dict()
    assert again == draw_tissue(plant_rng(7)).to_dict()  # same seed, same plant


@pytest.mark.slow
def test_a_seed_is_the_study_of_its_drawn_plant(over: ControlSeeds) -> None:
    study = run_control_study(4, NAMES, apparatus=LabApparatus(tissue=draw_tissue(plant_rng(4))))
    for k, e in enumerate(NAMES):
        expected = [s.displacement_mm for s in study.run(e).steps]
        np.testing.assert_array_equal(over.displacement_mm[1, k], expected)
        assert over.mean_error_mm[1, k] == pytest.approx(study.run(e).mean_error_mm, abs=1e-12)
    assert over.plants[1] == study.apparatus.tissue.to_dict()


@pytest.mark.slow
def test_table_is_mean_and_sd_over_seeds(over: ControlSeeds) -> None:
    table = over.table()
    assert list(table["step"]) == [*range(1, 9), "mean"]
    m = over.mean_error_mm[:, 0]
    last = table.iloc[-1]
    assert last["constant_displacement_norm_error_mm"] == pytest.approx(m.mean())
    assert last["constant_displacement_norm_error_sd_mm"] == pytest.approx(m.std(ddof=1))
    assert over.summary()["eq3"]["sd"] == pytest.approx(over.mean_error_mm[:, 1].std(ddof=1))
    d = over.displacement_mm[:, 1, 4]
    assert table.iloc[4]["eq3_displacement_mm"] == pytest.approx(d.mean())
    assert table.iloc[4]["direction"] == "+z"


@pytest.mark.slow
def test_seed_table_has_one_row_per_seed(over: ControlSeeds) -> None:
    table = over.seed_table()
    assert list(table.columns) == [
        "seed",
        *(f"{e}_mean_displacement_norm_error_mm" for e in NAMES),
    ]
    assert list(table["seed"]) == list(over.seeds)
    for k, e in enumerate(NAMES):
        np.testing.assert_array_equal(
            table[f"{e}_mean_displacement_norm_error_mm"], over.mean_error_mm[:, k]
        )


@pytest.mark.slow
def test_cli_seeds_prints_mean_and_sd_and_writes_the_table(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["simulate", "control", "-o", str(out), "--estimators", "constant", "--no-sessions"]
    result = CliRunner().invoke(app, [*args, "--seeds", "0-1"])
    assert result.exit_code == 0, result.output
    text = " ".join(result.output.split())
    assert "Table 1 over seeds 0-1 (2 lab plants drawn, one per seed)" in text
    per_seed = pd.read_csv(out / "table1-seeds.csv")
    assert list(per_seed.columns) == ["seed", "constant_mean_displacement_norm_error_mm"]
    assert list(per_seed["seed"]) == [0, 1]
    table = pd.read_csv(out / "table1-seeds-steps.csv")
    m = table.iloc[-1]
    assert m["constant_displacement_norm_error_mm"] == pytest.approx(
        per_seed["constant_mean_displacement_norm_error_mm"].mean()
    )
    assert (
        f"{m['constant_displacement_norm_error_mm']:.2f} ± "
        f"{m['constant_displacement_norm_error_sd_mm']:.2f} mm" in text
    )
    assert (out / "table1.csv").is_file()  # the single run stays


@pytest.mark.parametrize("bad", ["x", "3-1", "1-2-3", "-1"])
def test_cli_refuses_a_bad_seed_range(bad: str, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["simulate", "control", "-o", str(tmp_path / "s"),
                                      "--seeds", bad])  # fmt: skip
    assert result.exit_code == 2
    assert "--seeds" in result.output and "expected" in result.output
    assert not (tmp_path / "s").exists()
