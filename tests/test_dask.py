"""``--scheduler``: the report and the simulated cohort on a real Dask cluster of worker processes.

One ``distributed.LocalCluster`` (two worker processes, one thread each) for the module; every
result is compared with the local pool's: the same report numbers and tables, the same bytes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from fulcrum_analysis import _dask
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import write_session
from fulcrum_analysis.report.cohort import report_cohort
from fulcrum_analysis.report.patient import PatientOptions
from tests._report_sessions import make_session
from tests.test_processes import sigint_as_in_a_terminal

distributed = pytest.importorskip("distributed")
#: a real cluster of worker processes: minutes on 2 cores, left out by ``-m "not slow"``
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()
#: Ctrl-C must end the command within this, s (the local pool's bound, tests/test_processes.py).
DEADLINE_S = 5.0


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    # the workers are new Python processes: they import this tree, as the command does
    os.environ["PYTHONPATH"] = os.pathsep.join(
        [str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])]
    )
    with distributed.LocalCluster(
        # ":0": the scheduler's HTTP server starts even without a dashboard, on 8787 unless told
        # otherwise, and a busy 8787 (another cluster on the machine) is a warning, so an error here
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
    ) as c:
        yield c


@pytest.fixture(scope="module")
def cohort(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three good sessions and a truncated one."""
    d = tmp_path_factory.mktemp("cohort")
    for k in (1, 2, 3):
        write_session(make_session(f"patient-0{k}", n=800, seed=k), d / f"patient-0{k}.mcap")
    good = (d / "patient-01.mcap").read_bytes()
    (d / "patient-04.mcap").write_bytes(good[: len(good) // 2])
    return d


def _numbers(doc: Any) -> Any:
    """summary.json without what says when and how it was made."""
    doc = dict(doc)
    doc.pop("provenance")
    return doc


def test_report_on_the_cluster_equals_the_local_one(
    cluster: Any, cohort: Path, tmp_path: Path
) -> None:
    local, remote = tmp_path / "local", tmp_path / "remote"
    res = runner.invoke(app, ["report", str(cohort), "-o", str(local), "-j", "1",
                              "--window-s", "15"])  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["report", str(cohort), "-o", str(remote), "--window-s", "15",
                              "--scheduler", cluster.scheduler_address])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "3 session(s) analysed, 1 failed" in res.stdout
    # the session that fails on a worker is listed as any other failure, in the same words
    (warning,) = [ln for ln in res.stderr.splitlines() if ln.startswith("warning: skipped")]
    assert warning.startswith(f"warning: skipped {cohort / 'patient-04.mcap'}: file is truncated")
    a = json.loads((local / "summary.json").read_text())
    b = json.loads((remote / "summary.json").read_text())
    assert _numbers(a) == _numbers(b)
    assert a["failed"] == b["failed"] and a["failed"][0]["file"] == "patient-04.mcap"
    for table in sorted((local / "tables").iterdir()):
        assert (remote / "tables" / table.name).read_bytes() == table.read_bytes(), table.name
    for name in ("01-patient-01.json", "03-patient-03.json"):
        assert (remote / "patients" / name).read_bytes() == (local / "patients" / name).read_bytes()
    assert sorted(p.name for p in (remote / "figures").iterdir()) == sorted(
        p.name for p in (local / "figures").iterdir()
    )


def test_the_progress_follows_the_clusters_futures(
    cluster: Any, cohort: Path, tmp_path: Path
) -> None:
    seen: list[tuple[int, int]] = []
    with _dask.cluster_executor(cluster.scheduler_address) as ex:
        rep = report_cohort(cohort, tmp_path / "r", executor=ex,
                            options=PatientOptions(window_s=None),
                            progress=lambda d, t: seen.append((d, t)))  # fmt: skip
    # the 4 sessions (one of them broken), counted one by one as the cluster's futures
    # complete; the figures and the writing are not counted as more sessions
    assert seen == [(k, 4) for k in range(5)]
    assert [r.patient_id for r in rep.results] == ["patient-01", "patient-02", "patient-03"]


def test_simulated_cohort_on_the_cluster_has_the_local_bytes(cluster: Any, tmp_path: Path) -> None:
    args = ["--patients", "2", "--rate-hz", "20", "--seed", "3"]
    res = runner.invoke(app, ["simulate", "cohort", str(tmp_path / "local"), "-j", "2", *args])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["simulate", "cohort", str(tmp_path / "remote"), *args,
                              "--scheduler", cluster.scheduler_address])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert f"wrote 2 session(s) (seed 3) to {tmp_path / 'remote'}" in res.stdout
    local = sorted((tmp_path / "local").iterdir())
    assert [p.name for p in local] == ["foxglove-layout.json", "patient-01.mcap", "patient-02.mcap"]
    for p in local:
        assert (tmp_path / "remote" / p.name).read_bytes() == p.read_bytes(), p.name
    assert sorted(p.name for p in (tmp_path / "remote").iterdir()) == [p.name for p in local]


def test_scheduler_usage_and_connection_errors(
    cohort: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    res = runner.invoke(app, ["report", str(cohort), "-o", str(tmp_path / "r"), "-j", "2",
                              "--scheduler", "tcp://127.0.0.1:1"])  # fmt: skip
    assert res.exit_code == 2
    assert "give --scheduler or --workers, not both" in " ".join(
        res.stderr.replace("│", " ").split()
    )
    monkeypatch.setattr(_dask, "CONNECT_TIMEOUT_S", 0.5)
    res = runner.invoke(app, ["simulate", "cohort", str(tmp_path / "s"),
                              "--scheduler", "tcp://127.0.0.1:1"])  # fmt: skip
    assert res.exit_code == 1
    (line,) = res.stderr.splitlines()
    assert line.startswith("error: tcp://127.0.0.1:1: no Dask scheduler answers there (")
    assert line.endswith("start one with `dask scheduler` and give its tcp://host:port")
    assert not (tmp_path / "s").exists() and not (tmp_path / "r").exists()


def test_ctrl_c_with_a_scheduler_ends_at_once(cluster: Any, cohort: Path, tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", "from fulcrum_analysis.cli import main; main()", "report",
         str(cohort), "-o", str(tmp_path / "r"), "--scheduler", cluster.scheduler_address],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, preexec_fn=sigint_as_in_a_terminal,
    )  # fmt: skip
    try:
        with distributed.Client(cluster.scheduler_address, set_as_default=False) as client:

            def tasks() -> int:
                return int(
                    client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
                )

            deadline = time.monotonic() + 60
            # the command has handed its sessions to the cluster
            while time.monotonic() < deadline and proc.poll() is None and not tasks():
                time.sleep(0.02)
            assert proc.poll() is None, proc.communicate()
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
            try:
                _, err = proc.communicate(timeout=DEADLINE_S)
            except subprocess.TimeoutExpired:
                pytest.fail(f"still running {DEADLINE_S} s after Ctrl-C")
            assert (proc.returncode, err) == (130, "interrupted\n")
            assert not (tmp_path / "r").exists()
            # its tasks are cancelled on the cluster: nothing of it is left there
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and tasks():
                time.sleep(0.1)
            assert tasks() == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
