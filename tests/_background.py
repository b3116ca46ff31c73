"""The suite's long subprocesses (the docs build, mypy) started as soon as collection ends.

Such a test is one command whose outcome the test then checks. Marked with :func:`command`, its
command is started by ``tests/conftest.py`` when the session starts, beside the tests that come
before it (on 2 cores the suite keeps one busy; this puts the second to work), and the test waits
for the result with :func:`result`. Run alone, or when it could not be started early, the test
runs the same command itself. Either way the same command runs and the test asserts the same.
"""

from __future__ import annotations

import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar


@dataclass(frozen=True)
class Command:
    """What to run, where, with which environment (``None``: the suite's)."""

    args: list[str]
    cwd: Path
    env: dict[str, str] | None = None


#: A test's command, made in a fresh folder of its own (its copies and outputs go there).
Make = Callable[[Path], Command]
F = TypeVar("F", bound=Callable[..., Any])


@dataclass
class _Job:
    proc: subprocess.Popen[bytes]
    folder: Path
    out: IO[bytes]
    err: IO[bytes]


_JOBS: dict[str, _Job] = {}


def command(make: Make) -> Callable[[F], F]:
    """Mark a test whose work is the command ``make(folder)`` gives, so it may start early."""

    def mark(test: F) -> F:
        test.background_command = make  # type: ignore[attr-defined]
        return test

    return mark


def start(nodeid: str, make: Make, base: Path) -> None:
    """Start the command of test ``nodeid`` in a new folder under ``base``."""
    folder = Path(tempfile.mkdtemp(prefix="background-", dir=base))
    cmd = make(folder)
    out, err = tempfile.TemporaryFile(dir=folder), tempfile.TemporaryFile(dir=folder)
    proc = subprocess.Popen(cmd.args, cwd=cmd.cwd, env=cmd.env, stdout=out, stderr=err)
    _JOBS[nodeid] = _Job(proc, folder, out, err)


def result(nodeid: str, make: Make, folder: Path) -> tuple[subprocess.CompletedProcess[str], Path]:
    """The finished command of test ``nodeid`` and its folder: the one started early, if any,
    else ``make(folder)`` run now."""
    job = _JOBS.pop(nodeid, None)
    if job is None:
        cmd = make(folder)
        done = subprocess.run(cmd.args, cwd=cmd.cwd, env=cmd.env, capture_output=True, text=True)
        return done, folder
    code = job.proc.wait()
    texts = []
    for f in (job.out, job.err):
        f.seek(0)
        texts.append(f.read().decode(errors="replace"))
        f.close()
    return subprocess.CompletedProcess(job.proc.args, code, *texts), job.folder


def stop_all() -> None:
    """End the commands no test waited for (a run stopped early, ``-x``)."""
    while _JOBS:
        _, job = _JOBS.popitem()
        if job.proc.poll() is None:
            job.proc.kill()
        job.proc.wait()
        job.out.close()
        job.err.close()
