"""Small synthetic sessions for the report tests, built from the Session API alone.

A probe of length ``L`` pivots about a fulcrum that drifts along a known path; the wrist moves on
a cone around the mean fulcrum. The tip is ``W + L u`` exactly, so the fixed-fulcrum tip error is
due to the drift alone. Fast (a few thousand samples) and independent of the simulator.
"""

from __future__ import annotations

import numpy as np

from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries
from fulcrum_analysis.sites import SYSTEMATIC_SITES

PROBE_MM = 250.0


def make_session(
    patient_id: str = "patient-01",
    *,
    n: int = 3000,
    rate_hz: float = 10.0,
    seed: int = 0,
    n_targeted: int = 3,
    drift_mm: float = 12.0,
    truth: bool = True,
    sites: tuple[str, ...] | None = None,
) -> Session:
    """A session of ``n`` samples with 12 systematic cores and ``n_targeted`` targeted ones."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate_hz
    dur = t[-1]
    a0 = np.array([5.0, 170.0, -3.0]) + rng.normal(scale=2.0, size=3)
    phase = rng.uniform(0, 2 * np.pi)
    fulcrum = (
        a0
        + drift_mm
        * np.c_[
            np.sin(2 * np.pi * t / dur + phase),
            0.3 * np.cos(2 * np.pi * t / dur),
            0.6 * (t / dur - 0.5),
        ]
    )
    # the probe sweeps a cone of about 15 degrees around +y
    theta = np.deg2rad(10.0 + 5.0 * np.sin(2 * np.pi * t / 37.0))
    phi = 2 * np.pi * t / 23.0
    u = np.c_[np.sin(theta) * np.cos(phi), np.cos(theta), np.sin(theta) * np.sin(phi)]
    lever = 160.0 + 10.0 * np.sin(2 * np.pi * t / 51.0)
    wrist = fulcrum - lever[:, None] * u
    tip = wrist + PROBE_MM * u
    stamp = (1_700_000_000 * 10**9 + np.round(t * 1e9)).astype(np.int64)
    labels = (
        sites
        if sites is not None
        else (*SYSTEMATIC_SITES, *(f"T{k}" for k in range(1, n_targeted + 1)))
    )
    ev_idx = np.linspace(n * 0.05, n * 0.95, len(labels)).astype(int)
    events = tuple(BiopsyEvent(int(stamp[i]), s) for i, s in zip(ev_idx, labels, strict=True))
    return Session(
        stamp_ns=stamp,
        wrist_mm=wrist,
        axis=u,
        tip_mm=tip,
        events=events,
        metadata={
            "format_version": "1",
            "patient_id": patient_id,
            "source": "synthetic",
            "probe_length_m": f"{PROBE_MM / 1000:.3f}",
        },
        truth={"fulcrum": TruthSeries(stamp, fulcrum)} if truth else {},
    )
