"""A CSV of poses read directly by every loading command (issue 20 item 1).

``validate``, ``analyze``, ``replay`` and ``report`` read a ``.csv`` file through the same reader
as ``convert`` (io/_csv.py) with the same ``--units``, ``--time-unit`` and ``--events`` options:
a CSV analysed in one command equals the CSV converted and then analysed.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import axis_to_quaternion, write_session
from fulcrum_analysis.session import BiopsyEvent, Session

from .test_lab_recordings import NOTE, TRUE_A_MM, assert_lab_document, pivoting

runner = CliRunner()
SITES = ("RBL", "LBL", "RAM", "LAM")


def write_csv(session: Session, path: Path, *, mm: bool = False) -> Path:
    """The session's poses as a CSV (t in s from 0, W in m or mm, quaternions)."""
    q = axis_to_quaternion(session.axis)
    t = (session.stamp_ns - session.stamp_ns[0]) / 1e9
    wrist = session.wrist_mm if mm else session.wrist_mm / 1000
    rows = ["t,wx,wy,wz,qx,qy,qz,qw"] + [
        ",".join(repr(float(v)) for v in (t[k], *wrist[k], *q[k])) for k in range(t.size)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


def write_events(path: Path, times_s: list[float]) -> Path:
    rows = ["t,site"] + [f"{t!r},{SITES[i % len(SITES)]}" for i, t in enumerate(times_s)]
    path.write_text("\n".join(rows) + "\n")
    return path


def run(*args: str) -> tuple[int, str, str]:
    res = runner.invoke(app, [str(a) for a in args])
    return res.exit_code, res.stdout, res.stderr


def test_analyze_reads_a_csv_without_events_as_a_lab_recording(tmp_path: Path) -> None:
    csv = write_csv(pivoting(n=400), tmp_path / "pivot.csv", mm=True)
    code, out, err = run("analyze", csv, "--units", "mm", "--probe-length-mm", "300")
    assert code == 0, err
    assert err.splitlines() == [NOTE]
    assert "lab recording (no biopsy sites)" in out and "fulcrum A " in out
    code, out, err = run("analyze", csv, "--units", "mm", "--probe-length-mm", "300", "--json", "-")
    assert code == 0, err
    doc = json.loads(out)
    assert_lab_document(doc)
    sd = np.asarray(doc["fulcrum_sd_serial_mm"])  # the planted pivot within 4 sd of the fit
    assert (np.abs(np.asarray(doc["fulcrum_mm"]) - TRUE_A_MM) < 4 * sd + 1e-9).all()
    # read in metres, the positions are 1000x too far and refused, not silently wrong
    code, _, err = run("analyze", csv, "--probe-length-mm", "300")
    assert code == 1 and err.startswith(f"error: {csv}: ") and "\n" not in err.strip()


def test_a_csv_with_events_analysed_directly_equals_it_converted(tmp_path: Path) -> None:
    csv = write_csv(pivoting(n=1500), tmp_path / "p7.csv")
    events = write_events(tmp_path / "ev.csv", [3.0, 9.5, 15.25, 22.0, 27.5])
    opts = ("--events", events, "--probe-length-mm", "300")
    code, out, err = run("analyze", csv, *opts, "--json", "-")
    assert code == 0, err
    direct = json.loads(out)
    assert direct["source"] == "clinical" and direct["n_sites"] == 5
    mcap = tmp_path / "p7.mcap"
    code, _, err = run("convert", csv, *opts, "-o", mcap)
    assert code == 0, err
    code, out, err = run("analyze", mcap, "--json", "-")
    assert code == 0, err
    converted = json.loads(out)
    np.testing.assert_allclose(direct["fulcrum_mm"], converted["fulcrum_mm"], rtol=0, atol=1e-9)
    assert [s["site"] for s in direct["sites"]] == [s["site"] for s in converted["sites"]]
    for a, b in zip(direct["sites"], converted["sites"], strict=True):
        np.testing.assert_allclose(a["error_norm_mm"], b["error_norm_mm"], rtol=0, atol=1e-9)
    # the converted file holds metres: equal to the mm -> m -> mm round trip
    assert abs(direct["mean_error_norm_mm"] - converted["mean_error_norm_mm"]) < 1e-9
    # validate and replay read it too
    code, out, err = run("validate", csv, *opts)
    assert code == 0 and out.startswith(f"ok: {csv}"), out + err
    code, out, err = run("replay", csv, *opts, "--csv", tmp_path / "replay.csv")
    assert code == 0, err
    assert (tmp_path / "replay.csv").read_text().count("\n") > 1


def test_events_apply_to_csv_input_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    write_events(tmp_path / "ev.csv", [1.0])
    (tmp_path / "x.mcap").write_bytes(b"")
    for command in (["analyze", "x.mcap"], ["validate", "ev.csv", "x.mcap"]):
        res = runner.invoke(app, [*command, "--events", "ev.csv"])
        assert res.exit_code == 2, res.output
        box = " ".join(re.sub(r"[─│╭╮╰╯]", " ", res.stderr[res.stderr.index("Error") :]).split())
        assert box == "Error Invalid value for --events: applies to CSV input only, not x.mcap"


@pytest.mark.slow
def test_a_cohort_folder_may_hold_csv_sessions(tmp_path: Path) -> None:
    cohort = tmp_path / "cohort"
    cohort.mkdir()
    s = pivoting(n=600, seed=1)
    events = (BiopsyEvent(int(s.stamp_ns[150]), "RBL"), BiopsyEvent(int(s.stamp_ns[450]), "LAM"))
    meta = {"patient_id": "P1", "source": "clinical", "probe_length_m": "0.3"}
    write_session(Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, events, meta),
                  cohort / "p1.mcap")  # fmt: skip
    write_csv(pivoting(n=600, seed=5), cohort / "pivot.csv")
    out = tmp_path / "report"
    code, stdout, err = run(
        "report", cohort, "-o", out, "-j", "1", "--window-s", "4", "--probe-length-mm", "300"
    )
    assert code == 0, stdout + err
    summary = json.loads((out / "summary.json").read_text())
    assert [p["patient"] for p in summary["patients"]] == ["P1"]
    (entry,) = summary["lab_sessions"]
    assert entry["patient"] == "pivot" and entry["n_samples"] == 600
    code, stdout, err = run(
        "analyze",
        cohort / "pivot.csv",
        "--window-s",
        "4",
        "--probe-length-mm",
        "300",
        "--json",
        "-",
    )
    assert code == 0, err
    ref = json.loads(stdout)
    np.testing.assert_allclose(
        [entry["ax_mm"], entry["ay_mm"], entry["az_mm"]], ref["fulcrum_mm"], rtol=0, atol=1e-9
    )


def with_times(path: Path, cells: list[str]) -> Path:
    """The CSV at ``path`` with its ``t`` cells replaced by ``cells`` (one per row)."""
    head, *rows = path.read_text().splitlines()
    assert len(rows) == len(cells)
    path.write_text(
        "\n".join([head] + [f"{c},{r.split(',', 1)[1]}" for c, r in zip(cells, rows, strict=True)])
        + "\n"
    )
    return path


@pytest.mark.parametrize(
    ("written", "unit", "problem"),
    [
        ("ms", "s", "t read in s (--time-unit s) spans 33.3 h at 0.05 Hz (median step), not a "
         "tracker's or robot's log (2 Hz to 20 kHz, at most 24 h): t is likely in ms "
         "(--time-unit ms)"),
        ("s", "ms", "t read in ms (--time-unit ms) spans 120 ms at 50 kHz (median step), not a "
         "tracker's or robot's log (2 Hz to 20 kHz, at most 24 h): t is likely in s "
         "(--time-unit s)"),
        ("ms", "ns", "t read in ns (--time-unit ns) spans 120 us at 50 MHz (median step), not a "
         "tracker's or robot's log (2 Hz to 20 kHz, at most 24 h): t is likely in ms "
         "(--time-unit ms)"),
    ],
    ids=["ms-read-as-s", "s-read-as-ms", "ms-read-as-ns"],
)  # fmt: skip
def test_a_csv_read_in_the_wrong_time_unit_gets_a_plausibility_note(
    tmp_path: Path, written: str, unit: str, problem: str
) -> None:
    # two minutes at 50 Hz, t in ms (integers) or in s
    n = 6000
    cells = [str(20 * k) for k in range(n)] if written == "ms" else [repr(k / 50) for k in range(n)]
    csv = with_times(write_csv(pivoting(n=n), tmp_path / "poses.csv"), cells)
    before = csv.read_bytes()
    code, _, err = run("analyze", csv, "--time-unit", unit, "--probe-length-mm", "300")
    assert code == 0, err
    assert err.splitlines() == [f"note: {csv}: {problem}", NOTE]
    assert csv.read_bytes() == before
    # in its own unit: plausible, no note
    code, _, err = run("analyze", csv, "--time-unit", written, "--probe-length-mm", "300")
    assert code == 0, err
    assert err.splitlines() == [NOTE]
    assert csv.read_bytes() == before


def test_real_tracker_and_robot_logs_never_trip_the_time_unit_note() -> None:
    from fulcrum_analysis.io._csv import time_unit_note

    def log(hz: float, seconds: float) -> np.ndarray:
        return np.round(np.arange(int(hz * seconds) + 1) * (1e9 / hz)).astype(np.int64)

    # optical and electromagnetic trackers, robot controllers, motion capture, 10 s to 8 h
    for hz, seconds in [(20, 10), (40, 3600), (60, 8 * 3600), (1000, 2 * 3600), (8000, 600)]:
        assert time_unit_note(log(hz, seconds), "s", "x.csv") is None, (hz, seconds)
    # the 210 h at 0.01 Hz: 12.6 minutes at 10 Hz in ms
    assert time_unit_note(log(0.01, 210 * 3600), "s", "x.csv") == (
        "x.csv: t read in s (--time-unit s) spans 210 h at 0.01 Hz (median step), not a "
        "tracker's or robot's log (2 Hz to 20 kHz, at most 24 h): t is likely in ms "
        "(--time-unit ms)"
    )


@pytest.mark.parametrize(
    ("unit", "problem"),
    [
        ("s", "line 2, column t: '1700000000000000000' s is beyond the range of a stamp (a signed "
         "64-bit number of ns); is t in ns (--time-unit ns)?"),
        ("ms", "line 2, column t: '1700000000000000000' ms is beyond the range of a stamp (a "
         "signed 64-bit number of ns); is t in ns (--time-unit ns)?"),
    ],
    ids=["ns-read-as-s", "ns-read-as-ms"],
)  # fmt: skip
def test_ns_read_in_a_coarser_time_unit_is_one_line_naming_it(
    tmp_path: Path, unit: str, problem: str
) -> None:
    # ns stamps of 2023 read as s (the default) or ms overflow a stamp: refused in one line (it
    # wrapped round with a RuntimeWarning into "is not after line 2's", another problem)
    n = 600
    cells = [str(1_700_000_000 * 10**9 + 20_000_000 * k) for k in range(n)]
    csv = with_times(write_csv(pivoting(n=n), tmp_path / "poses.csv"), cells)
    before = csv.read_bytes()
    code, out, err = run("analyze", csv, "--time-unit", unit, "--probe-length-mm", "300")
    assert (code, out, err) == (1, "", f"error: {csv}: {problem}\n")
    assert csv.read_bytes() == before
    code, _, err = run("analyze", csv, "--time-unit", "ns", "--probe-length-mm", "300")
    assert (code, err.splitlines()) == (0, [NOTE])
