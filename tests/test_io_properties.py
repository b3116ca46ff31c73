"""Property-based round trips (hypothesis): edge cases seeded loops may miss."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fulcrum_analysis.io import read_session, write_session
from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries

coords = st.floats(min_value=-5e3, max_value=5e3, allow_nan=False, allow_infinity=False)


@st.composite
def sessions(draw: st.DrawFn) -> Session:
    n = draw(st.integers(1, 40))
    start = draw(st.integers(0, 2**62 // 4))
    steps = draw(arrays(np.int64, n, elements=st.integers(1, 10**9)))
    stamp = start + np.cumsum(steps)
    wrist = draw(arrays(np.float64, (n, 3), elements=coords))
    raw = draw(arrays(np.float64, (n, 3), elements=st.floats(-1, 1, allow_nan=False)))
    raw[np.linalg.norm(raw, axis=1) < 1e-3] = (0.0, 0.0, -1.0)
    axis = raw / np.linalg.norm(raw, axis=1)[:, None]
    # anywhere within 5 m per coordinate (under read_session's 10 m limit), not only near W
    tip = draw(arrays(np.float64, (n, 3), elements=coords))
    idx = sorted(draw(st.sets(st.integers(0, n - 1), max_size=4)))
    sites = draw(
        st.lists(
            st.sampled_from(["RBL", "LAM", "T1", "T9", "T10"]), min_size=len(idx), max_size=len(idx)
        )
    )
    events = tuple(BiopsyEvent(int(stamp[i]), s) for i, s in zip(idx, sites, strict=True))
    meta = draw(st.dictionaries(st.text(min_size=1, max_size=8), st.text(max_size=12), max_size=3))
    k = draw(st.sampled_from([1, 3, 4]))
    m = draw(st.integers(0, 5))
    truth = {
        "x": TruthSeries(
            np.arange(m, dtype=np.int64) * 7, draw(arrays(np.float64, (m, k), elements=coords))
        )
    }
    return Session(stamp, wrist, axis, tip, events=events, metadata=meta, truth=truth)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    s=sessions(), compression=st.sampled_from(["zstd", "lz4", "none"]), chunk=st.integers(64, 5000)
)
def test_round_trip_property(s: Session, compression: str, chunk: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.mcap"
        write_session(s, path, compression=compression, chunk_size=chunk)  # type: ignore[arg-type]
        r = read_session(path, truth=True)
    np.testing.assert_array_equal(r.stamp_ns, s.stamp_ns)
    np.testing.assert_allclose(r.wrist_mm, s.wrist_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.tip_mm, s.tip_mm, rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.axis, s.axis, rtol=0, atol=1e-12)
    assert r.events == s.events
    assert dict(r.metadata) == {"format_version": "1", **s.metadata}
    np.testing.assert_array_equal(r.truth["x"].stamp_ns, s.truth["x"].stamp_ns)
    np.testing.assert_allclose(r.truth["x"].values, s.truth["x"].values, rtol=0, atol=1e-9)


def test_the_quaternion_of_an_axis_within_1e_150_of_minus_z_is_a_unit_one() -> None:
    """Near -z the quaternion's squares underflow; its norm was taken from them, and the axis
    (3.4e-162, 3.4e-162, -1) (found by the round-trip property) gave a quaternion of norm
    1.0747. Every quaternion is a unit one, and turns +z onto its axis."""
    from fulcrum_analysis.io import axis_to_quaternion, quaternion_to_axis

    axes = np.array([[3.4e-162, 3.4e-162, -1.0], [1e-200, -1e-200, -1.0], [1e-320, 0.0, -1.0],
                     [0.0, 0.0, -1.0], [0.6, 0.0, 0.8], [0.0, 0.0, 1.0]])  # fmt: skip
    q = axis_to_quaternion(axes)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=4e-16)
    np.testing.assert_allclose(quaternion_to_axis(q), axes, rtol=0, atol=4e-16)
