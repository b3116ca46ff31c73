"""The Session record and the site labels."""

from __future__ import annotations

import numpy as np
import pytest

from fulcrum_analysis.errors import SessionFormatError, UnknownSiteError
from fulcrum_analysis.session import BiopsyEvent, Session, seal
from fulcrum_analysis.sites import (
    SYSTEMATIC_SITES,
    check_site,
    describe_site,
    site_kind,
    site_sort_key,
)


def _session(n: int = 5, **over: object) -> Session:
    axis = np.tile([0.0, 0.0, 1.0], (n, 1))
    wrist = np.zeros((n, 3))
    kw: dict[str, object] = dict(
        stamp_ns=np.arange(n, dtype=np.int64) * 10_000_000 + 1_700_000_000_000_000_000,
        wrist_mm=wrist,
        axis=axis,
        tip_mm=wrist + 250.0 * axis,
        events=(BiopsyEvent(1_700_000_000_020_000_000, "RBL"),),
        metadata={"patient_id": "P01"},
    )
    kw.update(over)
    return Session(**kw)  # type: ignore[arg-type]


def test_twelve_systematic_sites_distinct_and_described() -> None:
    assert len(SYSTEMATIC_SITES) == 12 == len(set(SYSTEMATIC_SITES))
    assert describe_site("LAM") == "left apex medial"
    assert describe_site("T2") == "targeted core 2"
    assert site_kind("T14") == "targeted"
    assert sorted(["T2", "LAM", "T1", "RBL"], key=site_sort_key) == ["RBL", "LAM", "T1", "T2"]


@pytest.mark.parametrize("label", ["XBL", "T0", "t1", "T", "RB", "", "T1 "])
def test_unknown_site_rejected_with_message(label: str) -> None:
    with pytest.raises(UnknownSiteError, match=r"unknown biopsy site label .* expected one of RBL"):
        check_site(label)


def test_session_is_read_only_and_derives_times() -> None:
    s = _session()
    assert s.n_samples == 5
    np.testing.assert_allclose(s.t_s, [0.0, 0.01, 0.02, 0.03, 0.04])
    np.testing.assert_allclose(s.probe_length_mm, 250.0)
    np.testing.assert_array_equal(s.event_indices(), [2])
    with pytest.raises(ValueError, match="read-only"):
        s.wrist_mm[0, 0] = 1.0
    assert s.patient_id == "P01"


def test_a_session_copies_every_array_but_a_sealed_one() -> None:
    wrist = np.zeros((5, 3))
    assert not np.shares_memory(_session(wrist_mm=wrist).wrist_mm, wrist)  # writable: copied
    view = wrist[:]
    view.setflags(write=False)  # read-only, but its base can still be written: copied
    assert not np.shares_memory(_session(wrist_mm=view).wrist_mm, wrist)
    sealed = seal(np.zeros((5, 3))[:])  # the view and its base read-only: taken as it is
    assert _session(wrist_mm=sealed).wrist_mm is sealed
    assert not sealed.flags.writeable and not sealed.base.flags.writeable
    assert _session(wrist_mm=seal(np.zeros((5, 3), np.float32))).wrist_mm.dtype == np.float64


def test_a_loaded_session_holds_the_loaders_arrays(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fulcrum_analysis.io import read_session, write_session

    write_session(_session(), tmp_path / "s.mcap")
    s = read_session(tmp_path / "s.mcap")
    for a in (s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm):
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0
    np.testing.assert_array_equal(s.wrist_mm, _session().wrist_mm)


def test_a_read_session_is_checked_once_by_the_reader(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from fulcrum_analysis.io import read_session, write_session

    write_session(_session(), tmp_path / "s.mcap")
    orders: list[int] = []
    real = Session._check_order

    def counted(self: Session) -> None:
        orders.append(self.n_samples)
        real(self)

    monkeypatch.setattr(Session, "_check_order", counted)
    s = read_session(tmp_path / "s.mcap")
    # the mapping refused stamps out of order, quaternions off unit and events out of order
    assert orders == [] and s.n_samples == 5
    Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, s.events)  # by hand: checked whole
    assert orders == [5]
    with pytest.raises(SessionFormatError, match="probe axis is not a unit vector at sample 0"):
        Session(s.stamp_ns, s.wrist_mm, 2.0 * s.axis, s.tip_mm, s.events)
    tip = np.array(s.tip_mm)
    tip[2] = np.inf  # the reader's own flag still checks the tip (derived from a probe length?)
    with pytest.raises(
        SessionFormatError, match=r"tip_mm is not finite \(NaN or Inf\) at sample 2"
    ):
        Session(s.stamp_ns, s.wrist_mm, s.axis, tip, s.events, _read_checked=True)
    # the readers' flag is keyword-only: a Session built by position is checked whole
    with pytest.raises(TypeError, match="positional"):
        Session(s.stamp_ns, s.wrist_mm, 2.0 * s.axis, s.tip_mm, (), {}, {}, None, None, (), True)


def test_session_rejects_non_unit_axis() -> None:
    with pytest.raises(SessionFormatError, match="probe axis is not a unit vector at sample 0"):
        _session(axis=np.tile([0.0, 0.0, 2.0], (5, 1)))


def test_session_rejects_nan_and_backward_stamps() -> None:
    w = np.zeros((5, 3))
    w[3, 1] = np.nan
    nan_message = r"wrist_mm is not finite \(NaN or Inf\) at sample 3"
    with pytest.raises(SessionFormatError, match=nan_message):
        _session(wrist_mm=w)
    with pytest.raises(SessionFormatError, match="stamps are not strictly increasing at sample 2"):
        _session(stamp_ns=np.array([0, 1, 1, 2, 3]))


def test_session_pickles_through_the_constructor() -> None:
    import pickle

    from fulcrum_analysis.session import TruthSeries

    s = _session(
        truth={"fulcrum": TruthSeries(np.arange(2), np.ones((2, 3)))},
        notes=("analysed as a lab recording",),
    )
    back = pickle.loads(pickle.dumps(s))
    assert back.notes == ("analysed as a lab recording",)  # the reader's notes come back too
    np.testing.assert_array_equal(back.wrist_mm, s.wrist_mm)
    assert back.events == s.events and dict(back.metadata) == {"patient_id": "P01"}
    np.testing.assert_array_equal(back.truth["fulcrum"].values, np.ones((2, 3)))
    assert not back.tip_mm.flags.writeable and not back.truth["fulcrum"].values.flags.writeable


def _gappy(events: tuple[BiopsyEvent, ...], **over: object) -> Session:
    # 100 Hz from t = 0 to 1 s, nothing for 5 s, 100 Hz again from t = 6 s to 7 s
    t0 = 1_700_000_000_000_000_000
    rel = np.r_[np.arange(101), 600 + np.arange(101)].astype(np.int64) * 10_000_000
    axis = np.tile([0.0, 0.0, 1.0], (rel.size, 1))
    wrist = np.zeros((rel.size, 3))
    kw: dict[str, object] = dict(
        stamp_ns=t0 + rel, wrist_mm=wrist, axis=axis, tip_mm=wrist + 250.0 * axis, events=events
    )
    kw.update(over)
    return Session(**kw)  # type: ignore[arg-type]


T0 = 1_700_000_000_000_000_000


def test_event_in_a_gap_of_the_pose_stream_is_refused() -> None:
    with pytest.raises(SessionFormatError) as info:
        _gappy((BiopsyEvent(T0 + 500_000_000, "RBL"), BiopsyEvent(T0 + 3_500_000_000, "LAM")))
    assert str(info.value) == (
        "biopsy event LAM at t = 3.5 s falls in a gap of the pose stream: its nearest pose "
        "sample is 2.5 s away, more than the 0.05 s allowed (max(2 x median sample period, "
        "0.05 s)); the pose at the core is unknown"
    )
    # named after the file when the session has one
    with pytest.raises(SessionFormatError) as info:
        _gappy((BiopsyEvent(T0 + 1_060_000_000, "T1"),), source_path="s.mcap")
    assert str(info.value) == (
        "s.mcap: biopsy event T1 at t = 1.06 s falls in a gap of the pose stream: its nearest "
        "pose sample is 0.06 s away, more than the 0.05 s allowed (max(2 x median sample "
        "period, 0.05 s)); the pose at the core is unknown"
    )
    # within the limit of a sample: accepted (the nearest sample is the event's pose)
    s = _gappy((BiopsyEvent(T0 + 1_049_000_000, "T1"), BiopsyEvent(T0 + 5_951_000_000, "T2")))
    assert s.event_indices().tolist() == [100, 101]


def test_event_outside_the_recorded_poses_is_refused() -> None:
    with pytest.raises(SessionFormatError) as info:
        _gappy((BiopsyEvent(T0 - 2_000_000_000, "RBL"),))
    assert str(info.value) == (
        "biopsy event RBL at t = -2 s is outside the recorded poses (0 to 7 s): its nearest "
        "pose sample is 2 s away, more than the 0.05 s allowed (max(2 x median sample period, "
        "0.05 s)); the pose at the core is unknown"
    )
    with pytest.raises(SessionFormatError) as info:
        _gappy((BiopsyEvent(T0 + 7_051_000_000, "RBM"),))
    assert str(info.value) == (
        "biopsy event RBM at t = 7.051 s is outside the recorded poses (0 to 7 s): its nearest "
        "pose sample is 0.051 s away, more than the 0.05 s allowed (max(2 x median sample "
        "period, 0.05 s)); the pose at the core is unknown"
    )
    assert _gappy((BiopsyEvent(T0 + 7_050_000_000, "RBM"),)).event_indices().tolist() == [201]


def test_event_gap_limit_follows_a_slow_sample_rate() -> None:
    # 1 Hz: the limit is 2 periods (2 s), not the 0.05 s floor
    stamp = T0 + np.arange(10, dtype=np.int64) * 1_000_000_000
    axis = np.tile([0.0, 0.0, 1.0], (10, 1))
    ok = Session(
        stamp,
        np.zeros((10, 3)),
        axis,
        250.0 * axis,
        events=(BiopsyEvent(T0 + 10_900_000_000, "RBL"),),
    )
    assert ok.event_indices().tolist() == [9]
    with pytest.raises(SessionFormatError) as info:
        Session(
            stamp,
            np.zeros((10, 3)),
            axis,
            250.0 * axis,
            events=(BiopsyEvent(T0 + 11_500_000_000, "RBL"),),
        )
    assert str(info.value) == (
        "biopsy event RBL at t = 11.5 s is outside the recorded poses (0 to 9 s): its nearest "
        "pose sample is 2.5 s away, more than the 2 s allowed (max(2 x median sample period, "
        "0.05 s)); the pose at the core is unknown"
    )
    # one sample: only the floor
    with pytest.raises(SessionFormatError) as info:
        Session(
            stamp[:1], np.zeros((1, 3)), axis[:1], 250.0 * axis[:1],
            events=(BiopsyEvent(T0 + 100_000_000, "RBL"),),
        )  # fmt: skip
    assert str(info.value) == (
        "biopsy event RBL at t = 0.1 s is outside the recorded poses (0 to 0 s): its nearest "
        "pose sample is 0.1 s away, more than the 0.05 s allowed (max(2 x median sample period, "
        "0.05 s)); the pose at the core is unknown"
    )
