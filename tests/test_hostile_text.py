"""Hostile text from files: CSV formulas, terminal escapes, odd ids, numpy warnings (issue 9).

Each test plants the hostile text in a real file (or a table of the report) and checks what a
user sees, exactly: the CSV cell, the terminal line, the output file name.
"""

from __future__ import annotations

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from fulcrum_analysis._text import printable
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import _cdr, _schemas, read_session, write_session
from fulcrum_analysis.io.mcap import ChannelData, write_mcap
from fulcrum_analysis.report.cohort import report_cohort, safe_name, write_report
from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.tables import csv_text, write_csv
from tests._report_sessions import make_session
from tests.test_io_errors import good_arrays, write_raw

runner = CliRunner()
OPTS = PatientOptions(window_s=None, max_lines=20, max_trajectory_points=50)

FORMULA = '=HYPERLINK("http://x","click")'
#: ESC[2J clears the screen; the OSC sequence retitles the terminal window.
ESCAPES = "P\x1b[2J\x1b]0;owned\x07"
ESCAPES_SHOWN = "P\\x1b[2J\\x1b]0;owned\\x07"
#: An OSC 8 hyperlink in a topic name.
EVIL_TOPIC = "/probe/pose\x1b]8;;http://evil/\x07"
EVIL_TOPIC_SHOWN = "/probe/pose\\x1b]8;;http://evil/\\x07"


def _invoke(*args: str):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = runner.invoke(app, list(args))
    assert caught == [], [str(w.message) for w in caught]
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res


def _is_hold_warning(line: str) -> bool:
    """The note on a core outside a locked hold (make_session's probe never stops)."""
    return re.search(r"core \S+ at [0-9.]+ s is not inside a locked hold", line) is not None


def _no_escape(text: str) -> None:
    assert "\x1b" not in text and "\x07" not in text and "\u202e" not in text


# -- 14: CSV formula injection ----------------------------------------------------------------


def test_csv_cells_that_start_a_formula_are_neutralised() -> None:
    frame = pd.DataFrame(
        {
            "text": [FORMULA, "+1+1", "-2+3", "@SUM(A1:A9)", "\tx", "-5", "+1.5e3", "a=b"],
            "value": [-1.5, 2.0, -3.25e-7, 0.0, -0.0, 7.0, 8.0, 9.0],
        }
    )
    assert csv_text(frame) == (
        "text,value\n"
        '"\'=HYPERLINK(""http://x"",""click"")",-1.5\n'
        "'+1+1,2\n"
        "'-2+3,-3.25e-07\n"
        "'@SUM(A1:A9),0\n"
        "'\tx,-0\n"
        "-5,7\n"
        "+1.5e3,8\n"
        "a=b,9\n"
    )
    assert frame["text"].iloc[0] == FORMULA  # the caller's frame is not changed


def test_a_carriage_return_in_a_cell_neither_starts_a_formula_nor_a_row(tmp_path: Path) -> None:
    frame = pd.DataFrame({"text": ["\rx", "a\rb", "c"], "value": [1.0, -2.0, 3.5]})
    assert csv_text(frame) == 'text,value\r\n"\'\rx",1\r\n"a\rb",-2\r\nc,3.5\r\n'
    write_csv(frame, tmp_path / "t.csv")
    back = pd.read_csv(tmp_path / "t.csv")
    assert list(back["text"]) == ["'\rx", "a\rb", "c"]
    assert list(back["value"]) == [1.0, -2.0, 3.5]


def test_report_tables_neutralise_a_formula_id(tmp_path: Path) -> None:
    res = result_from_session(make_session(FORMULA, n=600, seed=4), OPTS, file_name="=cmd.mcap")
    rep = write_report([res], tmp_path / "r", workers=1)
    for table in ("patients", "sites"):
        text = (tmp_path / "r" / "tables" / f"{table}.csv").read_text()
        row = text.splitlines()[1]
        assert row.startswith('"\'=HYPERLINK(""http://x"",""click"")",01-HYPERLINK_http_x_click,')
        assert ",'=cmd.mcap," in row
        back = pd.read_csv(tmp_path / "r" / "tables" / f"{table}.csv")
        assert back["patient"].iloc[0] == "'" + FORMULA
    sites = pd.read_csv(tmp_path / "r" / "tables" / "sites.csv")
    assert sites["ex_mm"].dtype == np.float64 and (sites["ex_mm"] < 0).any()  # numbers stay numbers
    np.testing.assert_allclose(sites["ex_mm"], rep.sites["ex_mm"], rtol=1e-9)
    # the in-memory tables and the JSON keep the id as it is
    assert rep.patients["patient"].iloc[0] == FORMULA
    doc = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert doc["patients"][0]["patient"] == FORMULA


def test_replay_csv_neutralises_the_patient_id(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_session(make_session(FORMULA, n=600, seed=4), path)
    res = _invoke("replay", str(path), "--csv", str(tmp_path / "scores.csv"))
    assert res.exit_code == 0, res.output
    rows = (tmp_path / "scores.csv").read_text().splitlines()
    assert rows[0].startswith("patient_id,")
    assert all(r.startswith('"\'=HYPERLINK(""http://x"",""click"")",') for r in rows[1:])
    res = _invoke("replay", str(path), "--csv", "-")
    assert res.stdout.splitlines()[1:] == rows[1:]


def test_write_csv_writes_what_csv_text_says(tmp_path: Path) -> None:
    frame = pd.DataFrame({"a": ["@x", "y"], "b": [1.0, -2.0]})
    write_csv(frame, tmp_path / "t.csv")
    assert (tmp_path / "t.csv").read_bytes() == csv_text(frame).encode("utf-8")
    # the package's own labels (Table 1's step directions) may be declared verbatim
    directions = pd.DataFrame({"direction": ["+x", "-z"], "who": ["+x", "-z"]})
    assert csv_text(directions, verbatim=("direction",)) == "direction,who\n+x,'+x\n-z,'-z\n"


# -- 15: terminal escapes ----------------------------------------------------------------------


def test_printable_escapes_what_a_terminal_would_obey() -> None:
    assert printable(ESCAPES) == ESCAPES_SHOWN
    assert printable("a\nb\rc\td") == "a\\nb\\rc\\td"
    assert printable("x\u202ey\u2066z") == "x\\u202ey\\u2066z"  # bidirectional controls
    assert printable("\x9b2J") == "\\x9b2J"  # the C1 form of ESC[
    assert printable("Müller-Łódź 患者 \\x1b") == "Müller-Łódź 患者 \\x1b"  # printable: kept
    assert printable(Path("/tmp/a\x1bb")) == "/tmp/a\\x1bb"


@pytest.fixture
def evil_id_file(tmp_path: Path) -> Path:
    path = tmp_path / "evil.mcap"
    write_session(make_session(ESCAPES, n=600, seed=4), path)
    return path


@pytest.fixture
def evil_topic_file(tmp_path: Path) -> Path:
    """A file whose only pose channel is named with an OSC 8 hyperlink (so no /probe/pose)."""
    stamp, pos, quat, _ = good_arrays()
    path = tmp_path / "topic.mcap"
    pose = _schemas.POSE_STAMPED
    chans = [
        ChannelData(
            EVIL_TOPIC,
            pose,
            _schemas.full_text(pose),
            stamp,
            _cdr.encode_pose_stamped(stamp, pos, quat, "robot_base"),
        )
    ]
    meta = {"format_version": "1", "patient_id": "P1", "source": "lab", "probe_length_m": "0.25"}
    write_mcap(path, chans, metadata=[("fulcrum_analysis.session", meta)])
    return path


def test_analyze_shows_an_id_with_escapes_escaped(evil_id_file: Path) -> None:
    res = _invoke("analyze", str(evil_id_file))
    assert res.exit_code == 0, res.output
    _no_escape(res.output)
    assert f"patient {ESCAPES_SHOWN}: 600 samples over 59.9 s, 15 biopsy events" in res.stdout


def test_errors_quoting_a_topic_name_are_one_escaped_line(evil_topic_file: Path) -> None:
    for command in ("analyze", "replay"):
        res = _invoke(command, str(evil_topic_file))
        assert res.exit_code == 1 and res.stdout == ""
        _no_escape(res.stderr)
        (line,) = res.stderr.splitlines()
        assert line == (
            f"error: {evil_topic_file}: no /probe/pose topic (geometry_msgs/msg/PoseStamped, "
            f"the probe pose); topics found: {EVIL_TOPIC_SHOWN}; name the pose topic with "
            "--pose-topic"
        )


def test_validate_and_info_show_topic_names_escaped(evil_topic_file: Path) -> None:
    res = _invoke("validate", str(evil_topic_file))
    assert res.exit_code == 1
    _no_escape(res.output)
    (line,) = res.stdout.splitlines()
    assert line.startswith(f"invalid: {evil_topic_file}: ") and EVIL_TOPIC_SHOWN in line
    res = _invoke("info", str(evil_topic_file))
    assert res.exit_code == 0
    _no_escape(res.output)
    assert any(
        re.fullmatch(rf"  \(\d+\) {re.escape(EVIL_TOPIC_SHOWN)}\s+50 msgs .*", ln)
        for ln in res.stdout.splitlines()
    ), res.stdout


def test_report_warnings_show_file_text_escaped(
    tmp_path: Path, evil_id_file: Path, evil_topic_file: Path
) -> None:
    res = _invoke("report", str(tmp_path), "-o", str(tmp_path.parent / "out"), "-j", "1",
                  "--window-s", "off")  # fmt: skip
    assert res.exit_code == 0, res.output
    _no_escape(res.output)
    # the synthetic probe never stops, so every core also draws a hold warning (issue 10)
    assert [line for line in res.stderr.splitlines() if not _is_hold_warning(line)] == [
        f"warning: skipped {evil_topic_file}: no /probe/pose topic (geometry_msgs/msg/"
        f"PoseStamped, the probe pose); topics found: {EVIL_TOPIC_SHOWN}; name the pose topic "
        "with --pose-topic"
    ]
    page = (tmp_path.parent / "out" / "index.html").read_text()
    _no_escape(page)
    assert f"<h2>Patient {ESCAPES_SHOWN}</h2>" in page


# -- 16: numpy warnings, one rule for ids, reserved names and bidirectional overrides -------


def test_a_huge_quaternion_component_is_one_error_line(tmp_path: Path) -> None:
    _, _, quat, _ = good_arrays()
    quat[7, 2] = 1e200
    path = write_raw(tmp_path / "q.mcap", quat=quat)
    res = _invoke("analyze", str(path))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {path}: topic /probe/pose: orientation quaternion at message 7 has norm "
        "1e+200, expected 1 within 0.001\n"
    )
    res = _invoke("validate", str(path))
    assert res.stdout == (
        f"invalid: {path}: topic /probe/pose: orientation quaternion at message 7 has norm "
        "1e+200, expected 1 within 0.001\n"
    )


def test_a_huge_position_is_reported_as_such(tmp_path: Path) -> None:
    _, pos, _, _ = good_arrays()
    pos[5, 1] = -3e250
    res = _invoke("analyze", str(write_raw(tmp_path / "p.mcap", pos=pos)))
    assert res.exit_code == 1
    assert res.stderr == (
        f"error: {tmp_path / 'p.mcap'}: topic /probe/pose: wrist positions up to 3e+250 m from "
        "the robot base (more than 10 m): lengths in the file must be metres (is it in "
        "millimetres?)\n"
    )


def test_a_blank_id_is_no_id_for_validate_and_report_alike(tmp_path: Path) -> None:
    d = tmp_path / "c"
    d.mkdir()
    path = d / "visit-3.mcap"
    write_session(make_session("   ", n=600, seed=4), path)
    res = _invoke("validate", str(path))
    assert res.stdout == f"invalid: {path}: metadata patient_id is empty, expected a pseudonym\n"
    assert read_session(path).patient_id == "visit-3"
    rep = report_cohort(d, tmp_path / "r", workers=1, options=OPTS)
    (r,) = rep.results
    assert r.patient_id == "visit-3" and r.analysis_json["patient_id"] == "visit-3"
    assert tuple(n for n in r.notes if not _is_hold_warning(n)) == (
        "metadata patient_id is empty, expected a pseudonym; the session is named after its "
        "file: visit-3",
    )
    assert "patients/01-visit-3.json" in rep.files


@pytest.mark.slow
def test_reserved_and_bidi_ids_are_safe_file_names_and_shown_escaped(tmp_path: Path) -> None:
    assert [safe_name(s) for s in ("CON", "aux.txt", "com1", "LPT9.tar.gz", "nul")] == [
        "CON_", "aux_.txt", "com1_", "LPT9_.tar.gz", "nul_"
    ]  # fmt: skip
    assert [safe_name(s) for s in ("CONSOLE", "COM10", "xcon", "a\u202eb")] == [
        "CONSOLE", "COM10", "xcon", "a_b"
    ]  # fmt: skip
    bidi = "P\u202e1gnp.exe"
    results = [
        result_from_session(make_session(pid, n=600, seed=k), OPTS, file_name=f"{k}.mcap")
        for k, pid in enumerate(["CON", bidi, "AUX"], start=1)
    ]
    rep = write_report(results, tmp_path / "r", workers=1)
    assert sorted(f for f in rep.files if f.startswith("patients/")) == [
        "patients/01-CON_.json", "patients/02-P_1gnp.exe.json", "patients/03-AUX_.json"
    ]  # fmt: skip
    page = rep.index_html.read_text()
    _no_escape(page)
    assert re.findall(r"<h2>Patient (.*?)</h2>", page) == ["CON", "P\\u202e1gnp.exe", "AUX"]
    path = tmp_path / "bidi.mcap"
    write_session(make_session(bidi, n=600, seed=2), path)
    res = _invoke("analyze", str(path))
    _no_escape(res.output)
    assert "patient P\\u202e1gnp.exe: 600 samples" in res.stdout


def test_a_blank_patient_id_option_is_a_usage_error(evil_id_file: Path) -> None:
    for command in ("analyze", "validate"):
        res = _invoke(command, str(evil_id_file), "--patient-id", "   ")
        assert res.exit_code == 2
        assert "got '   '" in res.stderr
        text = " ".join(res.stderr.replace("│", " ").split())
        assert (
            "Invalid value for --patient-id: expected a pseudonym with a character that is not "
            "white space, got"
        ) in text


def test_convert_shows_the_id_escaped(evil_id_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "converted.mcap"
    res = _invoke("convert", str(evil_id_file), "-o", str(out))
    assert res.exit_code == 0, res.output
    _no_escape(res.output)
    assert res.stdout.endswith(f"15 biopsy events, patient {ESCAPES_SHOWN}\n")
    assert read_session(out).patient_id == ESCAPES  # the data itself is kept as it is


@pytest.mark.slow
@pytest.mark.parametrize("patient", ["a$\\foo$b", "$x$", "P$1", "cost $5 or $6"])
def test_a_dollar_in_an_id_is_shown_as_it_is_in_every_figure(patient: str) -> None:
    import io

    from matplotlib.cbook import is_math_text
    from matplotlib.text import Text

    from fulcrum_analysis.report import figures as figs
    from fulcrum_analysis.report.cohort_figures import render_boxplot, render_patient_figures

    opts = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)
    r = result_from_session(make_session(patient, n=900, seed=2), opts, file_name="p.mcap")
    assert set(render_patient_figures(r)) == {"sites", "axes", "trajectory"}  # none failed
    sites = r.sites.assign(session="s1")
    assert render_boxplot(sites)["png"].startswith(b"\x89PNG")
    fig = figs.cohort_boxplot_figure(sites)
    figs.save_png(fig, io.BytesIO())
    shown = [t for t in fig.findobj(Text) if patient in t.get_text().replace("\\$", "$")]
    assert shown and not any(is_math_text(t.get_text()) for t in shown)  # no mathtext
