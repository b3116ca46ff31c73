"""Local process pools start from a forkserver, below the layers (sim and cli use the same one)."""

from __future__ import annotations

import ast
import concurrent.futures
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

import fulcrum_analysis._pool as pool_module
from fulcrum_analysis._pool import local_process_pool
from fulcrum_analysis.cli import app
from fulcrum_analysis.sim.procedure import ProcedureParams

FAST = ProcedureParams(
    rate_hz=10.0,
    survey_s=(10.0, 15.0),
    survey_points=3,
    move_s=(1.5, 2.5),
    pause_s=(0.5, 1.0),
    via_points=(0, 1),
    hold_s=(4.0, 6.0),
)


def _pids(delay_s: float) -> tuple[int, int]:
    time.sleep(delay_s)  # keeps the worker busy, so that a second worker would be started
    return os.getpid(), os.getppid()


def test_local_process_pool_starts_workers_from_a_forkserver() -> None:
    with local_process_pool(1) as pool:
        assert pool.submit(abs, -3).result() == 3
        seen = list(pool.map(_pids, [0.05] * 6))
    # forked from the forkserver, not from this process (fork and spawn children are ours),
    # and one worker for workers=1 however many tasks wait
    assert os.getpid() not in {parent for _, parent in seen}
    assert len({pid for pid, _ in seen}) == 1


def test_pool_module_imports_nothing_of_the_package() -> None:
    """The forkserver preloads this module: at its import it imports nothing of the package
    (which would load numpy, pandas ... in the server). The error for a too long TMPDIR is
    imported where it is raised."""
    tree = ast.parse(Path(pool_module.__file__).read_text(encoding="utf-8"))
    top = [a.name for n in tree.body if isinstance(n, ast.Import) for a in n.names] + [
        n.module or "" for n in tree.body if isinstance(n, ast.ImportFrom)
    ]
    assert top and not [m for m in top if m.startswith("fulcrum_analysis")]


def test_a_temporary_folder_too_long_for_the_servers_socket_is_one_line(tmp_path: Path) -> None:
    """The forkserver's Unix socket is made in the temporary folder, and its path is limited to
    about 100 bytes: a deep TMPDIR (a test's folder, some clusters) gave an OSError traceback."""
    deep = tmp_path / ("d" * 60) / ("e" * 60)
    deep.mkdir(parents=True)
    code = (
        "from fulcrum_analysis._pool import local_process_pool\n"
        "from fulcrum_analysis.errors import InvalidInputError\n"
        "try:\n    local_process_pool(1)\n"
        "except InvalidInputError as err:\n    print(err)\n"
    )
    env = {**os.environ, "TMPDIR": str(deep), "PYTHONPATH": str(Path(__file__).parents[1])}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout == (
        f"cannot start the worker processes: the temporary folder {deep} ({len(str(deep))} "
        "characters) is too long a path for the socket that starts them; set TMPDIR to a "
        "shorter folder (such as /tmp)\n"
    )


class _Recorder:
    """Stands in for local_process_pool: records the workers asked for, runs in one thread."""

    def __init__(self) -> None:
        self.workers: list[int] = []

    def __call__(self, workers: int) -> concurrent.futures.Executor:
        self.workers.append(workers)
        return concurrent.futures.ThreadPoolExecutor(max_workers=1)


def test_simulate_cohort_default_pool_is_the_local_process_pool(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.sim import cohort as sim_cohort

    recorder = _Recorder()
    monkeypatch.setattr(sim_cohort, "local_process_pool", recorder)
    (path,) = sim_cohort.simulate_cohort(tmp_path, 1, seed=2, procedure=FAST)
    assert recorder.workers == [1] and path.is_file()


def test_cli_simulate_cohort_uses_the_local_process_pool(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fulcrum_analysis.cli import simulate as cli_simulate

    recorder = _Recorder()
    monkeypatch.setattr(cli_simulate, "local_process_pool", recorder)
    args = ["simulate", "cohort", "--patients", "1", "--rate-hz", "5"]
    res = CliRunner().invoke(app, [*args, str(tmp_path / "a"), "--workers", "2"])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, [*args, str(tmp_path / "b")])
    assert res.exit_code == 0, res.output
    assert recorder.workers == [2, 1]  # default: one per CPU, at most one per patient


_CTRL_C_AT_BIRTH = """
import multiprocessing, os, signal, sys, time
sys.path.insert(0, sys.argv[1])
from fulcrum_analysis._pool import local_process_pool
from tests.test_pool import interrupt_myself

if __name__ == "__main__":
    with local_process_pool(1) as pool:
        pool.submit(int).result()
    # a bare process of the same server, without the pool's initializer: a worker at birth
    p = multiprocessing.get_context("forkserver").Process(target=interrupt_myself)
    p.start()
    p.join(20)
    print(p.exitcode)
"""


def interrupt_myself() -> None:
    """Ctrl-C to oneself, as a worker that the terminal's SIGINT reaches before its initializer."""
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)


def test_a_worker_ignores_ctrl_c_from_birth(tmp_path: Path) -> None:
    # a fresh interpreter: the forkserver is one per process, and this one's may run already
    script = tmp_path / "ctrl_c_at_birth.py"
    script.write_text(_CTRL_C_AT_BIRTH)
    res = subprocess.run(
        [sys.executable, str(script), str(Path(__file__).resolve().parents[1])],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (res.returncode, res.stdout, res.stderr) == (0, "0\n", "")
