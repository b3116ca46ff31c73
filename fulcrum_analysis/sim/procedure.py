r"""A synthetic biopsy procedure: the urologist's motion, the tissue's answer, the recorded session.

The urologist (robot in *free* mode) first surveys the gland with a few sweeps of the probe, then,
for each core (the 12 systematic ones in :data:`~fulcrum_analysis.sites.SYSTEMATIC_SITES` order,
then the targeted ``T1..T3``), moves the probe through 0-3 intermediate "looking" positions to the
configuration from which the needle guide reaches the site, switches to *locked* mode (the wrist is
held still) and takes the core: one biopsy event, at a random instant of the hold.

Motion
------
Every move of the wrist is a minimum-jerk segment between two knots,

.. math::  W(t) = W_k + (W_{k+1} - W_k)\,(10 s^3 - 15 s^4 + 6 s^5),
           \qquad s = (t - t_k) / (t_{k+1} - t_k),

and a pause or a hold is a segment with ``W_{k+1} = W_k``. The knots are tip targets (the site
configurations of :func:`~fulcrum_analysis.sim.anatomy.aim_probe`, or random tip positions around
the gland for surveys and looking positions) turned into wrist positions by the tissue model at the
knot's time. In free mode the hand adds a small physiological tremor (band-limited 6-12 Hz noise,
RMS ``tremor_mm``), faded in and out over ``0.3 s`` around the holds; in locked mode the commanded
wrist is constant.

Sensing
-------
The tissue model (:class:`~fulcrum_analysis.sim.tissue.TissueModel`) gives the true axis, tip and
fulcrum for every sample. The recorded wrist and tip carry independent encoder noise
(``N(0, sigma^2)`` per coordinate, default 0.05 mm), and the recorded axis is the unit vector from
the recorded wrist to the recorded tip, so the three streams are consistent.

Ground truth (``session.truth``): ``"fulcrum"`` (the true instantaneous fulcrum: the axis point in
the anal plane), ``"anal_rest"`` (the anal canal's rest point in that plane) and ``"tip"`` (the
noise-free tip), all (m, 3) mm, and ``"locked"`` ((m, 1): 1 while the robot is in locked mode, the
core's hold, 0 in free mode), at every ``truth_every``-th pose stamp.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.core.checks import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, check_option
from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.session import BiopsyEvent, Session, TruthSeries
from fulcrum_analysis.sim.anatomy import NeedleGuide, ProbeConfiguration, Prostate, aim_probe
from fulcrum_analysis.sim.tissue import TissueModel

__all__ = [
    "ProcedureParams",
    "SimulatedProcedure",
    "minimum_jerk",
    "simulate_procedure",
]

FloatArray = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]

#: Version of the simulator's output; bump it when the same parameters give other numbers.
SIM_VERSION = "1"


@dataclass(frozen=True)
class ProcedureParams:
    """How the procedure is run and recorded (all durations in s, lengths in mm).

    Parameters
    ----------
    rate_hz : float
        Pose sample rate, Hz.
    wrist_noise_mm, tip_noise_mm : float
        Standard deviation of the encoder noise per coordinate, mm.
    tremor_mm : float
        RMS of the hand tremor in free mode, mm (0: none).
    pace : float
        Multiplies every duration below (a slow or quick urologist).
    survey_s : (float, float)
        Range of the duration of the initial survey of the gland.
    survey_points : int
        Number of tip positions visited during the survey.
    move_s : (float, float)
        Range of the duration of one minimum-jerk move.
    pause_s : (float, float)
        Range of the pause at a looking position.
    via_points : (int, int)
        Range (inclusive) of the number of looking positions before each core.
    via_spread_mm : float
        Standard deviation of the lateral scatter of looking positions around the gland's
        projection on the rectum, mm.
    hold_s : (float, float)
        Range of the locked hold while a core is taken.
    fire_fraction : (float, float)
        When, as a fraction of the hold, the core is taken.
    truth_every : int
        Ground truth is recorded at every ``truth_every``-th pose sample (it changes slowly; a
        full-rate copy would double the file for nothing).
    start_ns : int
        Stamp of the first sample, ns (fixed, so that the same seed gives the same bytes).
    """

    rate_hz: float = 150.0
    wrist_noise_mm: float = 0.05
    tip_noise_mm: float = 0.05
    tremor_mm: float = 0.1
    pace: float = 1.0
    survey_s: tuple[float, float] = (90.0, 180.0)
    survey_points: int = 6
    move_s: tuple[float, float] = (2.5, 7.0)
    pause_s: tuple[float, float] = (2.0, 10.0)
    via_points: tuple[int, int] = (0, 3)
    via_spread_mm: float = 6.0
    hold_s: tuple[float, float] = (20.0, 45.0)
    fire_fraction: tuple[float, float] = (0.5, 0.85)
    truth_every: int = 5
    start_ns: int = 1_700_000_000_000_000_000

    def __post_init__(self) -> None:
        for name, allowed in (
            ("truth_every", AT_LEAST_ONE),
            ("rate_hz", POSITIVE),
            ("wrist_noise_mm", NON_NEGATIVE),
            ("tip_noise_mm", NON_NEGATIVE),
            ("tremor_mm", NON_NEGATIVE),
            ("pace", POSITIVE),
        ):
            check_option(
                f"ProcedureParams.{name}", getattr(self, name), allowed, error=SimulationError
            )
        for name in ("survey_s", "move_s", "pause_s", "hold_s"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise SimulationError(
                    f"ProcedureParams.{name}: expected 0 < low <= high s, got ({lo}, {hi})"
                )
        lo_f, hi_f = self.fire_fraction
        if not 0 <= lo_f <= hi_f <= 1:
            raise SimulationError(
                f"ProcedureParams.fire_fraction: expected 0 <= low <= high <= 1, got "
                f"{self.fire_fraction}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able parameters."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


@dataclass(frozen=True, eq=False)
class SimulatedProcedure:
    """A simulated session with what generated it.

    Attributes
    ----------
    session : Session
        The recorded session (noisy wrist, tip, axis; events; truth; metadata).
    configurations : ProbeConfiguration
        The aimed configuration of each core, in core order.
    hold_s : (k, 2) float
        Start and end of each core's locked hold, s from the first sample.
    """

    session: Session
    configurations: ProbeConfiguration
    hold_s: FloatArray


def minimum_jerk(t_s: npt.ArrayLike, knot_t_s: npt.ArrayLike, knot_mm: npt.ArrayLike) -> FloatArray:
    """Minimum-jerk interpolation between knots (rest to rest at every knot).

    Parameters
    ----------
    t_s : (n,) float
        Sample times, s; outside ``[knot_t_s[0], knot_t_s[-1]]`` the first or last knot is held.
    knot_t_s : (k,) float
        Strictly increasing knot times, s.
    knot_mm : (k, d) float
        Positions at the knots, mm.

    Returns
    -------
    (n, d) float
        Positions, mm; velocity and acceleration vanish at every knot.
    """
    t = np.asarray(t_s, dtype=np.float64)
    kt = np.asarray(knot_t_s, dtype=np.float64)
    kp = np.asarray(knot_mm, dtype=np.float64)
    if kt.ndim != 1 or kt.size < 2 or (np.diff(kt) <= 0).any():
        raise SimulationError("minimum_jerk: knot times must be at least 2, strictly increasing")
    seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, kt.size - 2)
    s = np.clip((t - kt[seg]) / (kt[seg + 1] - kt[seg]), 0.0, 1.0)
    shape = s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    return np.asarray(kp[seg] + (kp[seg + 1] - kp[seg]) * shape[:, None], dtype=np.float64)


def _tremor(
    rng: np.random.Generator, n: int, rate_hz: float, rms_mm: float, free: FloatArray
) -> FloatArray:
    """(n, 3) band-limited (6-12 Hz) tremor of RMS ``rms_mm`` times the free-mode envelope."""
    if rms_mm == 0 or n < 64:
        return np.zeros((n, 3))
    from scipy.signal import butter, sosfiltfilt

    nyq = 0.5 * rate_hz
    hi = min(12.0, 0.9 * nyq)
    lo = min(6.0, 0.5 * hi)
    sos = butter(2, [lo / nyq, hi / nyq], btype="band", output="sos")
    x = sosfiltfilt(sos, rng.normal(size=(n, 3)), axis=0)
    x *= rms_mm / max(float(np.sqrt((x**2).mean())), 1e-300)
    return np.asarray(x * free[:, None], dtype=np.float64)


def _envelope(t: FloatArray, holds: FloatArray, ramp_s: float) -> FloatArray:
    """1 in free mode, 0 during holds, cosine ramps of ``ramp_s`` outside each hold."""
    env = np.ones_like(t)
    for start, end in holds:
        before = (t > start - ramp_s) & (t < start)
        after = (t > end) & (t < end + ramp_s)
        env[(t >= start) & (t <= end)] = 0.0
        fade_out = 0.5 * (1 + np.cos(np.pi * (t[before] - start + ramp_s) / ramp_s))
        fade_in = 0.5 * (1 - np.cos(np.pi * (t[after] - end) / ramp_s))
        env[before] = np.minimum(env[before], fade_out)
        env[after] = np.minimum(env[after], fade_in)
    return env


def simulate_procedure(
    model: TissueModel,
    prostate: Prostate,
    guide: NeedleGuide,
    params: ProcedureParams,
    rng: np.random.Generator,
    *,
    metadata: Mapping[str, str] | None = None,
    sim_params: Mapping[str, Any] | None = None,
    progress: Progress | None = None,
) -> SimulatedProcedure:
    """Simulate one biopsy procedure and record it as a :class:`~fulcrum_analysis.session.Session`.

    Parameters
    ----------
    model : TissueModel
        The patient's tissue (``supports[0]`` the anal canal).
    prostate : Prostate
        The gland and its sites; cores are taken in ``prostate.labels`` order.
    guide : NeedleGuide
        Needle-guide geometry and aiming rule.
    params : ProcedureParams
        Timing, rate and noise.
    rng : numpy.random.Generator
        Source of the motion's and the noise's randomness.
    metadata : mapping of str to str, optional
        Extra metadata (e.g. ``patient_id``); the format keys are filled in here.
    sim_params : mapping, optional
        Generating parameters to record (JSON) under the ``sim_params`` metadata key, with the
        tissue, anatomy, guide and procedure parameters added.
    progress : callable, optional
        Called as ``progress(done, total)`` after each stage (4 stages).

    Returns
    -------
    SimulatedProcedure
    """
    total = 4
    pace = params.pace
    labels = prostate.labels
    sites = prostate.site_array_mm
    n_cores = len(labels)

    def draw(rng_range: tuple[float, float]) -> float:
        return float(rng.uniform(*rng_range)) * pace

    # -- 1. the plan: knot times and tip targets ------------------------------------------
    # looking positions: the tip scattered around the mean of the cores' tip positions (known
    # once the cores are aimed, step 2): draw the scatter now, place it then
    def look_points(k: int, spread: float) -> FloatArray:
        scatter = np.clip(rng.normal(0.0, 1.0, (k, 3)), -2.5, 2.5)
        return np.asarray(scatter * spread * np.array([1.0, 0.4, 0.5]), dtype=np.float64)

    knot_t: list[float] = [0.0]
    knot_kind: list[tuple[str, int]] = [("look", 0)]  # ("look", i) or ("site", core)
    looks: list[FloatArray] = [look_points(1, 0.0)[0]]
    t = 0.0
    survey_total = draw(params.survey_s)
    n_survey = max(params.survey_points, 1)
    survey = look_points(n_survey, params.via_spread_mm)
    for p in survey:
        t += survey_total / (2 * n_survey)
        knot_t.append(t)
        knot_kind.append(("look", len(looks)))
        looks.append(p)
        t += survey_total / (2 * n_survey)
        knot_t.append(t)
        knot_kind.append(("look", len(looks) - 1))
    holds = np.zeros((n_cores, 2))
    fire_t = np.zeros(n_cores)
    for core in range(n_cores):
        n_via = int(rng.integers(params.via_points[0], params.via_points[1] + 1))
        for p in look_points(n_via, params.via_spread_mm):
            t += draw(params.move_s)
            knot_t.append(t)
            knot_kind.append(("look", len(looks)))
            looks.append(p)
            t += draw(params.pause_s)
            knot_t.append(t)
            knot_kind.append(("look", len(looks) - 1))
        t += draw(params.move_s)
        knot_t.append(t)
        knot_kind.append(("site", core))
        hold = draw(params.hold_s)
        holds[core] = (t, t + hold)
        fire_t[core] = t + hold * float(rng.uniform(*params.fire_fraction))
        t += hold
        knot_t.append(t)
        knot_kind.append(("site", core))
    t += draw(params.move_s)
    knot_t.append(t)
    knot_kind.append(("look", 0))
    knot_times = np.array(knot_t)
    if progress:
        progress(1, total)

    # -- 2. knots in wrist space ------------------------------------------------------------
    # each core is aimed when its hold starts (the urologist aims on the live image)
    # the gland moves with the rectum (the last support): same lateral displacement
    rectum = model.supports[-1]
    rest0 = rectum.rest_at(np.zeros(1))
    shift = rectum.rest_at(holds[:, 0]) - rest0
    configs = aim_probe(model, sites, holds[:, 0], guide, shift_mm=shift)
    # looking positions scatter around the cores' mean tip in the anatomy's frame, and move
    # with the anatomy: placed where the gland is at the look's own time
    centre_tip = configs.tip_mm.mean(axis=0)
    centre_tip[[0, 2]] -= shift.mean(axis=0)
    look_idx = [i for i, (kind, _) in enumerate(knot_kind) if kind == "look"]
    look_tips = centre_tip + np.array(looks)[[knot_kind[i][1] for i in look_idx]]
    look_tips[:, [0, 2]] += rectum.rest_at(knot_times[look_idx]) - rest0
    look_wrists = model.inverse(look_tips, knot_times[look_idx])
    knot_w = np.empty((knot_times.size, 3))
    knot_w[look_idx] = look_wrists
    for i, (kind, j) in enumerate(knot_kind):
        if kind == "site":
            knot_w[i] = configs.wrist_mm[j]
    # a looking position is held still during its pause: copy the first of each pair
    for i in range(1, knot_times.size):
        if knot_kind[i] == knot_kind[i - 1]:
            knot_w[i] = knot_w[i - 1]
    if progress:
        progress(2, total)

    # -- 3. samples -------------------------------------------------------------------------
    dt_ns = round(1e9 / params.rate_hz)
    n = int(np.floor(knot_times[-1] * 1e9 / dt_ns)) + 1
    stamp_rel = np.arange(n, dtype=np.int64) * dt_ns
    t_s = stamp_rel.astype(np.float64) * 1e-9
    wrist = minimum_jerk(t_s, knot_times, knot_w)
    free = _envelope(t_s, holds, 0.3)
    wrist = wrist + _tremor(rng, n, params.rate_hz, params.tremor_mm, free)
    eq = model.equilibrium(wrist, t_s)
    if progress:
        progress(3, total)

    # -- 4. sensing and the record ----------------------------------------------------------
    wrist_meas = wrist + rng.normal(0.0, params.wrist_noise_mm, wrist.shape)
    tip_meas = eq.tip_mm + rng.normal(0.0, params.tip_noise_mm, wrist.shape)
    axis_meas = tip_meas - wrist_meas
    axis_meas /= np.linalg.norm(axis_meas, axis=1, keepdims=True)
    stamps = params.start_ns + stamp_rel
    fire_ns = params.start_ns + np.round(fire_t * 1e9).astype(np.int64)
    events = tuple(
        BiopsyEvent(stamp_ns=int(s), site=label) for s, label in zip(fire_ns, labels, strict=True)
    )
    anal = model.supports[0]
    rest = anal.rest_at(t_s)
    anal_rest = np.column_stack([rest[:, 0], np.full(n, anal.y_mm), rest[:, 1]])
    record = {
        "tissue": model.to_dict(),
        "prostate": prostate.to_dict(),
        "needle_guide": {
            "angle_rad": guide.angle_rad,
            "tilt_gain": guide.tilt_gain,
            "rectal_axis_mm": list(guide.rectal_axis_mm),
        },
        "procedure": params.to_dict(),
        "sim_version": SIM_VERSION,
    }
    record.update(dict(sim_params or {}))
    meta = {
        "format_version": "1",
        "source": "synthetic",
        "patient_id": "synthetic",
        "probe_length_m": f"{model.probe_length_mm / 1000.0:.6f}",
        "sample_rate_hz": f"{params.rate_hz:g}",
        "robot": "simulated free-wrist robot (fulcrum_analysis.sim)",
        "probe": "simulated end-fire transrectal ultrasound probe with needle guide",
        "sim_params": json.dumps(record, sort_keys=True, separators=(",", ":")),
    }
    meta.update(dict(metadata or {}))
    every = slice(None, None, params.truth_every)
    k = np.searchsorted(holds[:, 0], t_s, side="right") - 1
    locked = ((k >= 0) & (t_s <= holds[np.clip(k, 0, None), 1])).astype(np.float64)
    session = Session(
        stamp_ns=stamps,
        wrist_mm=wrist_meas,
        axis=axis_meas,
        tip_mm=tip_meas,
        events=events,
        metadata=meta,
        truth={
            "fulcrum": TruthSeries(stamps[every], eq.fulcrum_mm[every]),
            "anal_rest": TruthSeries(stamps[every], anal_rest[every]),
            "tip": TruthSeries(stamps[every], eq.tip_mm[every]),
            "locked": TruthSeries(stamps[every], locked[every, None]),
        },
    )
    if progress:
        progress(4, total)
    return SimulatedProcedure(session=session, configurations=configs, hold_s=holds)
