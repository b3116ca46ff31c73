r"""The lab apparatus of the paper's §3.2 as a plant: a robot-held probe through two foam supports.

What it models
--------------
The probe (wrist-to-tip length ``L = 250`` mm) goes along +y through two foam blocks clamped
around it by jaws: the *anal* block 150 mm in front of the wrist and the *rectal* block 200 mm in
front of it, 50 mm short of the tip. Each block is a :class:`~fulcrum_analysis.sim.tissue.Support`
of the shared tissue model (:class:`~fulcrum_analysis.sim.tissue.TissueModel`: the free wrist
transmits no moment, so the probe settles where ``sum_j h_j F_j = 0``); this module adds no
physics of its own to the tissue, only the robot and the sensors around it:

- a **servo** that moves the wrist centre W toward the set-point ``W_d`` like a position loop of
  bandwidth ``servo_bandwidth_hz`` (second order, damping ``servo_damping``) whose speed is
  limited to ``rate_limit_mm_s`` (the actuators' saturation), integrated at ``substeps`` per
  control period;
- **encoders**: W and T are recorded at ``rate_hz`` with independent Gaussian noise
  (``wrist_noise_mm``, ``tip_noise_mm`` per coordinate), T computed like the robot does, from
  the joint sensors and the rigid probe's model;
- the **fulcrum measurement** the constant-J baseline starts from
  (:meth:`LabApparatus.measure_fulcrum`).

Calibration (why these numbers)
-------------------------------
The paper's blocks are "intentionally built to exhibit anisotropy with a high stiffness along z
and a low stiffness along x", so both blocks are stiffer along z (anal 0.30 / 1.50 N/mm, rectal
0.056 / 0.88 N/mm along x / z). What the lever model gets wrong follows from the moment balance:
with linear supports the probe pivots, along each axis separately, about the depth

.. math:: h_{eff} = \frac{\sum_j h_j^2 k_j}{\sum_j h_j k_j}

(a stiffness-weighted mean of the support depths), so ``J = 1 - L / h_eff`` per axis. A lever
about the anal block (``h = 150`` mm) predicts ``J = -2/3`` in both; the rectal block pulls the
pivot deeper, and differently along x and z because the blocks' anisotropies differ (the rectal
jaws press relatively harder along z: 0.59 of the anal block's stiffness, against 0.19 along x):
``h_eff`` is 160 mm along x and 172 mm along z, ``J_xx = -0.56`` and ``J_zz = -0.45`` at the
centre of the cross. Both blocks stiffen (``stiffening_mm`` 12 and 10 mm: the stiffness doubles
at about that deflection), so J also changes over the cross (``|J|`` drops by up to 10-15 % at
its ends).

The fulcrum is "measured" as a lab does it, by pointing at the centre of the anal block's entry
(where the probe goes in) with a tracked pointer of ``fulcrum_pointer_error_mm`` standard
deviation per coordinate: the baseline's error is the lever model's, not a fudge added to it. The
resulting ``|1 - J_true / J_lever|`` of 16 % along x and 32 % along z is what the paper's Table 1
shows for its constant J (7.6 mm achieved for 10 mm asked, on average). Even the best fixed
fulcrum (:meth:`LabApparatus.calibrate_fulcrum`: least squares on a pivoting motion of the
apparatus itself) cannot serve both axes: its lever ratio falls between the two pivots, about
11 % off each.
Servo (3 Hz, 30 mm/s) and encoder noise (0.05 mm) are those of a small surgical robot; the
control rate is 100 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.checks import AT_LEAST_ONE, NON_NEGATIVE, POSITIVE, check_option
from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.sim.tissue import Support, TissueModel

__all__ = [
    "PLANT_RANGES",
    "LabApparatus",
    "LabPlant",
    "LabSample",
    "default_tissue",
    "draw_tissue",
]

FloatArray = npt.NDArray[np.float64]


@fill_doc
def default_tissue(probe_length_mm: float = 250.0) -> TissueModel:
    """The two foam blocks of the calibrated apparatus (see the module docstring).

    Parameters
    ----------
    %(probe_length_mm)s

    Returns
    -------
    TissueModel
        Anal block at y = 150 mm, rectal block at y = 200 mm, wrist at y = 0, rest points on the
        y axis.
    """
    anal = Support(
        y_mm=150.0,
        rest_mm=np.zeros(2),
        stiffness_n_per_mm=np.diag([0.30, 1.50]),
        stiffening_mm=12.0,
    )
    rectal = Support(
        y_mm=200.0,
        rest_mm=np.zeros(2),
        stiffness_n_per_mm=np.diag([0.056, 0.88]),
        stiffening_mm=10.0,
    )
    return TissueModel((anal, rectal), probe_length_mm=probe_length_mm)


#: How :func:`draw_tissue` varies the calibrated plant from seed to seed: every diagonal stiffness
#: of each block is multiplied by a log-uniform factor in ``stiffness_factor`` (independently:
#: the anisotropies vary too), and each block's depth moves by a uniform ``depth_mm`` offset.
PLANT_RANGES: dict[str, tuple[float, float]] = {
    "stiffness_factor": (0.7, 1.0 / 0.7),
    "depth_mm": (-10.0, 10.0),
}


@fill_doc
def draw_tissue(rng: np.random.Generator, probe_length_mm: float = 250.0) -> TissueModel:
    """A lab plant drawn around the calibrated one (:func:`default_tissue`, :data:`PLANT_RANGES`).

    Parameters
    ----------
    rng : numpy.random.Generator
        Draws the four stiffness factors and the two depth offsets.
    %(probe_length_mm)s

    Returns
    -------
    TissueModel
        The two blocks with their stiffnesses and depths drawn, the anal block still in front of
        the rectal one.
    """
    base = default_tissue(probe_length_mm)
    lo, hi = PLANT_RANGES["stiffness_factor"]
    d_lo, d_hi = PLANT_RANGES["depth_mm"]
    supports = []
    for sup in base.supports:
        factor = np.exp(rng.uniform(np.log(lo), np.log(hi), 2))
        supports.append(
            Support(
                y_mm=float(sup.y_mm + rng.uniform(d_lo, d_hi)),
                rest_mm=np.zeros(2),
                stiffness_n_per_mm=np.diag(np.diag(sup.stiffness_n_per_mm) * factor),
                stiffening_mm=sup.stiffening_mm,
            )
        )
    return TissueModel(tuple(supports), probe_length_mm=probe_length_mm)


@dataclass(frozen=True, eq=False)
class LabApparatus:
    """The robot, its sensors and the foam blocks (every number of the lab set-up).

    Parameters
    ----------
    tissue : TissueModel
        The probe and its supports (:func:`default_tissue`).
    wrist0_mm : (3,) float
        Wrist centre where the experiment starts, mm.
    rate_hz : float
        Control and recording rate, Hz.
    servo_bandwidth_hz : float
        Natural frequency of the wrist position loop, Hz.
    servo_damping : float
        Its damping ratio.
    rate_limit_mm_s : float
        Largest wrist speed, mm/s.
    substeps : int
        Integration steps of the servo per control period.
    wrist_noise_mm, tip_noise_mm : float
        Encoder noise per coordinate (standard deviation), mm.
    fulcrum_pointer_error_mm : float
        Standard deviation per coordinate of the fulcrum measurement, mm.
    """

    tissue: TissueModel = field(default_factory=default_tissue)
    wrist0_mm: FloatArray = field(default_factory=lambda: np.zeros(3))
    rate_hz: float = 100.0
    servo_bandwidth_hz: float = 3.0
    servo_damping: float = 0.9
    rate_limit_mm_s: float = 30.0
    substeps: int = 10
    wrist_noise_mm: float = 0.05
    tip_noise_mm: float = 0.05
    fulcrum_pointer_error_mm: float = 1.0

    def __post_init__(self) -> None:
        w0 = np.array(self.wrist0_mm, dtype=np.float64)
        if w0.shape != (3,) or not np.isfinite(w0).all():
            raise SimulationError(
                f"LabApparatus.wrist0_mm: expected 3 finite numbers (mm), got {w0.tolist()}"
            )
        w0.setflags(write=False)
        object.__setattr__(self, "wrist0_mm", w0)
        for names, allowed in (
            (("rate_hz", "servo_bandwidth_hz", "servo_damping", "rate_limit_mm_s"), POSITIVE),
            (("wrist_noise_mm", "tip_noise_mm", "fulcrum_pointer_error_mm"), NON_NEGATIVE),
            (("substeps",), AT_LEAST_ONE),
        ):
            for name in names:
                value = getattr(self, name)
                check_option(f"LabApparatus.{name}", value, allowed, error=SimulationError)
        if self.servo_bandwidth_hz * 2 * np.pi / (self.rate_hz * self.substeps) > 0.2:
            raise SimulationError(
                "LabApparatus.substeps: the servo integration step is too coarse for "
                f"{self.servo_bandwidth_hz} Hz at {self.rate_hz} Hz; raise substeps"
            )
        self.tissue.equilibrium(w0)  # raises if the wrist is beyond a support

    @property
    def period_s(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz

    @property
    def probe_length_mm(self) -> float:
        """Wrist-to-tip length L, mm."""
        return float(self.tissue.probe_length_mm)

    def insertion_point_mm(self) -> FloatArray:
        """(3,) centre of the anal block's entry (its rest point, in its plane), mm."""
        s0 = self.tissue.supports[0]
        r = s0.rest_at(np.zeros(1))[0]
        return np.array([r[0], s0.y_mm, r[1]])

    def measure_fulcrum(self, rng: np.random.Generator) -> FloatArray:
        """The fulcrum a lab would give the lever model: the insertion point, as pointed at.

        Parameters
        ----------
        rng
            Draws the pointer's error.

        Returns
        -------
        (3,) float
            Measured fulcrum, mm.
        """
        return self.insertion_point_mm() + rng.normal(0.0, self.fulcrum_pointer_error_mm, 3)

    def calibrate_fulcrum(
        self,
        rng: np.random.Generator,
        *,
        radius_mm: float = 15.0,
        n_samples: int = 400,
    ) -> FloatArray:
        """The least-squares fulcrum of a pivoting calibration motion of the apparatus.

        The wrist sweeps two turns of a circle of ``radius_mm`` across the probe (x-z plane); the
        probe axes, as the encoders measure them (unit vector from the noisy W to the noisy T),
        go to :func:`~fulcrum_analysis.core.fulcrum.fit_fulcrum`. This is the best a fixed
        fulcrum can do on this plant, which is still not good enough for both axes.

        Parameters
        ----------
        rng
            Draws the encoder noise of the calibration.
        radius_mm : float
            Radius of the wrist's circle, mm.
        n_samples : int
            Samples of the sweep.

        Returns
        -------
        (3,) float
            Fitted fulcrum, mm.
        """
        from fulcrum_analysis.core.fulcrum import fit_fulcrum

        phase = np.linspace(0.0, 4.0 * np.pi, n_samples)
        wrist = self.wrist0_mm + radius_mm * np.column_stack(
            [np.cos(phase), np.zeros_like(phase), np.sin(phase)]
        )
        tip = self.tissue.tip(wrist)
        w_m = wrist + rng.normal(0.0, self.wrist_noise_mm, wrist.shape)
        t_m = tip + rng.normal(0.0, self.tip_noise_mm, tip.shape)
        return np.asarray(fit_fulcrum(w_m, t_m - w_m).fulcrum_mm, dtype=np.float64)

    def parameters(self) -> dict[str, object]:
        """Plain JSON-able parameters (for a session's metadata)."""
        return {
            "tissue": self.tissue.to_dict(),
            "wrist0_mm": self.wrist0_mm.tolist(),
            "rate_hz": self.rate_hz,
            "servo_bandwidth_hz": self.servo_bandwidth_hz,
            "servo_damping": self.servo_damping,
            "rate_limit_mm_s": self.rate_limit_mm_s,
            "substeps": self.substeps,
            "wrist_noise_mm": self.wrist_noise_mm,
            "tip_noise_mm": self.tip_noise_mm,
            "fulcrum_pointer_error_mm": self.fulcrum_pointer_error_mm,
        }


@dataclass(frozen=True, eq=False)
class LabSample:
    """One control period's state of the plant's copies (see :class:`LabPlant`).

    Attributes
    ----------
    t_s : float
        Time, s.
    wrist_mm, tip_mm : (m, 3) float
        True wrist centre and tip of each copy, mm.
    axis : (m, 3) float
        True unit probe axis.
    fulcrum_mm : (m, 3) float
        True instantaneous fulcrum (axis point in the anal block's plane), mm.
    wrist_measured_mm, tip_measured_mm : (m, 3) float
        What the encoders report, mm.
    """

    t_s: float
    wrist_mm: FloatArray
    tip_mm: FloatArray
    axis: FloatArray
    fulcrum_mm: FloatArray
    wrist_measured_mm: FloatArray
    tip_measured_mm: FloatArray


class LabPlant:
    """The apparatus running: call :meth:`sense`, then :meth:`step` with the set-point, per period.

    ``copies`` identical apparatus run in lockstep, one per controller, sharing one encoder-noise
    realisation (a paired comparison of the controllers); the tissue's equilibrium is solved for
    all copies at once, which is what makes a five-estimator study cost little more than one.

    Parameters
    ----------
    apparatus
        The set-up.
    wrist_noise_mm, tip_noise_mm : (n, 3) float
        Pre-drawn encoder noise for the n periods of the experiment, mm.
    copies : int
        Number of apparatus copies ``m``.
    """

    def __init__(
        self,
        apparatus: LabApparatus,
        wrist_noise_mm: npt.ArrayLike,
        tip_noise_mm: npt.ArrayLike,
        *,
        copies: int = 1,
    ) -> None:
        self.apparatus = apparatus
        self._noise_w = np.asarray(wrist_noise_mm, dtype=np.float64)
        self._noise_t = np.asarray(tip_noise_mm, dtype=np.float64)
        if self._noise_w.ndim != 2 or self._noise_w.shape[1] != 3:
            raise SimulationError(
                f"LabPlant.wrist_noise_mm: expected shape (n, 3), got {self._noise_w.shape}"
            )
        if self._noise_t.shape != self._noise_w.shape:
            raise SimulationError(
                f"LabPlant.tip_noise_mm: expected shape {self._noise_w.shape}, "
                f"got {self._noise_t.shape}"
            )
        check_option("LabPlant.copies", copies, AT_LEAST_ONE, error=SimulationError)
        self.copies = int(copies)
        self.wrist_mm = np.repeat(apparatus.wrist0_mm[None, :], self.copies, axis=0)
        self.velocity_mm_s = np.zeros((self.copies, 3))
        self.k = 0

    @property
    def n_periods(self) -> int:
        """How many periods of noise were drawn (the experiment's length)."""
        return int(self._noise_w.shape[0])

    def _servo(self, setpoint: FloatArray) -> None:
        app = self.apparatus
        omega = 2.0 * np.pi * app.servo_bandwidth_hz
        dt = app.period_s / app.substeps
        w, v = self.wrist_mm, self.velocity_mm_s
        for _ in range(app.substeps):
            acc = omega**2 * (setpoint - w) - 2.0 * app.servo_damping * omega * v
            v = v + acc * dt
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
            v = v * np.minimum(1.0, app.rate_limit_mm_s / np.maximum(speed, 1e-300))
            w = w + v * dt
        self.wrist_mm, self.velocity_mm_s = w, v

    def sense(self) -> LabSample:
        """The plant's state now, and what the encoders report (no motion)."""
        if self.k >= self.n_periods:
            raise SimulationError(
                f"LabPlant: the experiment was drawn for {self.n_periods} periods; "
                "draw more noise for a longer one"
            )
        t = self.k * self.apparatus.period_s
        eq = self.apparatus.tissue.equilibrium(self.wrist_mm, t)
        return LabSample(
            t_s=t,
            wrist_mm=self.wrist_mm.copy(),
            tip_mm=eq.tip_mm,
            axis=eq.axis,
            fulcrum_mm=eq.fulcrum_mm,
            wrist_measured_mm=self.wrist_mm + self._noise_w[self.k],
            tip_measured_mm=eq.tip_mm + self._noise_t[self.k],
        )

    def step(self, wrist_setpoint_mm: npt.ArrayLike) -> None:
        """Move each copy's wrist toward its set-point ((m, 3) or (3,) mm) for one period."""
        sp = np.asarray(wrist_setpoint_mm, dtype=np.float64)
        if sp.shape not in ((3,), (self.copies, 3)) or not np.isfinite(sp).all():
            raise SimulationError(
                f"LabPlant.step: the wrist set-point must be finite, of shape (3,) or "
                f"({self.copies}, 3) mm, got {sp.tolist()}"
            )
        self._servo(np.broadcast_to(sp, (self.copies, 3)))
        self.k += 1
