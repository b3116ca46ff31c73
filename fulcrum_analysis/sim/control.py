r"""The closed-loop control study of the paper's §3 (Table 1, Fig. 11-13) on the lab plant.

The control law
---------------
The operator asks for a tip position; the robot's trajectory generator turns each 10 mm step
into a smooth desired tip trajectory ``T_d(t)`` (minimum jerk over ``ramp_s``). The controller
must say where the wrist goes. It inverts the velocity form of the local model (Eq. 2,
``v_T = J v_W``) with the current estimate ``J_k``: every control period it resolves the
desired tip increment into a wrist increment and sends the robot the set-point

.. math:: W_d(k) = W_d(k-1) + \hat J_k^{-1}\,\big(T_d(k) - T_d(k-1)\big)

(``law="rate"``, the default). Meanwhile the measured ``(W, T)`` stream feeds the estimator,
which updates ``J_k`` only while the motion excites it (the directional dead-zone of
:mod:`fulcrum_analysis.core.jacobian`: a step along x teaches J's x column only). With a
constant ``J`` this is exactly the lever model's set-point; with an updated one, each increment
uses what has been learnt so far, so the first step along an axis still carries part of the
initial model's error and the later ones much less.

Why this is the paper's Fig. 9: the loop maps the desired tip motion to the wrist set-point
``W_d`` through the model (``W`` is what the robot's three actuated joints position), and closes
a second loop only through the on-line identification of ``J`` from the measured wrist and tip
(Eq. 2-3). No loop is closed on the tip position error itself: if it were (an integrator on
``T_d - T``), any ``J`` of the right sign would reach the target and Table 1 would show no
difference between a constant and an updated ``J``. The tip error at steady state is therefore a
direct measure of how well the model maps wrist to tip, which is what Table 1 compares.

``law="step"`` is a variant that re-resolves the whole step with the latest estimate,
``W_d(k) = W_d^{(i-1)} + J_k^{-1} (T_d(k) - T_d^{(i-1)})`` (``i`` the step in progress): the
learning then also corrects the part of the step already made, and the updated estimators'
errors drop further (about 0.2-0.4 mm with the default apparatus).

A guard keeps the inverse finite: an estimate whose transverse block has a determinant below
``min_det`` in magnitude, or whose diagonal changed sign from the initial lever model, is not used
(the last usable one is kept).

The cross experiment
--------------------
From the initial tip position, eight steps of 10 mm: along x ``+x, -x, -x, +x`` and then the same
along z (back to the start after each group of four). Each step lasts ``step_s`` seconds; its
error is ``| 10 mm - |T_end - T_start| |`` with ``T_end``, ``T_start`` the measured tip averaged
over the last ``settle_window_s`` of the step and of the step before (or of the initial hold):
the norm of the achieved displacement, as in the paper's Table 1 ("displacement norm for each
cross side"). Every run of one study sees the same apparatus, the same measured fulcrum and the
same encoder-noise realisation, so the estimators are compared on equal terms.

The estimators (:data:`ESTIMATORS`): ``constant``, the paper's baseline, the lever model about the
measured fulcrum (the insertion point, pointed at); ``eq3``, Eq. 3 (window 20, lambda 0.05);
``rls`` (directional forgetting 0.97), ``kalman`` (random walk), ``broyden`` (damping 0.05), all
starting from the baseline's J; and ``constant_fit``, a second baseline, the lever about the
least-squares fulcrum of a calibration sweep, the best a fixed fulcrum can do on this plant.

What limits the learning estimators (seed 0: RLS 0.26 mm, Kalman 0.35, Broyden 0.54, Eq. 3
0.66, against 2.47 for the constant J and 1.13 for the fitted one): the first step along each
axis is made while J is being learnt, and RLS and the Kalman filter, whose gain is large while
their covariance is (the prior), learn it within a few displacement pairs, where Eq. 3 and
Broyden approach it with a fixed gain; and the supports stiffen, so the J learnt at the end of a
step (the cross's edge, smaller ``|J|``) is used to come back to the centre (larger ``|J|``),
which overshoots by a few per cent.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._text import summary_html, summary_repr
from fulcrum_analysis.core.jacobian import (
    STUDY_VARIANTS,
    JacobianEstimator,
    Structure,
    check_estimator_names,
    lever_jacobian,
    structured,
    study_estimators,
)
from fulcrum_analysis.core.jacobian import make_estimator as make_jacobian_estimator
from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.session import Session, TruthSeries
from fulcrum_analysis.sim.lab import LabApparatus, LabPlant, draw_tissue
from fulcrum_analysis.sim.procedure import minimum_jerk

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "CROSS_STEPS",
    "ESTIMATORS",
    "ControlRun",
    "ControlSeeds",
    "ControlStudy",
    "CrossStep",
    "JacobianController",
    "make_estimator",
    "run_control_seeds",
    "run_control_study",
    "run_cross",
    "run_crosses",
]

FloatArray = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]
ControlLaw = Literal["rate", "step"]

#: The estimators of the study, in the order of Table 1's columns (the registry's,
#: :func:`fulcrum_analysis.core.jacobian.study_estimators`).
ESTIMATORS: tuple[str, ...] = study_estimators()


#: The cross: (axis index, sign) of the 8 steps, x then z.
CROSS_STEPS: tuple[tuple[int, int], ...] = (
    (0, +1), (0, -1), (0, -1), (0, +1),
    (2, +1), (2, -1), (2, -1), (2, +1),
)  # fmt: skip

_AXIS_NAMES = {0: "x", 1: "y", 2: "z"}
_STAMP0_NS = 1_700_000_000_000_000_000  # an arbitrary epoch for the lab sessions' stamps


def make_estimator(
    name: str, initial: npt.ArrayLike, *, structure: Structure = "diagonal"
) -> JacobianEstimator:
    """:func:`fulcrum_analysis.core.jacobian.make_estimator`, named for the study, which also
    has ``"constant_fit"``: a constant J too, started from the lever about the fitted fulcrum
    (the caller passes it as ``initial``)."""
    check_estimator_names("estimator", (name,), ESTIMATORS)
    variant = STUDY_VARIANTS.get(name)
    est = make_jacobian_estimator(
        name if variant is None else variant.base, initial, structure=structure
    )
    est.name = name
    return est


def _starts_fitted(name: str) -> bool:
    """Whether the estimator ``name`` starts from the lever about the fitted fulcrum."""
    variant = STUDY_VARIANTS.get(name)
    return variant is not None and variant.start == "fitted"


class JacobianController:
    """The set-point law of the module docstring (``W_d = W_from + J^-1 dT_d``), with its guard.

    Parameters
    ----------
    initial : (3, 3) float
        The J the controller starts with (also the sign reference of the guard).
    min_det : float
        Smallest usable ``|det|`` of the transverse block of J.
    """

    def __init__(self, initial: npt.ArrayLike, *, min_det: float = 0.02) -> None:
        self._initial = np.asarray(initial, dtype=np.float64)
        self.min_det = float(min_det)
        self._usable = self._initial.copy()
        self.rejected = 0

    def usable(self, jacobian: FloatArray) -> FloatArray:
        """``jacobian`` if it passes the guard, else the last one that did."""
        block = jacobian[np.ix_([0, 2], [0, 2])]
        same_sign = np.all(np.sign(np.diag(block)) == np.sign(np.diag(self._initial)[[0, 2]]))
        if abs(float(np.linalg.det(block))) >= self.min_det and bool(same_sign):
            self._usable = jacobian.copy()
        else:
            self.rejected += 1
        return self._usable

    def increment(
        self, jacobian: FloatArray, wrist_from_mm: FloatArray, tip_displacement_mm: FloatArray
    ) -> FloatArray:
        """(3,) wrist set-point ``W_from + J^-1 dT_d``, mm.

        Parameters
        ----------
        jacobian : (3, 3) float
            The current estimate (replaced by the last usable one if it fails the guard).
        wrist_from_mm : (3,) float
            The set-point the displacement starts from, mm.
        tip_displacement_mm : (3,) float
            Desired tip displacement, mm.
        """
        jac = self.usable(jacobian)
        return np.asarray(
            wrist_from_mm + np.linalg.solve(jac, tip_displacement_mm), dtype=np.float64
        )


@dataclass(frozen=True)
class CrossStep:
    """One side of the cross.

    Attributes
    ----------
    index : int
        0-7.
    axis : str
        ``"x"`` or ``"z"``.
    sign : int
        +1 or -1.
    desired_mm : float
        Asked displacement, mm (10).
    achieved_mm : (3,) float
        Measured tip displacement between the two steady states, mm.
    displacement_mm : float
        Its norm, mm (Table 1's entries).
    error_mm : float
        ``|desired - displacement|``, mm.
    """

    index: int
    axis: str
    sign: int
    desired_mm: float
    achieved_mm: tuple[float, float, float]
    displacement_mm: float
    error_mm: float

    @property
    def label(self) -> str:
        """E.g. ``"+x"``."""
        return f"{'+' if self.sign > 0 else '-'}{self.axis}"

    @property
    def error_pct(self) -> float:
        """Error in per cent of the asked displacement."""
        return 100.0 * self.error_mm / self.desired_mm


@dataclass(frozen=True, eq=False)
class ControlRun:
    """One cross experiment with one estimator.

    Attributes
    ----------
    estimator : str
        Its name (:data:`ESTIMATORS`).
    t_s : (n,) float
        Time of each control period, s.
    wrist_mm, tip_mm : (n, 3) float
        Measured wrist and tip, mm.
    wrist_true_mm, tip_true_mm : (n, 3) float
        True wrist and tip, mm.
    axis : (n, 3) float
        True unit probe axis.
    fulcrum_true_mm : (n, 3) float
        True instantaneous fulcrum, mm.
    wrist_setpoint_mm : (n, 3) float
        Set-point sent after each period, mm.
    tip_desired_mm : (n, 3) float
        Desired tip position at each period, mm.
    jacobian : (n, 3, 3) float
        The estimate after each period.
    jacobian_true : (n, 3, 3) float
        The plant's true local map at each period.
    step_start : (8,) int
        Period at which each step is commanded.
    steps : tuple of CrossStep
        The eight sides of the cross.
    session : Session
        The run as a lab session (measured streams, truth, metadata) for ``write_session``.
    """

    estimator: str
    t_s: FloatArray
    wrist_mm: FloatArray
    tip_mm: FloatArray
    wrist_true_mm: FloatArray
    tip_true_mm: FloatArray
    axis: FloatArray
    fulcrum_true_mm: FloatArray
    wrist_setpoint_mm: FloatArray
    tip_desired_mm: FloatArray
    jacobian: FloatArray
    jacobian_true: FloatArray
    step_start: npt.NDArray[np.intp]
    steps: tuple[CrossStep, ...]
    session: Session

    @property
    def mean_error_mm(self) -> float:
        """Mean step error, mm."""
        return float(np.mean([s.error_mm for s in self.steps]))

    @property
    def mean_error_pct(self) -> float:
        """Mean step error, per cent of 10 mm."""
        return float(np.mean([s.error_pct for s in self.steps]))

    def _summary_rows(self) -> list[tuple[str, object]]:
        return [
            ("estimator", self.estimator),
            ("periods", len(self.t_s)),
            ("steps", len(self.steps)),
            ("mean_error_mm", f"{self.mean_error_mm:.2f}"),
        ]

    def __repr__(self) -> str:
        """One line (the arrays are thousands of numbers)."""
        return summary_repr("ControlRun", self._summary_rows())

    def _repr_html_(self) -> str:
        return summary_html("ControlRun", self._summary_rows())


@dataclass(frozen=True, eq=False)
class ControlStudy:
    """Table 1: the cross run once per estimator.

    Attributes
    ----------
    runs : tuple of ControlRun
        One per estimator, in the order asked.
    seed : int
        The seed of the study (measured fulcrum and encoder noise).
    structure : {"diagonal", "full"}
        The estimators' structure.
    measured_fulcrum_mm : (3,) float
        The fulcrum the lever model (and every estimator's start) uses, mm: the insertion point
        as pointed at (:meth:`~fulcrum_analysis.sim.lab.LabApparatus.measure_fulcrum`).
    fitted_fulcrum_mm : (3,) float
        The least-squares fulcrum of a calibration sweep (the ``constant_fit`` baseline), mm.
    initial_jacobian : (3, 3) float
        The lever model's J about it, at the initial wrist position.
    apparatus : LabApparatus
        The set-up.
    """

    runs: tuple[ControlRun, ...]
    seed: int
    structure: Structure
    measured_fulcrum_mm: FloatArray
    fitted_fulcrum_mm: FloatArray
    initial_jacobian: FloatArray
    apparatus: LabApparatus = field(repr=False)

    def run(self, estimator: str) -> ControlRun:
        """The run of ``estimator``."""
        for r in self.runs:
            if r.estimator == estimator:
                return r
        raise KeyError(estimator)

    @property
    def estimators(self) -> tuple[str, ...]:
        """Names of the runs, in order."""
        return tuple(r.estimator for r in self.runs)

    def __repr__(self) -> str:
        """One line: Table 1's mean step error per estimator, not the runs' arrays."""
        errors = " / ".join(f"{r.estimator} {r.mean_error_mm:.2f}" for r in self.runs)
        rows = [("seed", self.seed), ("structure", self.structure), ("mean_error_mm", errors)]
        return summary_repr("ControlStudy", rows)

    def _repr_html_(self) -> str:
        """A small table: the seed, the structure, each estimator's mean step error (mm)."""
        rows: list[tuple[str, object]] = [("seed", self.seed), ("structure", self.structure)]
        rows += [(f"{r.estimator}_mean_error_mm", f"{r.mean_error_mm:.2f}") for r in self.runs]
        return summary_html("ControlStudy", rows)

    def mean_error_mm(self) -> dict[str, float]:
        """Mean step error per estimator, mm."""
        return {r.estimator: r.mean_error_mm for r in self.runs}

    def table(self) -> pd.DataFrame:
        """Table 1 as a DataFrame.

        One row per step (``step`` 1-8, ``direction`` like ``+x``) and a last row ``mean``; for
        each estimator the columns ``<name>_displacement_mm`` (the norm of the achieved tip
        displacement), ``<name>_displacement_norm_error_mm`` (``|10 mm - that norm|``: how far
        the step's length is from 10 mm, not a tip-position error: a step of the right length
        in the wrong direction has none) and ``<name>_displacement_norm_error_pct`` (of 10 mm).
        """
        import pandas as pd

        rows: list[dict[str, Any]] = []
        for i in range(len(CROSS_STEPS)):
            row: dict[str, Any] = {"step": i + 1, "direction": self.runs[0].steps[i].label}
            for r in self.runs:
                s = r.steps[i]
                row[f"{r.estimator}_displacement_mm"] = s.displacement_mm
                row[f"{r.estimator}_displacement_norm_error_mm"] = s.error_mm
                row[f"{r.estimator}_displacement_norm_error_pct"] = s.error_pct
            rows.append(row)
        mean: dict[str, Any] = {"step": "mean", "direction": ""}
        for r in self.runs:
            mean[f"{r.estimator}_displacement_mm"] = float(
                np.mean([s.displacement_mm for s in r.steps])
            )
            mean[f"{r.estimator}_displacement_norm_error_mm"] = r.mean_error_mm
            mean[f"{r.estimator}_displacement_norm_error_pct"] = r.mean_error_pct
        rows.append(mean)
        return pd.DataFrame(rows)


def _timeline(
    apparatus: LabApparatus, hold_s: float, step_s: float
) -> tuple[int, npt.NDArray[np.intp]]:
    per = round(step_s * apparatus.rate_hz)
    first = round(hold_s * apparatus.rate_hz)
    starts = first + per * np.arange(len(CROSS_STEPS))
    return int(starts[-1] + per), starts.astype(np.intp)


def run_cross(
    apparatus: LabApparatus,
    estimator: JacobianEstimator,
    *,
    wrist_noise_mm: npt.ArrayLike,
    tip_noise_mm: npt.ArrayLike,
    step_mm: float = 10.0,
    hold_s: float = 2.0,
    step_s: float = 4.0,
    settle_window_s: float = 0.5,
    ramp_s: float = 1.5,
    law: ControlLaw = "rate",
    metadata: Mapping[str, str] | None = None,
) -> ControlRun:
    """Run the cross experiment once with ``estimator`` in the loop.

    Parameters
    ----------
    apparatus
        The set-up.
    estimator
        Already initialised (its initial J is also the controller's sign reference); it is reset
        first.
    wrist_noise_mm, tip_noise_mm : (n, 3) float
        Encoder noise for every period, mm; ``n`` must be the experiment's length,
        ``round((hold_s + 8 step_s) rate_hz)``.
    step_mm : float
        Size of every step, mm.
    hold_s : float
        Initial hold, s (the initial tip position is averaged over its last ``settle_window_s``).
    step_s : float
        Duration of each step, s.
    settle_window_s : float
        Steady state = mean over the last this-many seconds of a step, s.
    ramp_s : float
        Duration of the minimum-jerk desired tip trajectory of each step, s.
    law : {"rate", "step"}
        The set-point law (module docstring).
    metadata : mapping of str to str, optional
        Added to the session's metadata.

    Returns
    -------
    ControlRun
    """
    return run_crosses(
        apparatus,
        [estimator],
        wrist_noise_mm=wrist_noise_mm,
        tip_noise_mm=tip_noise_mm,
        step_mm=step_mm,
        hold_s=hold_s,
        step_s=step_s,
        settle_window_s=settle_window_s,
        ramp_s=ramp_s,
        law=law,
        metadata=metadata,
    )[0]


def run_crosses(
    apparatus: LabApparatus,
    estimators: Sequence[JacobianEstimator],
    *,
    wrist_noise_mm: npt.ArrayLike,
    tip_noise_mm: npt.ArrayLike,
    step_mm: float = 10.0,
    hold_s: float = 2.0,
    step_s: float = 4.0,
    settle_window_s: float = 0.5,
    ramp_s: float = 1.5,
    law: ControlLaw = "rate",
    metadata: Mapping[str, str] | None = None,
    progress: Progress | None = None,
) -> tuple[ControlRun, ...]:
    """:func:`run_cross` for several estimators at once, each on its own copy of the apparatus.

    The copies run in lockstep on one noise realisation (:class:`~fulcrum_analysis.sim.lab.
    LabPlant`); the result is the same as separate :func:`run_cross` calls, only faster.
    Parameters as :func:`run_cross`, plus ``progress``, called as ``progress(done, total)``
    every 100 control periods and at the end. Returns one :class:`ControlRun` per estimator, in
    order.
    """
    if law not in ("rate", "step"):
        raise SimulationError(f"law: expected 'rate' or 'step', got {law!r}")
    if not estimators:
        raise SimulationError("estimators: expected at least one estimator, got none")
    n, starts = _timeline(apparatus, hold_s, step_s)
    window = round(settle_window_s * apparatus.rate_hz)
    if not 1 <= window <= round(step_s * apparatus.rate_hz) // 2:
        raise SimulationError(
            f"settle_window_s: expected between one period and half a step ({step_s / 2} s), "
            f"got {settle_window_s}"
        )
    m = len(estimators)
    plant = LabPlant(apparatus, wrist_noise_mm, tip_noise_mm, copies=m)
    if plant.n_periods != n:
        raise SimulationError(
            f"run_cross: the noise covers {plant.n_periods} periods, the experiment {n}"
        )
    controllers = []
    for est in estimators:
        est.reset()
        controllers.append(JacobianController(est.estimate))
    rec: dict[str, FloatArray] = {
        k: np.empty((m, n, 3)) for k in ("w", "t", "wt", "tt", "u", "f", "wd", "td")
    }
    jac = np.empty((m, n, 3, 3))
    step_of = np.searchsorted(starts, np.arange(n), side="right") - 1  # -1 during the hold
    ramp = max(round(ramp_s * apparatus.rate_hz), 1)
    # the fraction of the current step's displacement aimed at, on a minimum-jerk ramp
    into_step = np.arange(n) - starts[np.maximum(step_of, 0)] + 1
    ramped = minimum_jerk(into_step / ramp, (0.0, 1.0), ((0.0,), (1.0,)))[:, 0]
    w_d = np.repeat(apparatus.wrist0_mm[None, :], m, axis=0)
    w_ref = w_d.copy()
    t_ref = np.zeros((m, 3))
    t_des = np.zeros((m, 3))
    t_step = np.zeros(3)  # the current step's displacement vector, mm
    for k in range(n):
        s = plant.sense()
        i = int(step_of[k])
        if k == starts[0]:
            # the initial tip position, as recorded by the robot during the hold
            t0 = rec["t"][:, k - window : k].mean(axis=1)
            t_ref, t_des = t0.copy(), t0.copy()
        if i >= 0 and k == starts[i]:
            w_ref, t_ref = w_d.copy(), t_des.copy()
            ax, sign = CROSS_STEPS[i]
            t_step = np.zeros(3)
            t_step[ax] = sign * step_mm
        t_des_prev = t_des
        if i >= 0:
            t_des = t_ref + ramped[k] * t_step
        for j, (est, ctl) in enumerate(zip(estimators, controllers, strict=True)):
            est.update(s.wrist_measured_mm[j], s.tip_measured_mm[j])
            jac[j, k] = est.estimate
            if i < 0:
                continue
            if law == "rate":
                w_d[j] = ctl.increment(jac[j, k], w_d[j], t_des[j] - t_des_prev[j])
            else:
                w_d[j] = ctl.increment(jac[j, k], w_ref[j], t_des[j] - t_ref[j])
        rec["w"][:, k], rec["t"][:, k] = s.wrist_measured_mm, s.tip_measured_mm
        rec["wt"][:, k], rec["tt"][:, k] = s.wrist_mm, s.tip_mm
        rec["u"][:, k], rec["f"][:, k] = s.axis, s.fulcrum_mm
        rec["wd"][:, k] = w_d
        rec["td"][:, k] = t_des if i >= 0 else np.nan
        plant.step(w_d)
        if progress is not None and ((k + 1) % 100 == 0 or k + 1 == n):
            progress(k + 1, n)
    t_s = np.arange(n, dtype=np.float64) * apparatus.period_s
    ends = np.append(starts[1:], n)
    runs = []
    for j, est in enumerate(estimators):
        one = {key: val[j] for key, val in rec.items()}
        jac_true = np.asarray(apparatus.tissue.jacobian(one["wt"], t_s), dtype=np.float64)
        steady = [one["t"][starts[0] - window : starts[0]].mean(axis=0)]
        steady += [one["t"][e - window : e].mean(axis=0) for e in ends]
        steps = []
        for i, (ax, sign) in enumerate(CROSS_STEPS):
            d = steady[i + 1] - steady[i]
            norm = float(np.linalg.norm(d))
            steps.append(
                CrossStep(
                    index=i,
                    axis=_AXIS_NAMES[ax],
                    sign=sign,
                    desired_mm=float(step_mm),
                    achieved_mm=(float(d[0]), float(d[1]), float(d[2])),
                    displacement_mm=norm,
                    error_mm=abs(float(step_mm) - norm),
                )
            )
        runs.append(
            ControlRun(
                estimator=est.name,
                t_s=t_s,
                wrist_mm=one["w"],
                tip_mm=one["t"],
                wrist_true_mm=one["wt"],
                tip_true_mm=one["tt"],
                axis=one["u"],
                fulcrum_true_mm=one["f"],
                wrist_setpoint_mm=one["wd"],
                tip_desired_mm=one["td"],
                jacobian=jac[j],
                jacobian_true=jac_true,
                step_start=starts,
                steps=tuple(steps),
                session=_session(apparatus, est, t_s, one, jac_true, metadata or {}),
            )
        )
    return tuple(runs)


def _session(
    apparatus: LabApparatus,
    estimator: JacobianEstimator,
    t_s: FloatArray,
    rec: Mapping[str, FloatArray],
    jac_true: FloatArray,
    extra: Mapping[str, str],
) -> Session:
    stamps = _STAMP0_NS + np.round(t_s * 1e9).astype(np.int64)
    rel = rec["t"] - rec["w"]
    axis = rel / np.linalg.norm(rel, axis=1, keepdims=True)
    meta = {
        "format_version": "1",
        "patient_id": f"lab-cross-{estimator.name}",
        "source": "lab",
        "probe_length_m": f"{apparatus.probe_length_mm / 1000.0:.6g}",
        "sample_rate_hz": f"{apparatus.rate_hz:g}",
        "experiment": "cross (paper §3.2, Table 1)",
        "estimator": estimator.name,
        "estimator_structure": estimator.structure,
        "apparatus": json.dumps(apparatus.parameters(), sort_keys=True),
        **dict(extra),
    }
    truth = {
        "tip": TruthSeries(stamps, rec["tt"]),
        "wrist": TruthSeries(stamps, rec["wt"]),
        "fulcrum": TruthSeries(stamps, rec["f"]),
        "wrist_setpoint": TruthSeries(stamps, rec["wd"]),
        # the plant's local map, row-major (J_xx, J_xy, ..., J_zz)
        "jacobian": TruthSeries(stamps, jac_true.reshape(-1, 9)),
    }
    return Session(
        stamp_ns=stamps,
        wrist_mm=rec["w"],
        axis=axis,
        tip_mm=rec["t"],
        metadata=meta,
        truth=truth,
    )


def run_control_study(
    seed: int = 0,
    estimators: Sequence[str] = ESTIMATORS,
    *,
    structure: Structure = "diagonal",
    apparatus: LabApparatus | None = None,
    step_s: float = 4.0,
    hold_s: float = 2.0,
    ramp_s: float = 1.5,
    law: ControlLaw = "rate",
    progress: Progress | None = None,
) -> ControlStudy:
    """Table 1: the cross experiment once per estimator, on one apparatus and one noise draw.

    Parameters
    ----------
    seed
        Seeds the fulcrum measurement and the encoder noise (same seed, same study).
    estimators
        Names from :data:`ESTIMATORS`, in the order of the table's columns.
    structure
        ``"diagonal"`` (the lab set-up, as in the paper) or ``"full"``.
    apparatus
        The set-up; default :class:`~fulcrum_analysis.sim.lab.LabApparatus` ().
    step_s, hold_s
        Duration of each step and of the initial hold, s.
    ramp_s : float
        Duration of each step's desired tip trajectory, s.
    law : {"rate", "step"}
        The set-point law (module docstring).
    progress
        Called as ``progress(done, total)`` in control periods (the runs go in lockstep).

    Returns
    -------
    ControlStudy
    """
    names = check_estimator_names("estimators", estimators, ESTIMATORS)
    app = apparatus if apparatus is not None else LabApparatus()
    rng = np.random.default_rng(seed)
    fulcrum = app.measure_fulcrum(rng)
    n, _ = _timeline(app, hold_s, step_s)
    noise_w = rng.normal(0.0, app.wrist_noise_mm, (n, 3))
    noise_t = rng.normal(0.0, app.tip_noise_mm, (n, 3))
    fitted = app.calibrate_fulcrum(rng)
    initial = structured(lever_jacobian(fulcrum, app.wrist0_mm, app.probe_length_mm), structure)
    initial_fit = structured(lever_jacobian(fitted, app.wrist0_mm, app.probe_length_mm), structure)
    meta = {
        "seed": str(seed),
        "measured_fulcrum_mm": json.dumps([round(float(v), 6) for v in fulcrum]),
        "fitted_fulcrum_mm": json.dumps([round(float(v), 6) for v in fitted]),
    }
    runs = run_crosses(
        app,
        [
            make_estimator(
                name, initial_fit if _starts_fitted(name) else initial, structure=structure
            )
            for name in names
        ],
        wrist_noise_mm=noise_w,
        tip_noise_mm=noise_t,
        step_s=step_s,
        hold_s=hold_s,
        ramp_s=ramp_s,
        law=law,
        metadata=meta,
        progress=progress,
    )
    return ControlStudy(
        runs=tuple(runs),
        seed=int(seed),
        structure=structure,
        measured_fulcrum_mm=fulcrum,
        fitted_fulcrum_mm=fitted,
        initial_jacobian=initial,
        apparatus=app,
    )


@dataclass(frozen=True, eq=False)
class ControlSeeds:
    """Table 1 over several seeds, each seed with its own lab plant and noise.

    Attributes
    ----------
    seeds : tuple of int
        The seeds, in order.
    estimators : tuple of str
        The estimators, in the order of Table 1's columns.
    displacement_mm : (n_seeds, n_estimators, 8) float
        Achieved displacement of each step, mm.
    error_mm : (n_seeds, n_estimators, 8) float
        Its error ``| 10 mm - displacement |``, mm.
    plants : tuple of dict
        Each seed's drawn plant (``LabApparatus.to_dict()`` of its tissue), for the record.
    """

    seeds: tuple[int, ...]
    estimators: tuple[str, ...]
    displacement_mm: FloatArray
    error_mm: FloatArray
    plants: tuple[dict[str, Any], ...] = ()

    @property
    def mean_error_mm(self) -> FloatArray:
        """(n_seeds, n_estimators) mean step error of each run, mm."""
        return np.asarray(self.error_mm.mean(axis=2), dtype=np.float64)

    def summary(self) -> dict[str, dict[str, float]]:
        """Per estimator: ``mean`` and ``sd`` (ddof 1) over seeds of the mean step error, mm."""
        m = self.mean_error_mm
        sd = m.std(axis=0, ddof=1) if m.shape[0] > 1 else np.full(m.shape[1], np.nan)
        return {
            e: {"mean": float(m[:, k].mean()), "sd": float(sd[k])}
            for k, e in enumerate(self.estimators)
        }

    def seed_table(self) -> pd.DataFrame:
        """Table 1's mean step error of each seed: one row per seed (``table1-seeds.csv``).

        Columns ``seed`` and, per estimator, ``<name>_mean_displacement_norm_error_mm`` (the
        mean over the 8 steps of ``|10 mm - displacement norm|``).
        """
        import pandas as pd

        m = self.mean_error_mm
        return pd.DataFrame(
            {
                "seed": list(self.seeds),
                **{
                    f"{e}_mean_displacement_norm_error_mm": m[:, k]
                    for k, e in enumerate(self.estimators)
                },
            }
        )

    def table(self) -> pd.DataFrame:
        """Table 1 as mean and sd over seeds: one row per step and a last row ``mean``
        (``table1-seeds-steps.csv``).

        Columns ``step``, ``direction`` and, per estimator, ``<name>_displacement_mm`` and
        ``<name>_displacement_sd_mm`` (over seeds) and ``<name>_displacement_norm_error_mm``,
        ``<name>_displacement_norm_error_sd_mm`` (``|10 mm - displacement norm|``).
        """
        import pandas as pd

        ddof = 1 if len(self.seeds) > 1 else 0
        rows: list[dict[str, Any]] = []
        for i, (ax, sign) in enumerate(CROSS_STEPS):
            row: dict[str, Any] = {"step": i + 1, "direction": f"{'+-'[sign < 0]}{_AXIS_NAMES[ax]}"}
            for k, e in enumerate(self.estimators):
                d, err = self.displacement_mm[:, k, i], self.error_mm[:, k, i]
                row[f"{e}_displacement_mm"] = float(d.mean())
                row[f"{e}_displacement_sd_mm"] = float(d.std(ddof=ddof))
                row[f"{e}_displacement_norm_error_mm"] = float(err.mean())
                row[f"{e}_displacement_norm_error_sd_mm"] = float(err.std(ddof=ddof))
            rows.append(row)
        mean: dict[str, Any] = {"step": "mean", "direction": ""}
        for k, e in enumerate(self.estimators):
            d = self.displacement_mm[:, k, :].mean(axis=1)
            m = self.mean_error_mm[:, k]
            mean[f"{e}_displacement_mm"] = float(d.mean())
            mean[f"{e}_displacement_sd_mm"] = float(d.std(ddof=ddof))
            mean[f"{e}_displacement_norm_error_mm"] = float(m.mean())
            mean[f"{e}_displacement_norm_error_sd_mm"] = float(m.std(ddof=ddof))
        rows.append(mean)
        return pd.DataFrame(rows)


def plant_rng(seed: int) -> np.random.Generator:
    """The generator of seed ``seed``'s lab plant (independent of its noise and fulcrum draws)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x1AB]))


def run_control_seeds(
    seeds: Sequence[int],
    estimators: Sequence[str] = ESTIMATORS,
    *,
    structure: Structure = "diagonal",
    law: ControlLaw = "rate",
    progress: Progress | None = None,
) -> ControlSeeds:
    """Table 1 once per seed, each seed drawing its own lab plant.

    A seed ``s`` draws the plant with :func:`plant_rng` ``(s)`` (stiffnesses and support depths
    within :data:`~fulcrum_analysis.sim.lab.PLANT_RANGES` of the calibrated ones) and then runs
    :func:`run_control_study` ``(s)`` on it (its measured fulcrum and encoder noise). The
    single run of ``simulate control --seed`` keeps the calibrated plant.

    Parameters
    ----------
    seeds
        The seeds (at least one, each >= 0).
    estimators, structure, law
        As for :func:`run_control_study`.
    progress
        ``progress(done, total)`` in seeds.

    Returns
    -------
    ControlSeeds
    """
    seeds = [int(x) for x in seeds]
    if not seeds or min(seeds) < 0:
        raise SimulationError(f"seeds: expected at least one seed >= 0, got {seeds}")
    disp, err, plants = [], [], []
    names: tuple[str, ...] = ()
    for k, seed in enumerate(seeds):
        app = LabApparatus(tissue=draw_tissue(plant_rng(seed)))
        study = run_control_study(seed, estimators, structure=structure, apparatus=app, law=law)
        names = study.estimators
        disp.append([[st.displacement_mm for st in r.steps] for r in study.runs])
        err.append([[st.error_mm for st in r.steps] for r in study.runs])
        plants.append(app.tissue.to_dict())
        if progress is not None:
            progress(k + 1, len(seeds))
    return ControlSeeds(
        seeds=tuple(seeds),
        estimators=names,
        displacement_mm=np.asarray(disp, dtype=np.float64),
        error_mm=np.asarray(err, dtype=np.float64),
        plants=tuple(plants),
    )
