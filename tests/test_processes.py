"""Real processes: kill -9 and Ctrl-C of ``report`` and ``simulate cohort`` leave nothing behind.

Each test starts the command line in a subprocess of its own session (as a terminal would start
it: Ctrl-C reaches the whole process group), waits until its worker processes run, signals it,
and reads ``/proc`` for what is left.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import GENERATOR
from tests._report_sessions import make_session

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")

REPO = Path(__file__).resolve().parents[1]
#: Enough for the slowest step of these tests on a loaded machine (they take ~1 s when idle), s.
DEADLINE_S = 5.0


def sigint_as_in_a_terminal() -> None:
    """In the child, before it runs: Ctrl-C's signal handled by default, as a terminal's
    command has it. A suite started in the background (``nohup ... &``, some CI runners) has
    SIGINT ignored, every child inherits that, and Python then installs no handler of its own:
    the signal these tests send would be ignored, and the command run to its end."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str], cwd: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", "from fulcrum_analysis.cli import main; main()", *args],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=sigint_as_in_a_terminal,
    )


def _parents() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, state) of every process."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:  # ended meanwhile
            continue
        state, ppid = stat[stat.rindex(")") + 2 :].split()[:2]
        out[int(entry.name)] = (int(ppid), state)
    return out


def _descendants(pid: int, depth: int = 99) -> set[int]:
    table = _parents()
    found, level = set(), {pid}
    for _ in range(depth):
        level = {c for c, (pp, _) in table.items() if pp in level and c not in found}
        if not level:
            break
        found |= level
    return found


def _alive(pids: set[int]) -> set[int]:
    table = _parents()
    return {p for p in pids if p in table and table[p][1] != "Z"}


def _wait_for_workers(proc: subprocess.Popen[str], n: int) -> set[int]:
    """The descendants of ``proc`` once there are ``n`` of them (forkserver, tracker, workers)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        kids = _descendants(proc.pid)
        if len(kids) >= n:
            return kids
        if proc.poll() is not None:
            pytest.fail(f"ended before its workers started: {proc.communicate()}")
        time.sleep(0.05)
    pytest.fail("no worker processes after 60 s")


def _gone_within(pids: set[int], seconds: float) -> set[int]:
    deadline = time.monotonic() + seconds
    while _alive(pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    return _alive(pids)


def _end_group(proc: subprocess.Popen[str]) -> None:
    """Whatever the test found, leave no process of it running (its group shares its id)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four sessions, enough work for two workers during a few seconds."""
    d = tmp_path_factory.mktemp("cohort")
    for k in range(1, 5):
        write_session(make_session(f"p{k}", n=20000, seed=k), d / f"patient-0{k}.mcap")
    return d


@pytest.fixture(scope="module")
def uneven_cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A long session and two broken files: one worker works while the other waits."""
    d = tmp_path_factory.mktemp("uneven")
    write_session(make_session("long", n=100000), d / "a-long.mcap")
    for name in ("b-broken.mcap", "c-broken.mcap"):
        (d / name).write_bytes(b"not a recording")
    return d


def _wait_for_an_idle_worker(workers: set[int]) -> None:
    """Until a worker waits for work (blocked reading the pool's pipe), twice in a row."""
    deadline, seen = time.monotonic() + 60, 0
    while time.monotonic() < deadline:
        idle, known = False, False
        for pid in workers:
            try:
                wchan = Path(f"/proc/{pid}/wchan").read_text()
            except OSError:
                continue
            known |= wchan not in ("", "0")  # "0": the kernel does not tell
            idle |= "pipe" in wchan
        if not known:  # cannot see it: give the quick worker time to finish its broken files
            time.sleep(2.0)
            return
        seen = seen + 1 if idle else 0
        if seen >= 2:
            return
        time.sleep(0.1)
    pytest.fail("no idle worker after 60 s")


def _earlier_report(out: Path) -> None:
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"generator": GENERATOR}))


@pytest.mark.slow
@pytest.mark.parametrize("command", ["report", "simulate"])
def test_kill_9_leaves_no_process_behind(command: str, cohort: Path, tmp_path: Path) -> None:
    args = (
        ["report", str(cohort), "-o", "rep", "-j", "2"]
        if command == "report"
        else ["simulate", "cohort", "out", "-n", "2", "--rate-hz", "50", "-j", "2"]
    )
    proc = _start(args, tmp_path)
    try:
        kids = _wait_for_workers(proc, 4)  # resource tracker, forkserver, two workers
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert _gone_within(kids, DEADLINE_S) == set()
    finally:
        _end_group(proc)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["report", "simulate"])
def test_ctrl_c_ends_the_command_at_once_in_one_line(
    command: str, uneven_cohort: Path, tmp_path: Path
) -> None:
    if command == "report":
        _earlier_report(tmp_path / "rep")  # Ctrl-C while replacing an earlier report
        args = ["report", str(uneven_cohort), "-o", "rep", "-j", "2"]
    else:
        args = ["simulate", "cohort", "out", "-n", "2", "--rate-hz", "50", "-j", "2"]
    proc = _start(args, tmp_path)
    try:
        kids = _wait_for_workers(proc, 4)
        if command == "report":  # Ctrl-C reaches a worker that waits for work, too
            _wait_for_an_idle_worker(kids - _descendants(proc.pid, depth=1))
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        try:
            _, err = proc.communicate(timeout=DEADLINE_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"still running {DEADLINE_S} s after Ctrl-C")
        assert (proc.returncode, err) == (130, "interrupted\n")
        assert _gone_within(kids, DEADLINE_S) == set()
    finally:
        _end_group(proc)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    if command == "report":  # the earlier report is still there, whole
        assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["summary.json"]


_WRITE_REPORTS = """
import sys, time
from fulcrum_analysis.report.cohort import write_report
from fulcrum_analysis.report.patient import FailedSession
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    write_report([FailedSession("x.mcap", "", "x.mcap: broken")], sys.argv[1], workers=1)
"""


@pytest.mark.slow
def test_two_processes_writing_one_report_folder_are_serialised(tmp_path: Path) -> None:
    """Two processes replace one report again and again (a few hundred swaps in all)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    args = [sys.executable, "-c", _WRITE_REPORTS, str(tmp_path / "rep"), "3"]
    procs = [subprocess.Popen(args, env=env, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(timeout=60), p.communicate()[1]) for p in procs]
    assert results == [(0, ""), (0, "")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    assert json.loads((tmp_path / "rep" / "summary.json").read_text())["generator"] == GENERATOR


def _interrupt_when(proc: subprocess.Popen[str], ready: Path | None) -> tuple[int, str]:
    """Ctrl-C once ``ready`` exists (None: at once), then the exit code and stderr."""
    deadline = time.monotonic() + 60
    while ready is not None and not ready.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=DEADLINE_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {DEADLINE_S} s after Ctrl-C")
    return proc.returncode, err


def test_ctrl_c_while_one_worker_simulates_in_this_process(tmp_path: Path) -> None:
    # -j 1: the patients are simulated in a thread of the command, which Ctrl-C does not wait for
    proc = _start(["simulate", "cohort", "out", "-n", "2", "--rate-hz", "150", "-j", "1"], tmp_path)
    try:
        assert _interrupt_when(proc, tmp_path / "out") == (130, "interrupted\n")
    finally:
        _end_group(proc)


def test_ctrl_c_while_typer_builds_the_commands_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The moment the timed test below can miss: Ctrl-C inside ``app()`` before typer's own
    handling begins (while it turns the functions into click commands)."""
    import typer.main

    from fulcrum_analysis.cli import main

    def interrupted(*_: object, **__: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(typer.main, "get_command", interrupted)
    with pytest.raises(SystemExit) as exit:
        main()
    assert exit.value.code == 130 and exit.value.__cause__ is None
    assert capsys.readouterr().err == "interrupted\n"


def test_ctrl_c_while_the_commands_load(tmp_path: Path) -> None:
    proc = _start(["simulate", "cohort", "out"], tmp_path)
    try:
        time.sleep(0.3)  # Python runs, matplotlib and pandas are still being imported
        assert _interrupt_when(proc, None) == (130, "interrupted\n")
    finally:
        _end_group(proc)


_INTERRUPT_WHILE_PARSING = """
import sys
import typer.core
from fulcrum_analysis.cli import main

def interrupted(*args, **kwargs):
    raise KeyboardInterrupt  # Ctrl-C while typer reads the arguments (it imports pydantic then)

typer.core.TyperArgument.process_value = interrupted
sys.argv = ["fulcrum-analysis", "info", "x.mcap"]
main()
"""


def test_ctrl_c_while_typer_parses_the_arguments_is_one_line_too(tmp_path: Path) -> None:
    """typer turns a Ctrl-C caught while it parses into exit 130 without a word; the command
    line says 'interrupted', as everywhere else."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", _INTERRUPT_WHILE_PARSING], cwd=tmp_path,
                          env=env, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert (done.returncode, done.stderr) == (130, "interrupted\n")
