"""The report's 3D view of a session (issue 25 §6): its scene, from the session's record."""

from __future__ import annotations

import html
import json
import re
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from fulcrum_analysis.report.patient import PatientOptions, result_from_session
from fulcrum_analysis.report.view3d import (
    ELLIPSOID_SCALE,
    VIEW3D_SCRIPT,
    scene,
    view3d_html,
    view3d_script_tag,
)
from tests._report_sessions import make_session


@pytest.fixture(scope="module")
def result():  # type: ignore[no-untyped-def]
    opts = PatientOptions(window_s=20.0, max_lines=150, max_trajectory_points=400)
    return result_from_session(make_session("p-3d", n=900, seed=4), opts, file_name="p.mcap")


def test_the_scene_is_the_sessions_axes_a_its_ellipsoid_and_paths_relative_to_a(result) -> None:  # type: ignore[no-untyped-def]
    s = scene(result)
    assert s is not None
    a = result.fulcrum_mm
    # the axes: wrist centre to tip, a spread subsample of the kept ones, 0.1 mm
    lines = np.array(s["lines"])
    assert lines.shape == (60, 6) and s["n_lines"] == 60 and s["n_samples"] == 900
    w, u, length = result.lines_wrist_mm, result.lines_axis, result.lines_length_mm
    np.testing.assert_allclose(lines[0, :3], w[0] - a, atol=0.051)
    np.testing.assert_allclose(lines[-1, 3:], w[-1] + length[-1] * u[-1] - a, atol=0.051)
    # the 95 % ellipsoid of A from the serial covariance: its semi-axes give it back
    assert ELLIPSOID_SCALE == pytest.approx(np.sqrt(stats.chi2(3).ppf(0.95)), rel=1e-12)
    assert s["ellipsoid_of"] == "serial"
    axes = np.array(s["ellipsoid"])
    cov = result.fulcrum_cov_serial_mm2
    np.testing.assert_allclose(
        axes.T @ axes / ELLIPSOID_SCALE**2, cov, rtol=0, atol=1e-3 * np.abs(cov).max()
    )
    # the tracked and the true fulcrum's paths, relative to A
    tracked = np.array(s["tracked"])
    np.testing.assert_allclose(tracked[0], result.tracked.fulcrum_mm[0] - a, atol=0.051)
    assert len(s["truth"]) >= 2
    far = max(
        np.linalg.norm(lines.reshape(-1, 3), axis=1).max(), np.linalg.norm(tracked, axis=1).max()
    )
    assert s["radius"] == pytest.approx(far, abs=0.2)
    # the canvas carries it, escaped, and the caption says what each colour is
    page = view3d_html(result, "patient p-3d")
    data = re.search(r'data-scene="([^"]*)"', page)
    assert data is not None and json.loads(html.unescape(data.group(1))) == s
    assert "95 % ellipsoid of A (serially correlated residuals)" in page
    assert "(60 of 900 samples)" in page and "moving fulcrum, tracked" in page


def test_without_the_serial_covariance_the_ellipsoid_says_it_is_a_lower_bound(result) -> None:  # type: ignore[no-untyped-def]
    r = replace(result, fulcrum_cov_serial_mm2=np.full((3, 3), np.nan), tracked=None, truth=None)
    s = scene(r)
    assert s is not None and s["ellipsoid_of"] == "independent"
    assert "tracked" not in s and "truth" not in s
    assert "independent noise: a lower bound" in view3d_html(r, "x")
    # nothing to draw: no view
    none = replace(result, lines_wrist_mm=np.zeros((0, 3)), lines_axis=np.zeros((0, 3)),
                   lines_length_mm=np.zeros(0))  # fmt: skip
    assert scene(none) is None and view3d_html(none, "x") == ""


def test_a_hostile_label_is_escaped_and_the_script_closes_nothing(result) -> None:  # type: ignore[no-untyped-def]
    page = view3d_html(result, 'patient <script>alert("x")</script>\u202e')
    assert "<script" not in page and "&lt;script&gt;" in page and "\u202e" not in page
    assert "</" not in VIEW3D_SCRIPT and "http" not in VIEW3D_SCRIPT  # no network
    assert view3d_script_tag().count("<script") == 1
