"""Hostile inputs through the real command line: stderr is the one line, nothing before it.

In a child interpreter with Python's default warning filters and logging (not pytest's, which
turn warnings into errors or capture them): no numpy RuntimeWarning, no trimesh or yourdfpy log
line precedes the error (issue 22).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fulcrum_analysis.io import write_session
from tests._fuzz import seed_session
from tests.test_io_hostile_bags import CSV_HEAD, CSV_ROWS, NS_ROWS, edited_model, ros1_bag
from tests.test_io_hostile_rosbag2 import folder

#: Runs each command of argv[1] (JSON) with file descriptor 2 on a file of its own; prints the
#: exit codes and stderrs as JSON. One interpreter for all (its start takes seconds on a loaded
#: machine); a warning shown once per place still shows in the first case that reaches it.
CHILD = """
import json, os, sys, tempfile
from fulcrum_analysis.cli import app
out = []
for args in json.loads(sys.argv[1]):
    with tempfile.TemporaryFile("w+") as f:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(f.fileno(), 2)
        try:
            app(args)
            code = 0
        except SystemExit as e:
            code = e.code
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
        f.seek(0)
        out.append([code, f.read()])
print(json.dumps(out))
"""


def stderrs_of(commands: list[list[str]]) -> list[tuple[int, str]]:
    """Exit code and stderr of each ``fulcrum-analysis ARGS``, in one fresh interpreter."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "PYTHONDEVMODE")}
    res = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(commands)],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert res.returncode == 0 and res.stderr == "", res.stderr
    return [(code, err) for code, err in json.loads(res.stdout.splitlines()[-1])]


def _ros1(tmp: Path, _: Path) -> tuple[list[str], str]:
    bag = ros1_bag(tmp / "cut.bag", chunk_bytes=4000)
    data = bag.read_bytes()
    bag.write_bytes(data[: len(data) // 2])
    return ["analyze", str(bag)], f"error: {bag}: "


def _rosbag2(tmp: Path, _: Path) -> tuple[list[str], str]:
    bag = folder(tmp / "bag")
    meta = bag / "metadata.yaml"
    old = "  - message_count: 400\n    topic_metadata:\n      name: /probe/pose\n"
    meta.write_text(meta.read_text().replace(old, old.replace("400", "lots")))
    return ["analyze", str(bag)], f"error: {meta}: topic /probe/pose: "


def _urdf(tmp: Path, session: Path) -> tuple[list[str], str]:
    model = edited_model(tmp, '<axis xyz="0 1 0"/>', '<axis xyz="1 0"/>')
    args = ["--robot", str(model), "--base-link", "robot_base", "--probe-link", "probe_tip"]
    return ["analyze", str(session), *args], f"error: {model}: joint 'reach': its axis has 2 "


def _csv_latin1(tmp: Path, _: Path) -> tuple[list[str], str]:
    csv = tmp / "poses.csv"
    csv.write_bytes((CSV_HEAD + ",caf\xe9\n" + CSV_ROWS).encode("latin-1"))
    return ["convert", str(csv), "-o", str(tmp / "s.mcap")], f"error: {csv}: line 1: byte 0xe9"


def _csv_ns(tmp: Path, _: Path) -> tuple[list[str], str]:
    csv = tmp / "poses.csv"
    csv.write_text(CSV_HEAD + "\n" + NS_ROWS.replace("1490000000,", "99999999999999999999,"))
    args = ["convert", str(csv), "-o", str(tmp / "s.mcap"), "--time-unit", "ns"]
    return args, f"error: {csv}: line 51, column t: "


CASES = {
    "ros1-cut": _ros1,
    "rosbag2-count-lots": _rosbag2,
    "urdf-axis-of-two": _urdf,
    "csv-latin-1": _csv_latin1,
    "csv-ns-int64": _csv_ns,
}


@pytest.mark.slow
def test_the_error_is_the_only_line_on_stderr(tmp_path: Path) -> None:
    session = tmp_path / "session.mcap"
    write_session(seed_session(), session)  # the model is read before the session
    commands, starts = [], []
    for name, case in CASES.items():
        (tmp_path / name).mkdir()
        args, start = case(tmp_path / name, session)
        commands.append(args)
        starts.append(start)
    for name, start, (code, err) in zip(CASES, starts, stderrs_of(commands), strict=True):
        assert code == 1, (name, err)
        assert err.startswith(start) and err.count("\n") == 1, (name, err)
