"""The suite's long subprocesses (the docs build, mypy, the scripts ...) run beside the other tests.

Such a test is one command whose outcome the test then checks. Marked with :func:`command`, its
command is queued by ``tests/conftest.py`` when collection ends, and the queue's commands run one
after the other in a thread of their own, beside the tests (on 2 cores the suite keeps one busy;
this keeps the second busy, and never more than one command at a time: the tests that measure
times and memory see one core's worth of extra load). ``tests/conftest.py`` also runs these tests
last, so that their commands have had the whole run to finish; each waits for its result with
:func:`result`. A test whose command has not started yet takes it out of the queue and runs it
itself, as it does when run alone. Either way the same command runs and the test asserts the same.
"""

from __future__ import annotations

import functools
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TypeVar


@dataclass(frozen=True)
class Command:
    """What to run, where, with which environment (``None``: the suite's), for how long at most
    (s; ``None``: no bound)."""

    args: list[str]
    cwd: Path
    env: dict[str, str] | None = None
    timeout: float | None = None


#: A test's command, made in a fresh folder of its own (its copies and outputs go there).
Make = Callable[[Path], Command]
F = TypeVar("F", bound=Callable[..., Any])


@dataclass(eq=False)
class _Job:
    nodeid: str
    make: Make
    folder: Path
    proc: subprocess.Popen[bytes] | None = None
    started: float = 0.0
    out: IO[bytes] | None = None
    err: IO[bytes] | None = None
    cmd: Command | None = None
    failed: bool = False  # ``make`` raised (a skip, say): the test makes and runs it itself
    ended: threading.Event = field(default_factory=threading.Event)


_LOCK = threading.Lock()
_QUEUE: list[_Job] = []  # not started yet, in order
_JOBS: dict[str, _Job] = {}  # every job not yet handed to its test
_STOPPED = False
_LANE: threading.Thread | None = None


def command(make: Callable[..., Command], params: tuple[str, ...] = ()) -> Callable[[F], F]:
    """Mark a test whose work is the command ``make(folder)`` gives, so it may start early.

    A parametrized test names the parameters its command depends on: ``make(folder, **those)``
    (its test calls :func:`result` with ``functools.partial(make, **those)``).
    """

    def mark(test: F) -> F:
        test.background_command = (make, params)  # type: ignore[attr-defined]
        return test

    return mark


def bound(item: Any) -> Make | None:
    """The command of the pytest item ``item`` (its parameters bound), if it has one."""
    mark = getattr(getattr(item, "function", None), "background_command", None)
    if mark is None:
        return None
    make, params = mark
    if not params:
        return make  # type: ignore[no-any-return]
    return functools.partial(make, **{name: item.callspec.params[name] for name in params})


def start(nodeid: str, make: Make, base: Path) -> None:
    """Queue the command of test ``nodeid``, to be made and run in a new folder under ``base``."""
    global _LANE
    folder = Path(tempfile.mkdtemp(prefix="background-", dir=base))
    job = _Job(nodeid, make, folder)
    with _LOCK:
        _QUEUE.append(job)
        _JOBS[nodeid] = job
        if _LANE is None:
            _LANE = threading.Thread(target=_lane, name="background-commands", daemon=True)
            _LANE.start()


def _lane() -> None:
    """Run the queued commands one at a time, in order."""
    while True:
        with _LOCK:
            if _STOPPED or not _QUEUE:
                return
            job = _QUEUE.pop(0)
            # claimed by the lane: result() now waits for it instead of running it itself
            job.started = time.monotonic()
        try:
            job.cmd = job.make(job.folder)
            job.out = tempfile.TemporaryFile(dir=job.folder)
            job.err = tempfile.TemporaryFile(dir=job.folder)
            with _LOCK:
                if not _STOPPED:
                    job.proc = subprocess.Popen(
                        job.cmd.args, cwd=job.cmd.cwd, env=job.cmd.env, stdin=subprocess.DEVNULL,
                        stdout=job.out, stderr=job.err,
                    )  # fmt: skip
            if job.proc is not None:
                job.proc.wait()
        except BaseException:  # a skip too: the test makes it again, and reports
            job.failed = True
        finally:
            job.ended.set()


def _run_now(make: Make, folder: Path) -> subprocess.CompletedProcess[str]:
    cmd = make(folder)
    return subprocess.run(
        cmd.args, cwd=cmd.cwd, env=cmd.env, capture_output=True, text=True,
        stdin=subprocess.DEVNULL, timeout=cmd.timeout,
    )  # fmt: skip


def result(nodeid: str, make: Make, folder: Path) -> tuple[subprocess.CompletedProcess[str], Path]:
    """The finished command of test ``nodeid`` and its folder: the one run beside the tests, if
    it was, else ``make(folder)`` run now (raises ``subprocess.TimeoutExpired`` past the
    command's ``timeout``, counted from its start, as :func:`subprocess.run` does)."""
    with _LOCK:
        job = _JOBS.pop(nodeid, None)
        if job is not None and job in _QUEUE:  # not started: the test runs it itself, now
            _QUEUE.remove(job)
            job = None
    if job is None:
        return _run_now(make, folder), folder
    while not job.ended.wait(0.5):
        cmd, proc = job.cmd, job.proc
        if cmd is not None and cmd.timeout is not None and proc is not None:
            if time.monotonic() > job.started + cmd.timeout:
                proc.kill()
                job.ended.wait()
                raise subprocess.TimeoutExpired(cmd.args, cmd.timeout)
    if job.failed or job.proc is None:
        return _run_now(make, folder), folder
    assert job.cmd is not None and job.out is not None and job.err is not None
    texts = []
    for f in (job.out, job.err):
        f.seek(0)
        texts.append(f.read().decode(errors="replace"))
        f.close()
    return subprocess.CompletedProcess(job.cmd.args, job.proc.returncode, *texts), job.folder


def stop_all() -> None:
    """End the commands no test waited for (a run stopped early, ``-x``)."""
    global _STOPPED
    with _LOCK:
        _STOPPED = True
        _QUEUE.clear()
        jobs = list(_JOBS.values())
        _JOBS.clear()
    for job in jobs:
        if job.proc is not None and job.proc.poll() is None:
            job.proc.kill()
        if job.started:
            job.ended.wait()
        for f in (job.out, job.err):
            if f is not None:
                f.close()
