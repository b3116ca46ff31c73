"""The library's entry points work from a plain script with no ``if __name__ == "__main__":``
guard (issue 25): the worker pools never run the caller's main module again.

Before, multiprocessing ran an unguarded script again in the pool's server and in every worker:
the script's own work started over inside them (a cohort simulated into the folder its caller
held locked), and the user waited a minute for a ``BrokenProcessPool`` traceback.
"""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import pytest

from tests import _background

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


REPO = Path(__file__).resolve().parents[1]


def script_command(folder: Path, argv: list[str]) -> _background.Command:
    """``python ARGV`` in ``folder``, which is also on the path, and the repository."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), str(folder)])}
    return _background.Command([sys.executable, *argv], cwd=folder, env=env, timeout=600)


def _readme_script(folder: Path) -> _background.Command:
    script = folder / "example.py"
    script.write_text(f"print({MARK!r})\n" + readme_example(REPO) + "\n", encoding="utf-8")
    return script_command(folder, [str(script)])


@pytest.mark.slow
@_background.command(_readme_script)
def test_the_readme_example_saved_as_a_script_runs_once_and_writes_the_report(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    proc, folder = _background.result(request.node.nodeid, _readme_script, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count(MARK) == 1, proc.stdout
    assert "Traceback" not in proc.stderr
    assert (folder / "cohort-report" / "index.html").is_file()
    assert sorted(p.name for p in (folder / "cohort").glob("*.mcap")) == [
        "patient-01.mcap",
        "patient-02.mcap",
        "patient-03.mcap",
    ]


def _module_without_guard(folder: Path) -> _background.Command:
    (folder / "my_study.py").write_text(
        f"import fulcrum_analysis as fa\nprint({MARK!r})\n"
        'fa.simulate_cohort("cohort", n_patients=2, seed=3)\n',
        encoding="utf-8",
    )
    return script_command(folder, ["-m", "my_study"])


@pytest.mark.slow
@_background.command(_module_without_guard)
def test_a_module_run_with_python_m_and_no_guard_runs_once(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    proc, folder = _background.result(request.node.nodeid, _module_without_guard, tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count(MARK) == 1, proc.stdout
    assert len(list((folder / "cohort").glob("*.mcap"))) == 2
