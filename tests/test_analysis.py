"""analyze_session: per-sample and per-site tip errors, tables, JSON document, bad sessions."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from fulcrum_analysis.analysis import SITE_FRAME_COLUMNS, analyze_session
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError, SessionFormatError
from fulcrum_analysis.session import BiopsyEvent, Session
from fulcrum_analysis.sites import SYSTEMATIC_SITES

from ._lines import lines_through

FULCRUM = np.array([10.0, 200.0, -30.0])
LENGTH_MM = 280.0
RATE_HZ = 100.0


def planted_session(
    seed: int = 0, n: int = 3000, offsets_mm: float = 5.0
) -> tuple[Session, np.ndarray, np.ndarray]:
    """Noiseless axes through FULCRUM; at each of 14 event samples the tip is moved sideways.

    Returns the session, the event sample indices (14,) and the planted offsets (14, 3) mm.
    """
    rng = np.random.default_rng(seed)
    wrist, axis = lines_through(rng, FULCRUM, n, 12.0)
    tip = wrist + LENGTH_MM * axis
    stamps = 1_700_000_000_000_000_000 + (np.arange(n) * (1e9 / RATE_HZ)).astype(np.int64)
    labels = [*SYSTEMATIC_SITES, "T1", "T2"]
    at = np.linspace(100, n - 100, len(labels)).astype(int)
    side = rng.normal(size=(len(labels), 3))
    side -= axis[at] * np.einsum("ij,ij->i", side, axis[at])[:, None]
    side *= offsets_mm / np.linalg.norm(side, axis=1)[:, None]
    tip[at] += side
    events = [
        BiopsyEvent(int(stamps[i]) + 3_000_000, lab) for i, lab in zip(at, labels, strict=True)
    ]
    return (
        Session(
            stamp_ns=stamps,
            wrist_mm=wrist,
            axis=axis,
            tip_mm=tip,
            events=events,
            metadata={"patient_id": "P07", "source": "synthetic"},
        ),
        at,
        side,
    )


def test_site_errors_match_the_planted_offsets() -> None:
    session, at, side = planted_session()
    res = analyze_session(session)
    # the 14 displaced tips do not move A (axes are untouched): A is exact
    np.testing.assert_allclose(res.fit.fulcrum_mm, FULCRUM, atol=1e-9)
    # eps = delta + (L0 - L) u with L = sqrt(L0^2 + |delta|^2)
    length = np.hypot(LENGTH_MM, 5.0)
    expect = side + (LENGTH_MM - length) * session.axis[at]
    got = np.array([s.error_mm for s in res.sites])
    np.testing.assert_allclose(got, expect, atol=1e-9)
    assert [s.sample_index for s in res.sites] == list(at)
    np.testing.assert_allclose([s.sample_offset_s for s in res.sites], -0.003, atol=1e-9)
    assert res.mean_error_norm_mm == pytest.approx(np.linalg.norm(expect, axis=1).mean())
    assert res.error_basis == "sites"
    # every other sample has eps = 0; the 14 displaced ones are the only non-zero
    assert np.count_nonzero(res.errors.error_norm_mm > 1e-9) == 14
    assert res.n_samples == 3000 and res.patient_id == "P07" and res.moving is None


def test_sites_frame_is_tidy() -> None:
    session, _, _ = planted_session()
    analysis = analyze_session(session)
    frame = analysis.sites_frame()
    assert tuple(frame.columns) == SITE_FRAME_COLUMNS
    assert len(frame) == 14
    # Fig. 7's error bars, sites.csv and the record all read this one column
    assert list(frame["error_norm_sd_serial_mm"]) == [
        s.error_norm_sd_serial_mm for s in analysis.sites
    ]
    assert list(frame["site"]) == [*SYSTEMATIC_SITES, "T1", "T2"]
    assert list(frame["kind"]) == ["systematic"] * 12 + ["targeted"] * 2
    assert (frame["patient"] == "P07").all()
    np.testing.assert_allclose(
        frame["error_norm_mm"], np.linalg.norm(frame[["ex_mm", "ey_mm", "ez_mm"]], axis=1)
    )
    assert frame["t_s"].is_monotonic_increasing and frame["t_s"].iloc[0] == pytest.approx(1.003)


def test_session_without_events() -> None:
    session, _, _ = planted_session()
    bare = Session(session.stamp_ns, session.wrist_mm, session.axis, session.tip_mm)
    res = analyze_session(bare)
    assert res.sites == () and res.error_basis == "samples"
    frame = res.sites_frame()
    assert tuple(frame.columns) == SITE_FRAME_COLUMNS and len(frame) == 0
    assert res.mean_error_norm_mm == pytest.approx(res.errors.mean_norm_mm)
    assert res.to_json_dict()["sites"] == []


def test_predicted_site_covariance_comes_from_the_fit() -> None:
    rng = np.random.default_rng(3)
    session, _, _ = planted_session()
    noisy = Session(
        session.stamp_ns,
        session.wrist_mm + rng.normal(scale=1.0, size=session.wrist_mm.shape),
        session.axis,
        session.tip_mm,
        events=session.events,
    )
    res = analyze_session(noisy)
    s = res.sites[0]
    w = noisy.wrist_mm[s.sample_index]
    r = np.linalg.norm(res.fit.fulcrum_mm - w)
    e = (res.fit.fulcrum_mm - w) / r
    jac = np.linalg.norm(noisy.tip_mm[s.sample_index] - w) / r * (np.eye(3) - np.outer(e, e))
    np.testing.assert_allclose(s.predicted_cov_mm2, jac @ res.fit.cov_mm2 @ jac.T, rtol=1e-9)
    assert s.predicted_sd_mm > 0
    serial = jac @ res.fit.cov_serial_mm2 @ jac.T
    np.testing.assert_allclose(s.predicted_cov_serial_mm2, serial, rtol=1e-9)
    assert s.predicted_sd_serial_mm == pytest.approx(np.sqrt(np.trace(serial)), rel=1e-12)
    # independent noise: the serial correction is about 1 (rho near 0), never below the iid one
    assert s.predicted_sd_mm <= s.predicted_sd_serial_mm < 1.5 * s.predicted_sd_mm


def test_json_document_has_the_contract_fields_and_is_plain_json() -> None:
    session, _, _ = planted_session()
    doc = analyze_session(session, window_s=5.0).to_json_dict()
    text = json.dumps(doc, allow_nan=False)  # plain types, finite numbers
    back = json.loads(text)
    for key in (
        "patient_id",
        "n_samples",
        "fulcrum_mm",
        "fulcrum_cov_serial_mm2",
        "sites",
        "mean_error_norm_mm",
    ):
        assert key in back
    assert back["patient_id"] == "P07" and back["n_samples"] == 3000
    assert len(back["fulcrum_mm"]) == 3 and np.shape(back["fulcrum_cov_serial_mm2"]) == (3, 3)
    site = back["sites"][0]
    assert set(site) >= {"site", "t_s", "error_mm", "error_norm_mm"}
    assert back["moving_fulcrum"]["window_s"] == 5.0 and back["moving_fulcrum"]["n_valid"] > 0
    assert back["moving_fulcrum"]["min_spread_deg"] == 1.0
    mv = analyze_session(session, window_s=5.0).moving
    assert mv is not None
    for key in ("lateral_travel_mm", "lateral_span_mm", "axial_span_mm", "travel_mm", "span_mm"):
        assert back["moving_fulcrum"][key] == pytest.approx(getattr(mv, key), abs=1e-12)
    np.testing.assert_allclose(back["moving_fulcrum"]["mean_axis"], mv.mean_axis)
    fit = analyze_session(session).fit
    np.testing.assert_allclose(back["fulcrum_cov_serial_mm2"], fit.cov_serial_mm2)
    np.testing.assert_allclose(back["fulcrum_sd_serial_mm"], fit.sd_serial_mm)
    np.testing.assert_allclose(back["fulcrum_cov_iid_lower_bound_mm2"], fit.cov_mm2)
    np.testing.assert_allclose(back["fulcrum_sd_iid_lower_bound_mm"], fit.sd_mm)
    # the realistic (serial) sd leads, and no unqualified sd of A is left to be mistaken for it
    keys = [k for k in back if k.startswith(("fulcrum_sd", "fulcrum_cov"))]
    assert keys == [
        "fulcrum_cov_serial_mm2",
        "fulcrum_sd_serial_mm",
        "fulcrum_cov_iid_lower_bound_mm2",
        "fulcrum_sd_iid_lower_bound_mm",
    ]
    for site, s in zip(back["sites"], analyze_session(session).sites, strict=True):
        assert site["error_norm_sd_serial_mm"] == s.error_norm_sd_serial_mm
    assert back["residual_lag1_autocorrelation"] == fit.lag1_autocorrelation
    assert back["n_effective_lines"] == fit.n_effective
    assert back["estimator"] == "lsq" and back["robust"] is None


def test_window_gives_a_moving_fulcrum_that_stays_put_for_a_fixed_fulcrum() -> None:
    session, _, _ = planted_session()
    res = analyze_session(session, window_s=5.0)
    mv = res.moving
    assert mv is not None and mv.valid.all()
    np.testing.assert_allclose(
        mv.fulcrum_mm, np.broadcast_to(FULCRUM, mv.fulcrum_mm.shape), atol=1e-8
    )
    assert mv.travel_mm < 1e-6
    assert mv.lateral_travel_mm < 1e-6 and mv.lateral_span_mm < 1e-6 and mv.axial_span_mm < 1e-6


def test_robust_estimator_rejects_bad_samples() -> None:
    session, _, _ = planted_session(n=2000)
    rng = np.random.default_rng(5)
    wrist = session.wrist_mm.copy()
    bad = rng.permutation(2000)[:500]
    wrist[bad] += rng.normal(scale=40.0, size=(500, 3))
    dirty = Session(session.stamp_ns, wrist, session.axis, session.tip_mm, events=session.events)
    lsq = analyze_session(dirty)
    rob = analyze_session(dirty, estimator="robust", seed=1)
    assert np.linalg.norm(lsq.fit.fulcrum_mm - FULCRUM) > 2.0
    assert np.linalg.norm(rob.fit.fulcrum_mm - FULCRUM) < 0.01
    assert rob.robust is not None and rob.robust.n_outliers >= 450
    doc = rob.to_json_dict()
    assert doc["estimator"] == "robust" and doc["robust"]["n_outliers"] == rob.robust.n_outliers


def test_bad_sessions_give_one_line_errors_naming_the_file() -> None:
    session, _, _ = planted_session()
    parallel = Session(
        session.stamp_ns,
        session.wrist_mm,
        np.tile(session.axis[0], (3000, 1)),
        session.tip_mm,
        source_path="/data/p07.mcap",
    )
    with pytest.raises(IllConditionedError, match=r"^/data/p07.mcap: fulcrum fit is ill-cond"):
        analyze_session(parallel)
    two = Session(
        session.stamp_ns[:2],
        session.wrist_mm[:2],
        session.axis[:2],
        session.tip_mm[:2],
        source_path="two.mcap",
    )
    with pytest.raises(IllConditionedError) as info:
        analyze_session(two)
    assert str(info.value) == (
        "two.mcap: fulcrum fit needs at least 3 probe axes (lines), got 2: record more poses"
    )
    # an event outside the recorded poses is refused by Session itself (before any analysis)
    with pytest.raises(SessionFormatError) as info:
        Session(
            session.stamp_ns,
            session.wrist_mm,
            session.axis,
            session.tip_mm,
            events=[BiopsyEvent(int(session.stamp_ns[-1]) + 10**9, "RBL")],
            source_path="late.mcap",
        )
    assert str(info.value) == (
        "late.mcap: biopsy event RBL at t = 30.99 s is outside the recorded poses "
        "(0 to 29.99 s): its nearest pose sample is 1 s away, more than the 0.05 s allowed "
        "(max(2 x median sample period, 0.05 s)); the pose at the core is unknown"
    )
    with pytest.raises(
        InvalidInputError, match=r"^estimator: expected one of 'lsq', 'robust', got 'median'$"
    ):
        analyze_session(session, estimator="median")  # type: ignore[arg-type]
    with pytest.raises(InvalidInputError, match=r"window_s=100 s is longer than the data"):
        analyze_session(session, window_s=100.0)


def test_samples_frame() -> None:
    session, _, _ = planted_session(n=500)
    frame = analyze_session(session).samples_frame()
    assert isinstance(frame, pd.DataFrame) and len(frame) == 500
    np.testing.assert_allclose(frame["t_s"], session.t_s)
