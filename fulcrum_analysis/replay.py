"""Replay the on-line estimators of J on a recorded session: how well do they predict the tip?

The control study (:mod:`fulcrum_analysis.sim.control`) shows on a lab plant that a J learnt on
line positions the tip better than the fixed-fulcrum lever model. The paper leaves open whether
that holds on clinical data, where nobody ran the controller. This module answers the part of the
question a recording can answer: run each estimator *causally* over the session's W and T streams
and measure how well it predicts the tip's next motion from the wrist's,

.. math:: r_k = (T_{k+h} - T_k) - \\hat J_k\\,(W_{k+h} - W_k),

with ``J_k`` the estimate after sample ``k`` (it has seen nothing later), over the samples where
the wrist moves (``|W_{k+h} - W_k| > min_motion_mm``). The baseline is the fixed-fulcrum lever
model about the session's least-squares fulcrum A (fitted on the whole session, which favours
it), predicting ``T_r(W_{k+h}) - T_r(W_k)`` exactly rather than linearised.

Frame. The estimators assume y is the penetration axis (Eq. 1: a rigid probe moves its tip with
its wrist along its own axis). That holds in a frame that follows the probe, not in the robot's
base frame, where a probe tilted by 20 degrees couples the tip's y to the wrist's x. So the
estimators are fed displacement pairs rotated into the frame of the current measured axis
(``y = u_k``; ``x`` the mean frame's x made orthogonal to ``u_k``; ``z = x cross y``), and a
prediction is rotated back: ``dT = R_k^T J_k R_k dW``. The estimators' dead-zone is directional
(per component of a displacement), so the mean frame's x and z are turned about its y to the
axes the wrist moves along most (the angle maximising ``sum(d_x^4 + d_z^4)``), found from the
data rather than from the base frame's x. The scores are norms, which then do not depend on the
base frame.

Rate. Recordings run at 100-500 Hz. The estimators are per-sample recursions, so the streams
are decimated to at most ``max_rate_hz`` (50 Hz by default: about 0.1 s per displacement pair at
the default lag of 5, well above the noise). The horizon ``horizon_s`` is rounded to decimated
samples.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.core.accuracy import lever_tip_mm
from fulcrum_analysis.core.checks import POSITIVE, check_option
from fulcrum_analysis.core.fulcrum import fit_fulcrum
from fulcrum_analysis.core.jacobian import (
    ESTIMATORS,
    Structure,
    check_estimator_names,
    lever_jacobian,
    make_estimator,
    structured,
)
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError
from fulcrum_analysis.session import Session

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "REPLAY_ESTIMATORS",
    "PredictionScore",
    "ReplayResult",
    "replay_session",
]

FloatArray = npt.NDArray[np.float64]

#: The predictors :func:`replay_session` compares: the lever model, then the on-line estimators.
#: (The registry's estimators, :data:`~fulcrum_analysis.core.jacobian.ESTIMATORS`, but the constant
#: J, which the lever about the session's own fulcrum replaces.)
REPLAY_ESTIMATORS: tuple[str, ...] = ("lever", *(n for n in ESTIMATORS if n != "constant"))

_LABELS: Mapping[str, str] = {
    "lever": "fixed-fulcrum lever (A fitted on the session)",
    **{name: ESTIMATORS[name].label for name in REPLAY_ESTIMATORS[1:]},
}


@dataclass(frozen=True)
class PredictionScore:
    """How well one predictor forecasts the tip's motion over the horizon.

    Attributes
    ----------
    name : str
        The predictor (:data:`REPLAY_ESTIMATORS`).
    label : str
        Human-readable name.
    rms_mm : float
        RMS over the motion samples of the prediction error norm ``|r_k|``, mm.
    median_mm : float
        Its median, mm.
    p95_mm : float
        Its 95th percentile, mm.
    relative : float
        ``rms_mm`` over the RMS of the tip's motion itself (1 = no better than predicting no
        motion).
    """

    name: str
    label: str
    rms_mm: float
    median_mm: float
    p95_mm: float
    relative: float


@dataclass(frozen=True, eq=False)
class ReplayResult:
    """The one-step-ahead prediction scores of every predictor on one session.

    Attributes
    ----------
    patient_id : str
        The session's pseudonym.
    source_path : str or None
        The file it was read from.
    structure : {"diagonal", "full"}
        The estimators' structure.
    stride : int
        Decimation: every ``stride``-th sample was used.
    horizon_samples : int
        ``h`` in decimated samples.
    horizon_s : float
        ``h`` in seconds (median).
    fulcrum_mm : (3,) float
        The lever model's fulcrum A (base frame), mm.
    n_samples : int
        Decimated samples replayed.
    motion_index : (m,) int
        Indices (in the session's samples) of the ``k`` where the wrist moved.
    tip_motion_rms_mm : float
        RMS of ``|T_{k+h} - T_k|`` over those samples, mm.
    scores : tuple of PredictionScore
        One per predictor, in the order asked.
    error_norm_mm : mapping of str to (m,) float
        ``|r_k|`` per predictor at the motion samples, mm.
    """

    patient_id: str
    source_path: str | None
    structure: Structure
    stride: int
    horizon_samples: int
    horizon_s: float
    fulcrum_mm: FloatArray
    n_samples: int
    motion_index: npt.NDArray[np.intp]
    tip_motion_rms_mm: float
    scores: tuple[PredictionScore, ...]
    error_norm_mm: Mapping[str, FloatArray]

    @property
    def n_motion(self) -> int:
        """Number of motion samples scored."""
        return int(self.motion_index.shape[0])

    def score(self, name: str) -> PredictionScore:
        """The score of predictor ``name``."""
        for s in self.scores:
            if s.name == name:
                return s
        raise KeyError(name)

    @property
    def best(self) -> str:
        """The predictor with the smallest RMS error."""
        return min(self.scores, key=lambda s: s.rms_mm).name

    def to_frame(self) -> pd.DataFrame:
        """One row per predictor: ``patient_id``, ``predictor``, ``label``, ``rms_mm``,
        ``median_mm``, ``p95_mm``, ``relative``, ``n_motion``, ``horizon_s``."""
        import pandas as pd

        return pd.DataFrame(
            [
                {
                    "patient_id": self.patient_id,
                    "predictor": s.name,
                    "label": s.label,
                    "rms_mm": s.rms_mm,
                    "median_mm": s.median_mm,
                    "p95_mm": s.p95_mm,
                    "relative": s.relative,
                    "n_motion": self.n_motion,
                    "horizon_s": self.horizon_s,
                }
                for s in self.scores
            ]
        )


def _probe_frame(axis: FloatArray) -> FloatArray:
    """(3, 3) rotation whose rows are x, y, z of a frame with y along the mean probe axis."""
    y = axis.mean(axis=0)
    norm = float(np.linalg.norm(y))
    if norm < 1e-6:
        raise IllConditionedError(
            "the probe axes average to zero: no mean penetration direction to align y with"
        )
    y = y / norm
    # x: the base x made orthogonal to y (or base z if x is nearly along the probe)
    ref = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = ref - (ref @ y) * y
    x = x / np.linalg.norm(x)
    z = np.cross(x, y)
    return np.vstack([x, y, z])


def _align_with_motion(rot: FloatArray, d_w: FloatArray) -> FloatArray:
    """Turn ``rot``'s x and z about its y to the axes the wrist moves along most.

    The estimators' dead-zone is directional (per component of a displacement, see
    :mod:`fulcrum_analysis.core.jacobian`), so their transverse axes matter. The angle ``a`` about
    y that maximises ``sum(d_x^4 + d_z^4)`` over the wrist displacements (the axes along which
    the motion is most often along one axis at a time: a robot's for a robot that moves one
    axis at a time) has a closed form: with ``c = d_x + i d_z``, ``4 a = arg(sum c^4)``. It is
    found from the data, so the frame turns with the recording and the scores do not depend on
    the base frame (up to quarter turns, which the estimators do not see).

    Parameters
    ----------
    rot : (3, 3) float
        Rows x, y, z of the mean probe frame.
    d_w : (n, 3) float
        Wrist displacements, mm, base frame.

    Returns
    -------
    (3, 3) float64
        Rows x', y, z' with x', z' turned about y.
    """
    local = d_w @ rot.T
    c = local[:, 0] + 1j * local[:, 2]
    moment = complex(np.sum(c**4))
    scale = float(np.sum(np.abs(c) ** 4))
    if scale == 0.0 or abs(moment) < 1e-9 * scale:
        return rot  # isotropic motion: no preferred axes
    a = np.angle(moment) / 4.0
    x = np.cos(a) * rot[0] + np.sin(a) * rot[2]
    z = np.cross(x, rot[1])
    return np.vstack([x, rot[1], z])


def _following_frames(axis: FloatArray, x_ref: FloatArray) -> FloatArray:
    """(n, 3, 3) rotations whose rows are x, y, z with y along each axis, x near ``x_ref``."""
    y = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    x = x_ref[None, :] - (y @ x_ref)[:, None] * y
    x = x / np.linalg.norm(x, axis=1, keepdims=True)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=1)


def _score(name: str, err: FloatArray, motion_rms: float) -> PredictionScore:
    rms = float(np.sqrt(np.mean(err**2)))
    return PredictionScore(
        name=name,
        label=_LABELS[name],
        rms_mm=rms,
        median_mm=float(np.median(err)),
        p95_mm=float(np.percentile(err, 95)),
        relative=rms / motion_rms if motion_rms > 0 else float("nan"),
    )


def replay_session(
    session: Session,
    *,
    estimators: Sequence[str] = REPLAY_ESTIMATORS,
    structure: Structure = "full",
    horizon_s: float = 0.3,
    max_rate_hz: float = 50.0,
    min_motion_mm: float = 1.0,
    fulcrum_mm: npt.ArrayLike | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayResult:
    """Score the lever model and the on-line estimators of J as predictors of the tip's motion.

    Parameters
    ----------
    session
        A session with wrist, axis and tip streams (clinical, synthetic or lab).
    estimators
        Predictors from :data:`REPLAY_ESTIMATORS`, in the order of the result.
    structure
        The estimators' structure: ``"full"`` (Eq. 1, the default: clinical tissue is not
        aligned with the frame) or ``"diagonal"``.
    horizon_s : float
        Prediction horizon, s. Short horizons are dominated by the encoder noise (two noisy tips
        per difference: about 0.12 mm RMS for 0.05 mm per coordinate); 0.3 s lets the model
        errors show.
    max_rate_hz : float
        Decimate the streams to at most this rate, Hz.
    min_motion_mm : float
        A sample is scored when the wrist moves more than this over the horizon, mm.
    fulcrum_mm : (3,) float, optional
        The lever model's fulcrum A (base frame), mm; default: the least-squares fulcrum of the
        whole session (:func:`~fulcrum_analysis.core.fulcrum.fit_fulcrum`). Every estimator
        starts from the lever model's J about it at the first sample.
    progress
        Called as ``progress(done, total)`` while the estimators run.

    Returns
    -------
    ReplayResult

    Raises
    ------
    InvalidInputError
        An unknown predictor or a parameter out of range.
    IllConditionedError
        The session is too short for the horizon, or the wrist never moves.
    """
    names = list(check_estimator_names("estimators", estimators, REPLAY_ESTIMATORS))
    where = session.source_path
    check_option("horizon_s", horizon_s, POSITIVE)
    check_option("max_rate_hz", max_rate_hz, POSITIVE)
    check_option("min_motion_mm", min_motion_mm, POSITIVE)
    stamps = session.stamp_ns
    if session.n_samples > 1:
        dt = float(np.median(np.diff(stamps))) * 1e-9
        stride = max(1, int(np.ceil((1.0 / max_rate_hz) / dt - 1e-9)))
    else:
        dt, stride = 0.0, 1
    idx = np.arange(0, session.n_samples, stride)
    h = max(1, round(horizon_s / (dt * stride))) if dt > 0 else 1
    lag = 5
    if idx.shape[0] < h + lag + 2:
        err = IllConditionedError(
            f"the session has {session.n_samples} samples ({idx.shape[0]} after decimation to "
            f"{max_rate_hz:g} Hz), too few for a {horizon_s:g} s horizon; replay a longer one"
        )
        raise err.with_path(where) if where else err
    if fulcrum_mm is None:
        try:
            fulcrum = fit_fulcrum(session.wrist_mm, session.axis).fulcrum_mm
        except IllConditionedError as e:
            if where:
                e.with_path(where)
            raise
    else:
        fulcrum = np.asarray(fulcrum_mm, dtype=np.float64)
        if fulcrum.shape != (3,) or not np.isfinite(fulcrum).all():
            raise InvalidInputError(f"fulcrum_mm must be 3 finite numbers (mm), got {fulcrum}")

    wrist = session.wrist_mm[idx]
    tip = session.tip_mm[idx]
    rot = _align_with_motion(_probe_frame(session.axis), wrist[lag:] - wrist[:-lag])
    frames = _following_frames(session.axis[idx], rot[0])
    d_w = wrist[h:] - wrist[:-h]
    d_t = tip[h:] - tip[:-h]
    moving = np.sqrt(np.einsum("ij,ij->i", d_w, d_w)) > min_motion_mm
    if not moving.any():
        err = IllConditionedError(
            f"the wrist never moves more than min_motion_mm = {min_motion_mm:g} mm over "
            f"{horizon_s:g} s: nothing to predict"
        )
        raise err.with_path(where) if where else err
    k_moving = np.flatnonzero(moving)
    motion = np.sqrt(np.einsum("ij,ij->i", d_t[moving], d_t[moving]))
    motion_rms = float(np.sqrt(np.mean(motion**2)))

    length = float(np.median(session.probe_length_mm))
    # the pairs the estimators learn from (lag samples back), in the frame at their end
    n = wrist.shape[0]
    pair_w = np.zeros((n, 3))
    pair_t = np.zeros((n, 3))
    pair_w[lag:] = np.einsum("kab,kb->ka", frames[lag:], wrist[lag:] - wrist[:-lag])
    pair_t[lag:] = np.einsum("kab,kb->ka", frames[lag:], tip[lag:] - tip[:-lag])
    initial = structured(
        lever_jacobian(frames[0] @ fulcrum, frames[0] @ wrist[0], length), structure
    )
    errors: dict[str, FloatArray] = {}
    learners = [nm for nm in names if nm != "lever"]
    total = len(learners) * n
    local_d_w = np.einsum("kab,kb->ka", frames[:-h][moving], d_w[moving])
    for j, name in enumerate(learners):
        est = make_estimator(name, initial, structure=structure)
        jac = np.empty((n, 3, 3))
        for k in range(n):
            if k >= lag:
                est.update_pair(pair_w[k], pair_t[k])
            jac[k] = est.estimate
            if progress is not None and (k + 1) % 5000 == 0:
                progress(j * n + k + 1, total)
        local_pred = np.einsum("kab,kb->ka", jac[:-h][moving], local_d_w)
        pred = np.einsum("kba,kb->ka", frames[:-h][moving], local_pred)  # R^T
        r = d_t[moving] - pred
        errors[name] = np.sqrt(np.einsum("ij,ij->i", r, r))
    if progress is not None:
        progress(total, total)
    if "lever" in names:
        t_r = lever_tip_mm(wrist, fulcrum, length)
        r = d_t[moving] - (t_r[h:] - t_r[:-h])[moving]
        errors["lever"] = np.sqrt(np.einsum("ij,ij->i", r, r))
    return ReplayResult(
        patient_id=session.patient_id,
        source_path=where,
        structure=structure,
        stride=stride,
        horizon_samples=h,
        horizon_s=h * dt * stride,
        fulcrum_mm=np.asarray(fulcrum, dtype=np.float64),
        n_samples=int(wrist.shape[0]),
        motion_index=idx[k_moving].astype(np.intp),
        tip_motion_rms_mm=motion_rms,
        scores=tuple(_score(n, errors[n], motion_rms) for n in names),
        error_norm_mm=errors,
    )
