"""The fulcrum definitions of analyze_session, each against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from fulcrum_analysis.analysis import FULCRUM_DEFINITIONS, analyze_session
from fulcrum_analysis.core.crossval import leave_one_out_fulcrum
from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError
from fulcrum_analysis.session import BiopsyEvent, Session

RATE_HZ = 50.0
START_NS = 1_000_000_000_000
LENGTH_MM = 250.0


def planted_holds(first_event_s: float = 40.0) -> list[tuple[float, float]]:
    """The 6 holds of :func:`planted_session`, 10 s each, s."""
    return [(first_event_s - 5.0 + 25.0 * k, first_event_s + 5.0 + 25.0 * k) for k in range(6)]


def planted_session(seed: int = 0, first_event_s: float = 40.0) -> Session:
    """A probe pivoting about a fulcrum that drifts by ~1 cm, with 6 still holds, one core each.

    The tip is measured on the true (drifting-fulcrum) lever, so every definition of A gives
    other errors; the wrist carries 0.05 mm of noise and, outside the holds, a 0.1 mm hand tremor
    at 6-12 Hz (what tells the detector a lock from a pause).
    """
    rng = np.random.default_rng(seed)
    n = int(200 * RATE_HZ)
    t = np.arange(n) / RATE_HZ
    fulcrum = np.column_stack([10.0 * np.sin(t / 60.0), 180.0 + 3.0 * np.cos(t / 45.0), 0 * t])
    phase = 2 * np.pi * t / 9.0
    tilt = np.radians(7.0 + 3.0 * np.sin(2 * np.pi * t / 11.0))
    holds = planted_holds(first_event_s)
    for lo, hi in holds:  # the axis and the (locked) wrist freeze during a hold
        inside = (t >= lo) & (t <= hi)
        i0 = int(np.flatnonzero(inside)[0])
        phase[inside], tilt[inside], fulcrum[inside] = phase[i0], tilt[i0], fulcrum[i0]
    u = np.column_stack([np.sin(tilt) * np.cos(phase), np.cos(tilt), np.sin(tilt) * np.sin(phase)])
    sos = butter(2, [6.0, 12.0], btype="band", fs=RATE_HZ, output="sos")
    tremor = sosfiltfilt(sos, rng.normal(size=(n, 3)), axis=0)
    tremor *= 0.1 / np.sqrt((tremor**2).mean())
    for lo, hi in holds:
        tremor[(t >= lo) & (t <= hi)] = 0.0
    wrist = fulcrum - u * 200.0 + tremor + rng.normal(0.0, 0.05, (n, 3))
    tip = wrist + u * LENGTH_MM
    events = tuple(
        # off the sample grid, so that no sample lies exactly 15 s from a core
        BiopsyEvent(START_NS + round((0.5 * (lo + hi) + 0.007) * 1e9), "RBL")
        for lo, hi in holds
    )
    return Session(
        stamp_ns=START_NS + np.round(t * 1e9).astype(np.int64),
        wrist_mm=wrist,
        axis=u,
        tip_mm=tip,
        events=events,
        metadata={"patient_id": "P1", "format_version": "1", "source": "synthetic"},
    )


def lever_errors(session: Session, fulcrum_mm: np.ndarray) -> np.ndarray:
    """(k,) |T - T_r| at each core's nearest sample, written out from docs/models/fulcrum.md."""
    t_ev = np.array([e.stamp_ns for e in session.events])
    idx = np.array([int(np.argmin(np.abs(session.stamp_ns - s))) for s in t_ev])
    w, tip = session.wrist_mm[idx], session.tip_mm[idx]
    a = np.broadcast_to(fulcrum_mm, w.shape)
    length = np.linalg.norm(tip - w, axis=1)
    pred = w + length[:, None] * (a - w) / np.linalg.norm(a - w, axis=1)[:, None]
    return np.linalg.norm(tip - pred, axis=1)


@pytest.fixture(scope="module")
def session() -> Session:
    return planted_session()


@pytest.fixture(scope="module")
def result(session: Session):
    return analyze_session(session)


def test_every_definition_is_computed_and_all_is_the_default_fit(session, result) -> None:
    assert tuple(result.definitions) == FULCRUM_DEFINITIONS
    assert all(d.computed for d in result.definitions.values())
    full = fit_fulcrum(session.wrist_mm, session.axis)
    assert np.array_equal(result.definitions["all"].fit.fulcrum_mm, full.fulcrum_mm)
    assert result.definitions["all"].mean_error_norm_mm == result.mean_error_norm_mm
    means = [d.mean_error_norm_mm for d in result.definitions.values()]
    assert len({round(m, 3) for m in means}) == len(means)  # the planted drift separates them


def test_survey_is_the_fit_of_the_samples_before_the_first_core(session, result) -> None:
    first = session.events[0].stamp_ns
    before = session.stamp_ns < first
    ref = fit_fulcrum(session.wrist_mm[before], session.axis[before])
    d = result.definitions["survey"]
    assert d.n_samples == int(before.sum())
    np.testing.assert_allclose(d.fit.fulcrum_mm, ref.fulcrum_mm, atol=1e-6)
    np.testing.assert_allclose(
        [s.error_norm_mm for s in d.sites], lever_errors(session, ref.fulcrum_mm), atol=1e-6
    )


def test_sites_is_the_fit_of_one_line_per_core(session, result) -> None:
    idx = [int(np.argmin(np.abs(session.stamp_ns - e.stamp_ns))) for e in session.events]
    ref = fit_fulcrum(session.wrist_mm[idx], session.axis[idx])
    d = result.definitions["sites"]
    assert d.n_samples == len(idx)
    np.testing.assert_allclose(d.fit.fulcrum_mm, ref.fulcrum_mm, atol=1e-6)
    np.testing.assert_allclose(
        [s.error_norm_mm for s in d.sites], lever_errors(session, ref.fulcrum_mm), atol=1e-6
    )


def test_holds_is_the_fit_of_the_held_samples(session, result) -> None:
    mask = result.holds.mask
    ref = fit_fulcrum(session.wrist_mm[mask], session.axis[mask])
    d = result.definitions["holds"]
    assert d.n_samples == int(mask.sum())
    np.testing.assert_allclose(d.fit.fulcrum_mm, ref.fulcrum_mm, atol=1e-6)
    np.testing.assert_allclose(
        [s.error_norm_mm for s in d.sites], lever_errors(session, ref.fulcrum_mm), atol=1e-6
    )
    # the 6 planted holds are found, each core inside its own, and little else is held
    assert result.holds.n == 6
    # each within the planted 10 s; the move here starts at full speed, so the centred motion
    # test loses up to one window (each side of a sample) at each edge (core/holds.py)
    w = result.holds.window_s
    assert all(s.in_hold and 10.0 - 2 * w <= s.hold_s <= 10.0 for s in result.sites)
    for (lo, hi), (start, end) in zip(planted_holds(), result.holds.intervals_s, strict=True):
        assert lo <= start <= lo + w and hi - w <= end <= hi


def test_cross_is_a_brute_force_refit_per_core(session, result) -> None:
    d = result.definitions["cross"]
    assert d.fit is None
    t = session.t_s
    for k, (e, s) in enumerate(zip(session.events, d.sites, strict=True)):
        t_ev = (e.stamp_ns - session.stamp_ns[0]) * 1e-9
        keep = np.abs(t - t_ev) > 15.0 + 1e-9
        ref = fit_fulcrum(session.wrist_mm[keep], session.axis[keep])
        np.testing.assert_allclose(s.fulcrum_mm, ref.fulcrum_mm, atol=1e-6)
        assert s.error_norm_mm == pytest.approx(lever_errors(session, ref.fulcrum_mm)[k], abs=1e-6)


def test_cross_as_primary_fills_the_sites_with_out_of_sample_errors(session, result) -> None:
    res = analyze_session(session, fulcrum_from="cross", cross_exclude_s=5.0)
    assert res.fulcrum_from == "cross" and res.cross_exclude_s == 5.0
    assert np.array_equal(res.fit.fulcrum_mm, result.fit.fulcrum_mm)  # no single A: all's
    cross = res.definitions["cross"]
    assert [s.error_norm_mm for s in res.sites] == [s.error_norm_mm for s in cross.sites]
    assert res.mean_error_norm_mm == cross.mean_error_norm_mm
    doc = res.to_json_dict()
    assert doc["fulcrum_from"] == "cross" and doc["definitions"]["cross"]["fulcrum_mm"] is None
    # the top level says whose A it holds: all's, as cross has one A per core
    assert doc["fulcrum_definition"] == "all"
    assert doc["fulcrum_mm"] == doc["definitions"]["all"]["fulcrum_mm"]
    assert all(len(s["fulcrum_mm"]) == 3 for s in doc["definitions"]["cross"]["sites"])


def test_a_primary_definition_fills_the_top_level_keys(session) -> None:
    res = analyze_session(session, fulcrum_from="survey")
    d = res.definitions["survey"]
    assert np.array_equal(res.fit.fulcrum_mm, d.fit.fulcrum_mm)
    assert res.mean_error_norm_mm == pytest.approx(d.mean_error_norm_mm, abs=1e-12)
    doc = res.to_json_dict()
    assert doc["fulcrum_definition"] == "survey"
    assert doc["fulcrum_mm"] == doc["definitions"]["survey"]["fulcrum_mm"]


def test_a_definition_that_cannot_be_computed_is_null_with_a_reason() -> None:
    s = planted_session(first_event_s=5.0)
    # the first core at 5 s: the 0.1 s of samples before it barely pivot
    early = Session(
        stamp_ns=s.stamp_ns,
        wrist_mm=s.wrist_mm,
        axis=s.axis,
        tip_mm=s.tip_mm,
        events=(BiopsyEvent(int(s.stamp_ns[1]), "RBL"), *s.events[1:]),
        metadata=s.metadata,
    )
    res = analyze_session(early)
    survey = res.definitions["survey"]
    assert not survey.computed and survey.fit is None and survey.sites == ()
    assert survey.reason == (
        "1 samples before the first core: fulcrum fit needs at least 3 probe axes (lines), "
        "got 1: record more poses"
    )
    doc = res.to_json_dict()["definitions"]["survey"]
    assert doc["fulcrum_mm"] is None and doc["mean_error_norm_mm"] is None
    assert doc["reason"] == survey.reason
    with pytest.raises(InvalidInputError, match=r"^--fulcrum-from survey: the definition cannot"):
        analyze_session(early, fulcrum_from="survey")


def test_no_event_leaves_every_definition_but_all_null() -> None:
    s = planted_session()
    bare = Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, metadata=s.metadata)
    res = analyze_session(bare)
    assert res.definitions["all"].computed
    for name in FULCRUM_DEFINITIONS[1:]:
        assert res.definitions[name].reason == "the session has no biopsy event"


def test_leave_one_out_running_sums_equal_brute_force_refits() -> None:
    rng = np.random.default_rng(3)
    n = 20_000
    t = np.sort(rng.uniform(0.0, 400.0, n))
    u = rng.normal([0.0, 1.0, 0.0], 0.12, (n, 3))
    u /= np.linalg.norm(u, axis=1)[:, None]
    wrist = np.array([3e3, -2e3, 5e3]) - u * rng.uniform(150, 300, n)[:, None]
    wrist += rng.normal(0.0, 0.5, (n, 3))
    ev = np.array([0.0, 37.2, 150.0, 151.0, 399.9])
    loo = leave_one_out_fulcrum(t, wrist, u, ev, exclude_s=12.5)
    for k, e in enumerate(ev):
        keep = np.abs(t - e) > 12.5
        ref = fit_fulcrum(wrist[keep], u[keep])
        np.testing.assert_allclose(loo.fulcrum_mm[k], ref.fulcrum_mm, atol=1e-6)
        assert loo.n_samples[k] == keep.sum()


def test_leave_one_out_block_size_does_not_change_a_digit(monkeypatch) -> None:
    """The running sums are added block by block in the order of one cumsum of all samples."""
    from fulcrum_analysis.core import crossval

    rng = np.random.default_rng(4)
    n = 10_001
    t = np.sort(rng.uniform(0.0, 100.0, n))
    u = rng.normal([0.0, 1.0, 0.0], 0.12, (n, 3))
    wrist = np.array([3e3, -2e3, 5e3]) - u * rng.uniform(150, 300, n)[:, None]
    ev = np.array([0.0, 10.0, 50.0, 99.99, t[-1]])  # a fold at each end of the session
    ref = leave_one_out_fulcrum(t, wrist, u, ev, exclude_s=2.0)
    for block in (1, 7, 4096, n - 1, n, 10 * n):
        monkeypatch.setattr(crossval, "BLOCK_SAMPLES", block)
        got = leave_one_out_fulcrum(t, wrist, u, ev, exclude_s=2.0)
        np.testing.assert_array_equal(got.fulcrum_mm, ref.fulcrum_mm)
        np.testing.assert_array_equal(got.condition_number, ref.condition_number)
        np.testing.assert_array_equal(got.n_samples, ref.n_samples)


def test_leave_one_out_refuses_a_fold_with_too_few_lines() -> None:
    t = np.arange(10.0)
    u = np.tile([0.0, 1.0, 0.0], (10, 1)) + np.random.default_rng(0).normal(0, 0.1, (10, 3))
    with pytest.raises(IllConditionedError) as err:
        leave_one_out_fulcrum(t, -200 * u, u, [4.5], exclude_s=4.0)
    assert str(err.value) == (
        "leave-one-core-out fit of core 1 at 4.5 s: only 2 samples are left after leaving out "
        "the samples within 4 s; use a smaller --cross-exclude-s"
    )


def test_a_sample_exactly_on_the_window_edge_is_left_out() -> None:
    """|t - t_event| <= exclude_s in integer nanoseconds: both edge samples out, whatever rounds."""
    start = 1_700_000_000_123_456_789
    stamps = start + np.arange(4000, dtype=np.int64) * 10_000_000  # 100 Hz
    t = (stamps - start) * 1e-9
    rng = np.random.default_rng(1)
    u = rng.normal([0.0, 1.0, 0.0], 0.1, (t.size, 3))
    wrist = np.array([1.0, 2.0, 3.0]) - u * 200.0
    ev_ns = stamps[[1600, 2333]] + np.array([0, 0])
    ev = (ev_ns - start) * 1e-9
    loo = leave_one_out_fulcrum(t, wrist, u, ev, exclude_s=15.0)
    assert loo.n_excluded.tolist() == [3001, 3001]  # 1500 samples each side and the core's own
    spans = np.array([[t[1000], t[1700]], [np.nan, np.nan]])
    with_hold = leave_one_out_fulcrum(t, wrist, u, ev, exclude_s=2.0, spans_s=spans)
    # core 1: its hold (samples 1000-1700) and +-2 s; core 2: +-2 s only
    assert with_hold.n_excluded.tolist() == [1801 - 1000, 401]
    keep = np.ones(t.size, dtype=bool)
    keep[1000:1801] = False
    ref = fit_fulcrum(wrist[keep], u[keep])
    np.testing.assert_allclose(with_hold.fulcrum_mm[0], ref.fulcrum_mm, atol=1e-6)


def test_cross_leaves_out_the_cores_whole_hold(session, result) -> None:
    """With a window shorter than the hold, cross still fits A without any of the core's hold."""
    res = analyze_session(session, cross_exclude_s=1.0)
    t_ns = session.stamp_ns - session.stamp_ns[0]
    h_ns = np.round(res.holds.intervals_s * 1e9).astype(np.int64)
    for e, s in zip(session.events, res.definitions["cross"].sites, strict=True):
        lo, hi = h_ns[res.holds.containing([(e.stamp_ns - session.stamp_ns[0]) * 1e-9])[0]]
        ev = e.stamp_ns - session.stamp_ns[0]
        out = ((t_ns >= lo) & (t_ns <= hi)) | (np.abs(t_ns - ev) <= 1_000_000_000)
        ref = fit_fulcrum(session.wrist_mm[~out], session.axis[~out])
        np.testing.assert_allclose(s.fulcrum_mm, ref.fulcrum_mm, atol=1e-6)
    window_only = res.cross_variants["cross_window_15s"]
    assert [s.error_norm_mm for s in window_only.sites] == [
        s.error_norm_mm for s in result.definitions["cross"].sites
    ]  # the planted 10 s holds lie inside +-15 s
