"""The library's entry points work from a plain script with no ``if __name__ == "__main__":``
guard (issue 25): the worker pools never run the caller's main module again.

Before, multiprocessing ran an unguarded script again in the pool's server and in every worker:
the script's own work started over inside them (a cohort simulated into the folder its caller
held locked), and the user waited a minute for a ``BrokenProcessPool`` traceback.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

#: Printed by the script's top level: once in a run that does not execute the script again.
MARK = "top-level of the user's script"


def readme_example(repo: Path) -> str:
    """The README's Python example (the block that starts with ``import fulcrum_analysis``),
    less its last line, the control study (90 s, no process pool)."""
    text = (repo / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)
    block = next(b for b in blocks if b.startswith("import fulcrum_analysis as fa"))
    lines = block.splitlines()
    assert "run_control_study" in lines[-1], "the README's example changed: update this test"
    return "\n".join(lines[:-1])


def run_script(tmp_path: Path, repo: Path, argv: list[str]) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(repo), str(tmp_path)])}
    return subprocess.run(
        [sys.executable, *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.slow
def test_the_readme_example_saved_as_a_script_runs_once_and_writes_the_report(
    tmp_path: Path, repo_dir: Path
) -> None:
    script = tmp_path / "example.py"
    script.write_text(f"print({MARK!r})\n" + readme_example(repo_dir) + "\n", encoding="utf-8")
    proc = run_script(tmp_path, repo_dir, [str(script)])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count(MARK) == 1, proc.stdout
    assert "Traceback" not in proc.stderr
    assert (tmp_path / "cohort-report" / "index.html").is_file()
    assert sorted(p.name for p in (tmp_path / "cohort").glob("*.mcap")) == [
        "patient-01.mcap",
        "patient-02.mcap",
        "patient-03.mcap",
    ]


@pytest.mark.slow
def test_a_module_run_with_python_m_and_no_guard_runs_once(tmp_path: Path, repo_dir: Path) -> None:
    (tmp_path / "my_study.py").write_text(
        f"import fulcrum_analysis as fa\nprint({MARK!r})\n"
        'fa.simulate_cohort("cohort", n_patients=2, seed=3)\n',
        encoding="utf-8",
    )
    proc = run_script(tmp_path, repo_dir, ["-m", "my_study"])
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count(MARK) == 1, proc.stdout
    assert len(list((tmp_path / "cohort").glob("*.mcap"))) == 2
