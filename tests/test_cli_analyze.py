"""``fulcrum-analysis analyze`` on session files written with write_session."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from typer.testing import CliRunner

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.session import Session

from .test_analysis import FULCRUM, planted_session

runner = CliRunner()


@pytest.fixture(scope="module")
def schema(repo_dir: Path) -> dict:
    doc = json.loads((repo_dir / "data_schema" / "analyze-output.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(doc)
    return doc


@pytest.fixture(scope="module")
def session_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sessions") / "p07.mcap"
    rng = np.random.default_rng(4)
    session, _, _ = planted_session()
    noisy = Session(
        session.stamp_ns,
        session.wrist_mm + rng.normal(scale=0.3, size=session.wrist_mm.shape),
        session.axis,
        session.tip_mm,
        events=session.events,
        metadata=session.metadata,
    )
    write_session(noisy, path)
    return path


def _unchecked_session(**fields: object) -> Session:
    """A Session that skips its own checks, to write files a careless recorder could make."""
    obj = object.__new__(Session)
    base = {"events": (), "metadata": {}, "truth": {}, "source_path": None}
    for key, value in {**base, **fields}.items():
        object.__setattr__(obj, key, value)
    return obj


def test_summary_names_the_fulcrum_conditioning_and_every_site(session_file: Path) -> None:
    result = runner.invoke(app, ["analyze", str(session_file)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    res = analyze_session(read_session(session_file))
    a = res.fit.fulcrum_mm
    assert f"fulcrum A      ({a[0]:.2f}, {a[1]:.2f}, {a[2]:.2f}) mm" in out
    assert f"condition number {res.fit.condition_number:.3g}" in out
    e = res.site_error_norms_mm
    assert (
        f"at the 14 sites: mean {e.mean():.2f}, median {np.median(e):.2f}, rmse "
        f"{np.sqrt(np.mean(e**2)):.2f}, sd {np.std(e, ddof=1):.2f}, min {e.min():.2f}, max "
        f"{e.max():.2f} mm (sd: n - 1)"
    ) in out.replace("\n", " ")
    for site in ("RBL", "LAM", "T2"):
        assert f"│ {site} " in out
    assert "patient P07: 3000 samples over 30.0 s, 14 biopsy events, estimator lsq" in out


def test_json_file_validates_against_the_schema_and_matches_the_library(
    session_file: Path, schema: dict, tmp_path: Path
) -> None:
    out = tmp_path / "p07.json"
    result = runner.invoke(app, ["analyze", str(session_file), "--json", str(out)])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    jsonschema.validate(doc, schema, cls=jsonschema.Draft202012Validator)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p07.json"]  # no temp file left
    res = analyze_session(read_session(session_file))
    np.testing.assert_allclose(doc["fulcrum_mm"], res.fit.fulcrum_mm, rtol=1e-12)
    np.testing.assert_allclose(doc["fulcrum_mm"], FULCRUM, atol=0.1)
    assert [s["site"] for s in doc["sites"]] == list(res.sites_frame()["site"])
    assert doc["mean_error_norm_mm"] == pytest.approx(res.mean_error_norm_mm, rel=1e-12)
    e = res.site_error_norms_mm
    assert doc["rmse_error_norm_mm"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-12)
    assert doc["sd_error_norm_mm"] == pytest.approx(np.std(e, ddof=1), rel=1e-12)
    assert doc["min_error_norm_mm"] == e.min() and doc["max_error_norm_mm"] == e.max()


def test_json_to_stdout_with_robust_estimator_and_window(session_file: Path, schema: dict) -> None:
    result = runner.invoke(
        app,
        ["analyze", str(session_file), "--json", "-", "--estimator", "robust", "--window-s", "4"],
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)  # stdout holds the JSON only; the summary went to stderr
    jsonschema.validate(doc, schema, cls=jsonschema.Draft202012Validator)
    assert doc["estimator"] == "robust" and doc["robust"]["n_inliers"] > 2900
    mv = doc["moving_fulcrum"]
    assert mv["window_s"] == 4.0
    # lateral motion is part of the 3D motion; the lateral and axial parts make up the span
    assert mv["lateral_span_mm"] <= mv["span_mm"] + 1e-9
    assert mv["axial_span_mm"] <= mv["span_mm"] + 1e-9
    assert mv["span_mm"] <= np.hypot(mv["lateral_span_mm"], mv["axial_span_mm"]) + 1e-9
    assert np.linalg.norm(mv["mean_axis"]) == pytest.approx(1.0)
    assert doc["n_effective_lines"] <= doc["n_lines"]
    assert "fulcrum A" in result.stderr and "moving fulcrum (4 s window)" in result.stderr
    text = " ".join(result.stderr.split())  # rich wraps long lines
    assert "sideways (perpendicular to the mean probe axis) travel" in text
    assert f"span {mv['lateral_span_mm']:.1f} mm; along the axis" in text
    assert "independent lines" in text


def _one_line_error(args: list[str]) -> str:
    result = runner.invoke(app, args)
    assert result.exit_code == 1, result.output
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    return lines[0]


def test_parallel_axes_give_a_one_line_error(tmp_path: Path) -> None:
    session, _, _ = planted_session(n=200)
    path = tmp_path / "parallel.mcap"
    write_session(
        Session(
            session.stamp_ns, session.wrist_mm, np.tile(session.axis[0], (200, 1)), session.tip_mm
        ),
        path,
    )
    line = _one_line_error(["analyze", str(path)])
    assert line.startswith(f"error: {path}: fulcrum fit is ill-conditioned: eigenvalues of sum P_i")


def test_two_samples_give_a_one_line_error(tmp_path: Path) -> None:
    session, _, _ = planted_session(n=200)
    path = tmp_path / "two.mcap"
    write_session(
        Session(session.stamp_ns[:2], session.wrist_mm[:2], session.axis[:2], session.tip_mm[:2]),
        path,
    )
    line = _one_line_error(["analyze", str(path)])
    assert line == (
        f"error: {path}: fulcrum fit needs at least 3 probe axes (lines), got 2: record more poses"
    )


def test_nan_pose_gives_a_one_line_error(tmp_path: Path) -> None:
    session, _, _ = planted_session(n=200)
    wrist = np.array(session.wrist_mm)
    wrist[17, 2] = np.nan
    path = tmp_path / "nan.mcap"
    write_session(
        _unchecked_session(
            stamp_ns=session.stamp_ns,
            wrist_mm=wrist,
            axis=session.axis,
            tip_mm=np.array(session.tip_mm),
        ),
        path,
    )
    line = _one_line_error(["analyze", str(path)])
    assert line.startswith(f"error: {path}: ") and "NaN" in line and "17" in line


def test_other_bad_input(session_file: Path, tmp_path: Path) -> None:
    line = _one_line_error(["analyze", str(tmp_path / "missing.mcap")])
    assert line.startswith(f"error: {tmp_path / 'missing.mcap'}")
    bad_window = runner.invoke(app, ["analyze", str(session_file), "--window-s", "-2"])
    assert bad_window.exit_code == 2  # a usage error naming the option (tests/test_cli_options.py)
    assert "Invalid value for '--window-s'" in bad_window.stderr
    line = _one_line_error(["analyze", str(session_file), "--pose-topic", "/robot/pose"])
    assert "/robot/pose" in line
    out = tmp_path / "no" / "x.json"
    line = _one_line_error(["analyze", str(session_file), "--json", str(out)])
    assert line == f"error: {out}: cannot write the JSON output: no directory {out.parent}"
    # a bad option value is a usage error (exit 2), from typer itself
    assert runner.invoke(app, ["analyze", str(session_file), "--estimator", "mean"]).exit_code == 2


def test_json_output_may_not_be_the_input(session_file: Path) -> None:
    before = session_file.read_bytes()
    res = runner.invoke(app, ["analyze", str(session_file), "--json", str(session_file)])
    assert res.exit_code == 1
    assert res.stderr.strip() == (
        f"error: {session_file}: is the input file; choose another output "
        "(inputs are never modified)"
    )
    assert session_file.read_bytes() == before


def test_no_event_is_warned_about(session_file: Path, tmp_path: Path) -> None:
    # (issue 9 item 11: a topic the user names must exist, so the warning is for a session
    # whose events topic is there but empty)
    s = read_session(session_file)
    path = tmp_path / "no-events.mcap"
    write_session(Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, metadata=s.metadata), path)
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 0, res.output
    assert res.stderr.strip().splitlines()[0] == (
        f"warning: {path}: no biopsy event on /biopsy/events: mean_error_norm_mm is the mean "
        "over all samples"
    )


def test_every_fulcrum_definition_is_in_the_json(
    session_file: Path, schema: dict, tmp_path: Path
) -> None:
    out = tmp_path / "p07.json"
    args = ["analyze", str(session_file), "--json", str(out), "--fulcrum-from", "sites"]
    result = runner.invoke(app, [*args, "--cross-exclude-s", "2"])
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    jsonschema.validate(doc, schema, cls=jsonschema.Draft202012Validator)
    assert doc["fulcrum_from"] == "sites" and doc["cross_exclude_s"] == 2.0
    defs = doc["definitions"]
    assert list(defs) == ["all", "survey", "holds", "sites", "cross"]
    assert doc["fulcrum_mm"] == defs["sites"]["fulcrum_mm"]
    assert doc["mean_error_norm_mm"] == pytest.approx(defs["sites"]["mean_error_norm_mm"])
    assert defs["sites"]["n_samples"] == 14 and defs["cross"]["fulcrum_mm"] is None
    # the probe never stops: no hold, so no "holds" definition, and a warning per core
    assert doc["holds"]["n_holds"] == 0 and defs["holds"]["fulcrum_mm"] is None
    assert defs["holds"]["reason"] == (
        "0 samples inside the detected locked holds: fulcrum fit needs at least 3 probe axes "
        "(lines), got 0: record more poses"
    )
    assert not any(s["in_hold"] for s in doc["sites"])
    warnings = [ln for ln in result.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warnings) == 14
    t_rbl = doc["sites"][0]["t_s"]
    assert warnings[0] == (
        f"warning: {session_file}: core RBL at {t_rbl:.1f} s is not inside a locked hold (a "
        "late event stamp, or a core taken while the probe moved)"
    )
    text = " ".join(result.stdout.replace("│", " ").split())  # rich wraps and draws boxes
    assert "holds 0 - not computed: 0 samples inside" in text
    assert "sites (primary) 14" in text


def test_a_primary_definition_that_cannot_be_computed_is_a_one_line_error(
    session_file: Path,
) -> None:
    # 40 s either side of a core leaves none of the 30 s of samples
    args = ["analyze", str(session_file), "--fulcrum-from", "cross", "--cross-exclude-s", "40"]
    assert _one_line_error(args) == (
        f"error: {session_file}: --fulcrum-from cross: the definition cannot be computed: "
        "leave-one-core-out fit of core 1 at 1.0 s: only 0 samples are left after leaving out "
        "the samples within 40 s; use a smaller --cross-exclude-s"
    )


def test_a_moving_fulcrum_with_no_determined_window_is_not_determined_not_zero(
    session_file: Path, schema: dict
) -> None:
    result = runner.invoke(app, ["analyze", str(session_file), "--json", "-", "--window-s", "0.01"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    jsonschema.validate(doc, schema, cls=jsonschema.Draft202012Validator)
    mv = doc["moving_fulcrum"]
    assert mv["n_valid"] == 0 and mv["determined"] is False
    for key in ("lateral_travel_mm", "lateral_span_mm", "axial_span_mm", "travel_mm", "span_mm"):
        assert mv[key] is None
    text = " ".join(result.stderr.split())
    assert "motion not determined (fewer than two valid windows one window apart)" in text
    assert "travel 0.0" not in text


@pytest.mark.parametrize(
    ("option", "topic"), [("--tip-topic", "/probe/tipp"), ("--events-topic", "/biopsy/event")]
)
@pytest.mark.parametrize("command", ["analyze", "validate", "replay"])
def test_a_named_topic_must_exist(
    session_file: Path, command: str, option: str, topic: str
) -> None:
    res = runner.invoke(app, [command, str(session_file), option, topic])
    message = (
        f"no {topic} topic (named with {option}); topics found: /biopsy/events, /probe/pose, "
        "/probe/tip"
    )
    assert res.exit_code == 1, res.output
    if command == "validate":
        assert res.stdout.strip() == f"invalid: {session_file}: {message}"
    else:
        assert res.stderr.strip() == f"error: {session_file}: {message}"


def test_default_topics_stay_optional(tmp_path: Path, session_file: Path) -> None:
    s = read_session(session_file)
    path = tmp_path / "no-tip.mcap"
    meta = {**s.metadata, "probe_length_m": "0.3"}
    axis_tip = s.wrist_mm + 300.0 * s.axis
    session = Session(s.stamp_ns, s.wrist_mm, s.axis, axis_tip, s.events, meta)
    write_session(session, path, write_tip=False)
    res = runner.invoke(app, ["analyze", str(path)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["analyze", str(path), "--tip-topic", "/probe/tip"])
    assert res.exit_code == 1  # named, so it must exist
    assert res.stderr.strip() == (
        f"error: {path}: no /probe/tip topic (named with --tip-topic); topics found: "
        "/biopsy/events, /probe/pose"
    )
