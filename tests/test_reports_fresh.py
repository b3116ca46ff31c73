"""The committed reproduction in reports/ is what the code produces today.

Regenerates the reproduction from the seeded default cohort (simulated once per test run by the
regression fixture) and compares its summary.json with the committed one, number by number, to a
tolerance (never the dates, command lines or versions). If this fails after a deliberate change,
regenerate with ``python -m fulcrum_analysis.report.reproduce reports/`` and commit the result.
"""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path
from typing import Any

import pytest

from fulcrum_analysis.report.reproduce import GENERATOR, Reproduction, compare_summaries, reproduce
from fulcrum_analysis.sim.control import ControlStudy
from tests.regression.cohort_fixture import default_cohort_dir  # noqa: F401  (the fixture)

REGENERATE = "python -m fulcrum_analysis.report.reproduce reports/"


@pytest.fixture(scope="module")
def committed(repo_dir: Path) -> dict[str, Any]:
    path = repo_dir / "reports" / "summary.json"
    assert path.is_file(), f"reports/summary.json is missing: run {REGENERATE}"
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def fresh(
    default_cohort_dir: Path,  # noqa: F811
    control_study_seed0: ControlStudy,
    tmp_path_factory: pytest.TempPathFactory,
) -> Reproduction:
    from fulcrum_analysis.sim import control as sim_control

    real = sim_control.run_control_study

    def once_per_run(seed: int = 0, *args: Any, **kwargs: Any) -> ControlStudy:
        # the reproduction's control study, run_control_study(0), is the run's shared one
        if (seed, args, kwargs) == (0, (), {}):
            return control_study_seed0
        return real(seed, *args, **kwargs)

    out = tmp_path_factory.mktemp("reproduction") / "reports"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sim_control, "run_control_study", once_per_run)
        return reproduce(
            out, cohort_dir=default_cohort_dir, workers=2, progress=lambda *dt: PROGRESS.append(dt)
        )


#: The fresh reproduction's progress(done, total) calls.
PROGRESS: list[tuple[int, int]] = []


@pytest.mark.slow
def test_the_progress_counts_the_patients_then_the_figures_and_the_writing(
    fresh: Reproduction,
) -> None:
    n = len(fresh.results)  # the sessions are given: their simulation counts as done at once
    total = 2 * n + 2
    assert PROGRESS == [(n + k, total) for k in range(n + 1)] + [(total - 1, total), (total, total)]


@pytest.mark.slow
def test_the_progress_counts_the_sessions_of_a_cohort_dir_of_another_size(
    default_cohort_dir: Path,  # noqa: F811
    tmp_path: Path,
) -> None:
    cohort = tmp_path / "three"
    cohort.mkdir()
    for path in sorted(default_cohort_dir.glob("*.mcap"))[:3]:
        (cohort / path.name).symlink_to(path)
    calls: list[tuple[int, int]] = []
    reproduce(tmp_path / "out", cohort_dir=cohort, control=False, workers=2,
              progress=lambda *dt: calls.append(dt))  # fmt: skip
    assert calls == [(3 + k, 8) for k in range(4)] + [(7, 8), (8, 8)]


@pytest.mark.slow
def test_committed_summary_matches_a_fresh_reproduction(
    fresh: Reproduction, committed: dict[str, Any]
) -> None:
    assert committed["generator"] == GENERATOR
    problems = compare_summaries(fresh.summary, committed)
    assert problems == [], (
        f"reports/ is stale ({len(problems)} differences); regenerate with {REGENERATE}:\n"
        + "\n".join(problems[:20])
    )


@pytest.mark.slow
def test_committed_files_are_those_a_reproduction_writes(
    fresh: Reproduction, repo_dir: Path
) -> None:
    reports = repo_dir / "reports"
    committed_files = sorted(str(p.relative_to(reports)) for p in reports.rglob("*") if p.is_file())
    shots = ["screenshots/report-narrow.png", "screenshots/report-wide.png"]  # browser test's
    assert committed_files == sorted([*fresh.files, *shots])
    readme = (reports / "README.md").read_text()
    links = re.findall(r"\]\((figures/[^)]+)\)", readme)
    expected = {
        "figures/fig6-probe-axes.png",
        "figures/fig7-sites.png",
        "figures/fig8-cohort-boxplot.png",
        "figures/fulcrum-trajectory.png",
    }
    assert expected <= set(links)
    assert all((reports / link).is_file() for link in links)
    # the README's side-by-side table shows the committed numbers
    summary = json.loads((reports / "summary.json").read_text())
    assert f"| 7.5 | {summary['cohort']['mean_error_mm']:.2f} |" in readme
    if "control" in summary:
        m = summary["control"]["mean_error_mm"]
        assert f"| 2.36 | {m['constant']:.2f} |" in readme
        assert f"| 0.81 | {m['eq3']:.2f} |" in readme


def test_compare_summaries_finds_each_kind_of_difference(committed: dict[str, Any]) -> None:
    assert compare_summaries(committed, committed) == []
    changed = copy.deepcopy(committed)
    changed["cohort"]["mean_error_mm"] += 1e-3
    changed["patients"][0]["patient"] = "someone else"
    changed["provenance"]["created_utc"] = "1999-01-01T00:00:00Z"  # not compared
    del changed["patients"][1]["max_error_mm"]
    problems = compare_summaries(changed, committed)
    assert len(problems) == 3
    assert problems[0].startswith("cohort.mean_error_mm: fresh ")
    assert problems[1] == "patients[0].patient: fresh 'someone else', committed " + repr(
        committed["patients"][0]["patient"]
    )
    assert problems[2] == "patients[1].max_error_mm: only in committed"
