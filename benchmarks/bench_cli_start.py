"""How long does the command line take before it does anything, against numpy + typer alone?

Run: ``python benchmarks/bench_cli_start.py [--runs N]``

Starts, in turn, a reference process (``python -c "import numpy, typer"``, the least any typer
command on numpy can cost) and each of ``fulcrum-analysis --help``, ``analyze --help`` and
``analyze missing.mcap`` (a one-line error), ``--runs`` times each, alternating, and measures the
CPU time (user + system) of each child process by ``os.wait4``: the machine may be shared, and CPU
time, unlike wall time, does not count the time another process held the core. Prints the median
CPU time of each and its ratio to the reference's median (issue 25's goal: at most 1.5x). Beside
them, a typer app of one command on numpy (``--help``, and a command run): the floor typer itself
sets (its help is drawn with rich, and typer 0.2x coerces every parameter through pydantic).
The command line of this source tree runs (``python -m fulcrum_analysis.cli``).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL = 1.5
CLI = [sys.executable, "-m", "fulcrum_analysis.cli"]
#: A typer app of one command on numpy: what typer itself costs to show a help (rich) and to run
#: a command (typer 0.2x coerces every parameter through pydantic), the floor under ours.
MINIMAL = """
import sys
from pathlib import Path
import numpy, typer
app = typer.Typer()
@app.command()
def analyze(file: Path, window_s: float = 60.0) -> None:
    sys.exit(f"error: {file}: does not exist")
@app.command()
def info(file: Path) -> None:
    pass
app()
"""
CASES = {
    "python -c 'import numpy, typer'": [sys.executable, "-c", "import numpy, typer"],
    "minimal typer app: --help": [sys.executable, "-c", MINIMAL, "--help"],
    "minimal typer app: analyze missing.mcap": [sys.executable, "-c", MINIMAL, "analyze", "x"],
    "fulcrum-analysis --help": [*CLI, "--help"],
    "fulcrum-analysis analyze --help": [*CLI, "analyze", "--help"],
    "fulcrum-analysis analyze missing.mcap": [*CLI, "analyze", "missing.mcap"],
}


def cpu_seconds(cmd: list[str], cwd: str, env: dict[str, str]) -> float:
    """The CPU time (user + system) the process running ``cmd`` used, in seconds."""
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return usage.ru_utime + usage.ru_stime


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="runs of each command (default 7)")
    args = parser.parse_args()
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "100"}
    times: dict[str, list[float]] = {name: [] for name in CASES}
    with tempfile.TemporaryDirectory() as cwd:  # missing.mcap is missing there
        for _ in range(args.runs):
            for name, cmd in CASES.items():
                times[name].append(cpu_seconds(cmd, cwd, env))
    medians = {name: statistics.median(t) for name, t in times.items()}
    reference = medians[next(iter(CASES))]
    worst = 0.0
    for name, median in medians.items():
        ratio = median / reference
        if name.startswith("fulcrum-analysis"):
            worst = max(worst, ratio)
        spread = f"{min(times[name]):.3f}-{max(times[name]):.3f}"
        print(f"{name:40s} {median:6.3f} s CPU (median of {args.runs}, {spread})  {ratio:4.2f}x")
    verdict = "ok" if worst <= GOAL else f"over the goal of {GOAL}x"
    print(f"worst ratio of fulcrum-analysis {worst:.2f}x ({verdict})")
    return 0 if worst <= GOAL else 1


if __name__ == "__main__":
    sys.exit(main())
