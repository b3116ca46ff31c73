"""``--scheduler`` at an address where no Dask scheduler answers: one line, in bounded time."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fulcrum_analysis import _dask
from fulcrum_analysis.cli import app

pytest.importorskip("distributed")
runner = CliRunner()


@pytest.fixture
def mute_port() -> Iterator[int]:
    """A port on 127.0.0.1 that accepts connections and never says a word (stops by itself
    after 20 s at most, or at the test's end)."""
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(0.2)
    done = threading.Event()
    held: list[socket.socket] = []

    def serve() -> None:
        end = time.monotonic() + 20
        while not done.is_set() and time.monotonic() < end:
            try:
                held.append(server.accept()[0])
            except TimeoutError:
                pass
        for conn in held:
            conn.close()
        server.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    yield server.getsockname()[1]
    done.set()
    thread.join(5)


@pytest.mark.slow  # the CLI's first run imports everything (some 5 s) before the timed wait
def test_a_port_that_accepts_and_never_answers_is_one_line_within_the_timeout(
    tmp_path: Path, mute_port: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(_dask, "CONNECT_TIMEOUT_S", 1.0)
    address = f"tcp://127.0.0.1:{mute_port}"
    out = ["report", str(tmp_path), "-o", str(tmp_path / "r")]
    # a first command (the CLI's lazy imports, distributed's) before the clock starts: only the
    # wait is timed
    assert runner.invoke(app, [*out, "--scheduler", "foo bar"]).exit_code == 1
    start = time.monotonic()
    res = runner.invoke(app, ["report", str(tmp_path), "-o", str(tmp_path / "r"),
                              "--scheduler", address])  # fmt: skip
    seconds = time.monotonic() - start
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {address}: nothing there answered as a Dask scheduler within 1 s; start one "
        "with `dask scheduler` and give its tcp://host:port\n"
    )
    assert seconds < 4, seconds  # the timeout, and the extra second left to connect's own
    assert not (tmp_path / "r").exists()


@pytest.mark.slow  # a child process: its imports take most of the 12 s
def test_a_malformed_address_is_one_line_and_no_traceback_at_exit(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, "-m", "fulcrum_analysis.cli", "report", str(tmp_path), "-o",
         str(tmp_path / "r"), "--scheduler", "foo bar"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert res.returncode == 1
    assert res.stderr == (
        "error: foo bar: no Dask scheduler answers there (ValueError: missing port number in "
        "address 'foo bar'); start one with `dask scheduler` and give its tcp://host:port\n"
    )
