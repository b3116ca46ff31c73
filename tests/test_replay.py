"""Off-line replay of the J estimators on a session (fulcrum_analysis.replay)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from fulcrum_analysis.errors import IllConditionedError, InvalidInputError
from fulcrum_analysis.replay import (
    REPLAY_ESTIMATORS,
    ReplayResult,
    _align_with_motion,
    _probe_frame,
    replay_session,
)
from fulcrum_analysis.session import Session
from fulcrum_analysis.sim.lab import default_tissue
from fulcrum_analysis.sim.tissue import Support, TissueModel

RATE_HZ = 100.0
NOISE_MM = 0.05


def moves(rng: np.random.Generator, n_moves: int = 24) -> np.ndarray:
    """(n, 3) wrist path, mm: minimum-jerk moves between random targets, with holds between."""
    pieces = [np.zeros((50, 3))]
    here = np.zeros(3)
    for _ in range(n_moves):
        target = rng.uniform([-15, -8, -12], [15, 8, 12])
        dur = int(rng.uniform(0.8, 2.0) * RATE_HZ)
        s = np.linspace(0, 1, dur)[:, None]
        prof = s**3 * (10 - 15 * s + 6 * s**2)
        pieces.append(here + prof * (target - here))
        here = target
        pieces.append(np.repeat(here[None], int(rng.uniform(0.5, 1.5) * RATE_HZ), axis=0))
    return np.vstack(pieces)


def session_through(
    model: TissueModel, rng: np.random.Generator, rotation: np.ndarray | None = None
) -> Session:
    w = moves(rng)
    t_true = model.tip(w)
    w_m = w + rng.normal(0, NOISE_MM, w.shape)
    t_m = t_true + rng.normal(0, NOISE_MM, w.shape)
    if rotation is not None:
        w_m, t_m = w_m @ rotation.T, t_m @ rotation.T
    rel = t_m - w_m
    return Session(
        stamp_ns=(np.arange(w.shape[0]) * 1e9 / RATE_HZ).astype(np.int64),
        wrist_mm=w_m,
        axis=rel / np.linalg.norm(rel, axis=1, keepdims=True),
        tip_mm=t_m,
        metadata={"patient_id": "replay-test", "source": "synthetic"},
    )


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.fixture(scope="module")
def lab_session() -> Session:
    return session_through(astigmatic_tissue(), np.random.default_rng(0))


@pytest.fixture(scope="module")
def lab_result(lab_session: Session) -> ReplayResult:
    return replay_session(lab_session)


def noise_floor_mm(jacobian: np.ndarray) -> float:
    """RMS norm of the error of a perfect predictor, mm: the measured tip difference carries
    the noise of two tips (3 coordinates each), and the wrist difference fed to the predictor
    that of two wrists, mapped through J."""
    return float(NOISE_MM * np.sqrt(2 * (3 + np.sum(jacobian**2))))


def lever_j(depth_mm: float) -> np.ndarray:
    ratio = 1 - 250.0 / depth_mm
    return np.diag([ratio, 1.0, ratio])


def astigmatic_tissue() -> TissueModel:
    """Anal canal stiff along x, rectal wall stiff along z (as in the simulated cohort): the x
    pivot sits near the anus (154 mm), the z pivot deep (190 mm); no single fulcrum fits."""
    return TissueModel(
        (
            Support(150.0, np.zeros(2), np.diag([1.5, 0.3]), 12.0),
            Support(200.0, np.zeros(2), np.diag([0.1, 0.9]), 10.0),
        ),
        250.0,
    )


def test_ideal_lever_session_the_lever_is_at_the_noise_floor() -> None:
    """One linear support, nothing drifting: the probe pivots about a fixed point, so the lever
    about the fitted fulcrum predicts the tip to the noise, and no estimator beats it by much."""
    lone = TissueModel((Support(150.0, np.zeros(2), np.diag([0.3, 1.5])),), 250.0)
    res = replay_session(session_through(lone, np.random.default_rng(1)))
    floor = noise_floor_mm(lever_j(150.0))
    lever = res.score("lever")
    # the fitted fulcrum is the true pivot
    np.testing.assert_allclose(res.fulcrum_mm, [0.0, 150.0, 0.0], atol=0.3)
    assert lever.rms_mm < 1.15 * floor
    for s in res.scores:
        assert s.rms_mm > 0.9 * floor  # nobody predicts noise
    assert res.best == "lever" or res.score(res.best).rms_mm > 0.95 * lever.rms_mm


def test_astigmatic_tissue_the_estimators_beat_the_lever(lab_result: ReplayResult) -> None:
    """x and z pivot at depths 36 mm apart and the supports stiffen: no fixed fulcrum describes
    the tissue, and a J learnt on line predicts the tip's motion much better."""
    lever = lab_result.score("lever")
    for name in ("eq3", "rls", "kalman", "broyden"):
        s = lab_result.score(name)
        assert s.rms_mm < lever.rms_mm / 2, (name, s.rms_mm, lever.rms_mm)
        assert s.rms_mm > noise_floor_mm(np.diag([-0.62, 1.0, -0.32]))
    assert 0 < lab_result.score("rls").relative < lever.relative < 1


def test_result_layout(lab_session: Session, lab_result: ReplayResult) -> None:
    res = lab_result
    assert [s.name for s in res.scores] == list(REPLAY_ESTIMATORS)
    assert res.stride == 2 and res.horizon_samples == 15  # 100 Hz -> 50 Hz, 0.3 s
    assert res.horizon_s == pytest.approx(0.3)
    assert res.n_samples == (lab_session.n_samples + 1) // 2
    assert res.n_motion == res.motion_index.shape[0] > 100
    for name, err in res.error_norm_mm.items():
        assert err.shape == (res.n_motion,)
        assert res.score(name).rms_mm == pytest.approx(float(np.sqrt(np.mean(err**2))))
    frame = res.to_frame()
    assert isinstance(frame, pd.DataFrame)
    assert list(frame["predictor"]) == list(REPLAY_ESTIMATORS)
    assert set(frame.columns) >= {"patient_id", "rms_mm", "median_mm", "p95_mm", "relative"}
    assert (frame["patient_id"] == "replay-test").all()


def test_transverse_axes_follow_the_motion_not_the_base_frame() -> None:
    """The estimators' dead-zone is per axis, so the replay frame's x and z are put along the
    wrist's motion: a cross of moves along two transverse directions 30 degrees off the base
    x gets x and z along its arms, in any base frame (up to quarter turns)."""
    rng = np.random.default_rng(4)
    a = np.deg2rad(30.0)
    arm_x = np.array([np.cos(a), 0.0, np.sin(a)])
    arm_z = np.array([-np.sin(a), 0.0, np.cos(a)])
    steps = rng.uniform(-3.0, 3.0, 400)
    d_w = np.where((np.arange(400) % 2 == 0)[:, None], arm_x, arm_z) * steps[:, None]
    d_w += rng.normal(0.0, 0.05, d_w.shape)
    axis = np.tile([0.0, 1.0, 0.0], (10, 1))
    for rot in (np.eye(3), random_rotation(np.random.default_rng(5))):
        frame = _align_with_motion(_probe_frame(axis @ rot.T), d_w @ rot.T)
        np.testing.assert_allclose(frame @ frame.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(frame) == pytest.approx(1.0)
        np.testing.assert_allclose(frame[1], rot @ [0.0, 1.0, 0.0], atol=1e-12)
        # x along one arm, z along the other (either one, either sign)
        along = np.abs(frame[[0, 2]] @ rot @ np.column_stack([arm_x, arm_z]))
        np.testing.assert_allclose(np.sort(along, axis=1), [[0, 1], [0, 1]], atol=0.01)


@pytest.mark.slow
def test_scores_do_not_depend_on_the_base_frame() -> None:
    """Rotate the whole recording: the probe-following frames make the scores the same."""
    rng_a, rng_b = np.random.default_rng(2), np.random.default_rng(2)
    rot = random_rotation(np.random.default_rng(3))
    plain = replay_session(session_through(default_tissue(), rng_a))
    turned = replay_session(session_through(default_tissue(), rng_b, rotation=rot))
    for a, b in zip(plain.scores, turned.scores, strict=True):
        # equal up to rounding, amplified where a guard's threshold decision flips (the paper's
        # eigenvalue test): 1e-4 is far below any difference between predictors
        assert b.rms_mm == pytest.approx(a.rms_mm, rel=1e-4), a.name
    np.testing.assert_allclose(turned.fulcrum_mm, rot @ plain.fulcrum_mm, atol=1e-6)


def test_subset_and_progress(lab_session: Session) -> None:
    calls: list[tuple[int, int]] = []
    res = replay_session(
        lab_session, estimators=("rls", "lever"), progress=lambda d, n: calls.append((d, n))
    )
    assert [s.name for s in res.scores] == ["rls", "lever"]
    assert calls[-1] == (res.n_samples, res.n_samples)
    assert all(d <= n for d, n in calls)


def test_bad_input_messages(lab_session: Session) -> None:
    with pytest.raises(InvalidInputError) as err:
        replay_session(lab_session, estimators=("lever", "newton"))
    assert str(err.value) == (
        "estimators: expected one of 'lever', 'eq3', 'rls', 'kalman', 'broyden', got 'newton'"
    )
    with pytest.raises(InvalidInputError, match=r"^estimators: each estimator once, got rls, rls$"):
        replay_session(lab_session, estimators=("rls", "rls"))
    with pytest.raises(InvalidInputError, match=r"^estimators: the estimator 'paper' is now 'eq3'"):
        replay_session(lab_session, estimators=("lever", "paper"))
    with pytest.raises(InvalidInputError, match=r"^horizon_s: expected a number > 0, got 0.0$"):
        replay_session(lab_session, horizon_s=0.0)
    short = Session(
        stamp_ns=np.arange(10) * 10_000_000,
        wrist_mm=np.zeros((10, 3)),
        axis=np.tile([0.0, 1.0, 0.0], (10, 1)),
        tip_mm=np.tile([0.0, 250.0, 0.0], (10, 1)),
        source_path="short.mcap",
    )
    with pytest.raises(IllConditionedError, match=r"^short.mcap: the session has 10 samples"):
        replay_session(short)
    rng = np.random.default_rng(4)
    n = 500
    still = Session(
        stamp_ns=np.arange(n) * 10_000_000,
        wrist_mm=rng.normal(0, NOISE_MM, (n, 3)),
        axis=np.tile([0.0, 1.0, 0.0], (n, 1)),
        tip_mm=np.tile([0.0, 250.0, 0.0], (n, 1)),
        source_path="still.mcap",
    )
    with pytest.raises(IllConditionedError, match=r"^still.mcap: the wrist never moves more than"):
        replay_session(still, fulcrum_mm=[0.0, 150.0, 0.0])
    with pytest.raises(InvalidInputError, match=r"fulcrum_mm must be 3 finite numbers"):
        replay_session(lab_session, fulcrum_mm=[0.0, np.nan, 0.0])
