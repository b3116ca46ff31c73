"""The lab plant and the closed-loop cross experiment (fulcrum_analysis.sim.lab / sim.control)."""

from __future__ import annotations

import numpy as np
import pytest

from fulcrum_analysis.core.jacobian import ConstantJacobian, lever_jacobian, structured
from fulcrum_analysis.errors import InvalidInputError, SimulationError
from fulcrum_analysis.sim.control import (
    CROSS_STEPS,
    ESTIMATORS,
    ControlStudy,
    JacobianController,
    make_estimator,
    run_control_study,
    run_cross,
)
from fulcrum_analysis.sim.lab import LabApparatus, LabPlant, default_tissue
from fulcrum_analysis.sim.tissue import Support, TissueModel

#: The default study's mean step errors, mm (seed 0), pinned: a change of the plant, the
#: controller or an estimator that moves them must update these on purpose.
PINNED_MEAN_ERROR_MM = {
    "constant": 2.467,
    "eq3": 0.663,
    "rls": 0.255,
    "kalman": 0.351,
    "broyden": 0.545,
    "constant_fit": 1.125,
}
LEARNERS = ("eq3", "rls", "kalman", "broyden")
PIN_TOL_MM = 0.02


@pytest.fixture(scope="module")
def study(control_study_seed0: ControlStudy) -> ControlStudy:
    return control_study_seed0  # run_control_study(seed=0), once per test run (tests/conftest.py)


# -- Table 1 -------------------------------------------------------------------------------------


def test_table1_bands_of_the_issue(study: ControlStudy) -> None:
    means = study.mean_error_mm()
    assert 1.5 <= means["constant"] <= 3.5
    assert 0.4 <= means["eq3"] <= 1.2
    assert means["constant"] / means["eq3"] >= 2.0
    # every on-line estimator beats the lever model, even about the best fixed fulcrum
    for name in LEARNERS:
        assert means[name] < means["constant"] / 2, name
        assert means[name] < means["constant_fit"], name
    assert set(study.estimators) == set(ESTIMATORS)


def test_table1_pinned(study: ControlStudy) -> None:
    for name, value in PINNED_MEAN_ERROR_MM.items():
        assert study.mean_error_mm()[name] == pytest.approx(value, abs=PIN_TOL_MM), name


def test_table1_layout_and_consistency(study: ControlStudy) -> None:
    table = study.table()
    assert list(table["step"]) == [1, 2, 3, 4, 5, 6, 7, 8, "mean"]
    assert list(table["direction"][:8]) == ["+x", "-x", "-x", "+x", "+z", "-z", "-z", "+z"]
    for run in study.runs:
        col = table[f"{run.estimator}_displacement_norm_error_mm"]
        np.testing.assert_allclose(col[:8], [s.error_mm for s in run.steps])
        assert col.iloc[8] == pytest.approx(np.mean(col[:8]))
        pct = table[f"{run.estimator}_displacement_norm_error_pct"]
        np.testing.assert_allclose(pct, 10.0 * col)  # of a 10 mm step
        disp = table[f"{run.estimator}_displacement_mm"][:8].to_numpy(dtype=float)
        np.testing.assert_allclose(np.abs(10.0 - disp), col[:8])


def test_constant_j_undershoots_every_step(study: ControlStudy) -> None:
    """The lever about the insertion point overestimates |J| on both axes: every step too short,
    as in the paper's Table 1 (7.6 mm on average)."""
    run = study.run("constant")
    assert all(s.displacement_mm < 9.0 for s in run.steps)
    # and it is the model's fault: the ratio matches the plant's true J against the lever's
    j0 = study.initial_jacobian
    jt = run.jacobian_true[run.step_start[0]]
    for s, (ax, _) in zip(run.steps, CROSS_STEPS, strict=True):
        if s.index in (0, 4):  # steps from the centre, where jt holds
            predicted = 10.0 * jt[ax, ax] / j0[ax, ax]
            assert s.displacement_mm == pytest.approx(predicted, abs=0.4)


def test_best_fixed_fulcrum_cannot_serve_both_axes(study: ControlStudy) -> None:
    """The least-squares fulcrum of a calibration sweep sits between the x and z pivots: its
    lever overshoots along x (true pivot shallower) and undershoots along z (deeper)."""
    assert 160.0 < study.fitted_fulcrum_mm[1] < 172.0
    run = study.run("constant_fit")
    assert all(s.displacement_mm > 10.3 for s in run.steps[:4])
    assert all(s.displacement_mm < 9.7 for s in run.steps[4:])
    assert 0.5 < run.mean_error_mm < study.run("constant").mean_error_mm


def test_steps_move_along_their_axis(study: ControlStudy) -> None:
    for run in study.runs:
        for s, (ax, sign) in zip(run.steps, CROSS_STEPS, strict=True):
            d = np.array(s.achieved_mm)
            assert np.sign(d[ax]) == sign
            other = 2 - ax  # x <-> z
            assert abs(d[other]) < 0.2  # the diagonal plant does not couple x and z


def test_learnt_j_approaches_the_plant(study: ControlStudy) -> None:
    for name in LEARNERS:
        run = study.run(name)
        k = run.step_start[4] - 1  # end of the x steps, back at the centre
        err_x = abs(run.jacobian[k, 0, 0] - run.jacobian_true[k, 0, 0])
        assert err_x < 0.03, name
        err_z = abs(run.jacobian[-1, 2, 2] - run.jacobian_true[-1, 2, 2])
        assert err_z < 0.04, name
        # J_zz is untouched while only x moves
        assert run.jacobian[k, 2, 2] == study.initial_jacobian[2, 2]


def test_runs_share_the_noise_and_the_fulcrum(study: ControlStudy) -> None:
    a, b = study.run("constant"), study.run("rls")
    hold = a.step_start[0]
    np.testing.assert_array_equal(a.tip_mm[:hold], b.tip_mm[:hold])
    assert a.session.metadata["measured_fulcrum_mm"] == b.session.metadata["measured_fulcrum_mm"]


def test_session_of_a_run(study: ControlStudy) -> None:
    run = study.run("eq3")
    sess = run.session
    n = run.t_s.shape[0]
    assert sess.n_samples == n
    assert sess.metadata["source"] == "lab" and sess.metadata["estimator"] == "eq3"
    assert float(sess.metadata["probe_length_m"]) == pytest.approx(0.25)
    np.testing.assert_allclose(
        sess.probe_length_mm, np.linalg.norm(run.tip_mm - run.wrist_mm, axis=1)
    )
    assert set(sess.truth) == {"tip", "wrist", "fulcrum", "wrist_setpoint", "jacobian"}
    assert sess.truth["jacobian"].values.shape == (n, 9)
    assert sess.duration_s == pytest.approx(run.t_s[-1])


@pytest.mark.slow
def test_same_seed_same_run_other_seed_other_noise(study: ControlStudy) -> None:
    """A run alone gives exactly what it gave in lockstep with the others (same seed)."""
    alone = run_control_study(seed=0, estimators=("eq3",))
    np.testing.assert_array_equal(alone.runs[0].tip_mm, study.run("eq3").tip_mm)
    np.testing.assert_array_equal(alone.runs[0].jacobian, study.run("eq3").jacobian)
    assert alone.mean_error_mm()["eq3"] == study.mean_error_mm()["eq3"]
    # another seed on a short cross (a quarter of the samples), against seed 0 on the same cross
    short = {"step_s": 1.0, "hold_s": 0.5, "ramp_s": 0.5}
    zero = run_control_study(seed=0, estimators=("eq3",), **short)
    other = run_control_study(seed=1, estimators=("eq3",), **short)
    assert other.runs[0].tip_mm.shape == zero.runs[0].tip_mm.shape
    assert not np.array_equal(other.runs[0].tip_mm, zero.runs[0].tip_mm)
    assert not np.array_equal(other.measured_fulcrum_mm, zero.measured_fulcrum_mm)


# -- the physics of the plant ---------------------------------------------------------------------


@pytest.mark.slow
def test_single_support_plant_is_a_lever_and_the_baseline_is_exact() -> None:
    """Remove the rectal block and stiffening: the probe pivots about the anal block exactly, so
    the lever model about the (exactly measured) insertion point is right and the constant-J
    cross error drops to the noise level. The baseline's error in the study is the model's."""
    lone = TissueModel((Support(150.0, np.zeros(2), np.diag([0.3, 1.5])),), probe_length_mm=250.0)
    app = LabApparatus(tissue=lone, fulcrum_pointer_error_mm=0.0)
    w0 = app.wrist0_mm
    np.testing.assert_allclose(
        lone.jacobian(w0 + np.array([7.0, 0.0, -4.0])),
        lever_jacobian(app.insertion_point_mm(), w0 + np.array([7.0, 0.0, -4.0]), 250.0),
        atol=1e-9,
    )
    rng = np.random.default_rng(0)
    n = 200 + 8 * 400
    init = structured(lever_jacobian(app.measure_fulcrum(rng), w0, 250.0), "diagonal")
    run = run_cross(
        app,
        ConstantJacobian(init),
        wrist_noise_mm=rng.normal(0, 0.05, (n, 3)),
        tip_noise_mm=rng.normal(0, 0.05, (n, 3)),
    )
    # the lever's J is exact at the centre, its secant over 10 mm differs by the lever's own
    # curvature (a few hundredths of a mm); noise of two 50-sample means: 0.01 mm
    assert run.mean_error_mm < 0.1


def test_lab_pivot_depths_match_the_docstring() -> None:
    tissue = default_tissue()
    jac = tissue.jacobian(np.zeros(3))
    h_x = (150**2 * 0.30 + 200**2 * 0.056) / (150 * 0.30 + 200 * 0.056)
    h_z = (150**2 * 1.50 + 200**2 * 0.88) / (150 * 1.50 + 200 * 0.88)
    assert h_x == pytest.approx(160.0, abs=0.1) and h_z == pytest.approx(172.0, abs=0.1)
    assert jac[0, 0] == pytest.approx(1 - 250 / h_x, abs=1e-9)
    assert jac[2, 2] == pytest.approx(1 - 250 / h_z, abs=1e-9)
    assert abs(jac[0, 2]) < 1e-12 and abs(jac[2, 0]) < 1e-12
    # stiffening: |J| smaller away from the centre
    assert abs(tissue.jacobian(np.array([20.0, 0.0, 0.0]))[0, 0]) < abs(jac[0, 0]) - 0.02


def test_servo_is_rate_limited_and_settles() -> None:
    app = LabApparatus()
    n = 300
    plant = LabPlant(app, np.zeros((n, 3)), np.zeros((n, 3)))
    target = app.wrist0_mm + np.array([20.0, 0.0, 0.0])
    path = []
    for _ in range(n - 1):
        plant.step(target)
        path.append(plant.wrist_mm[0].copy())
    x = np.array(path)[:, 0]
    speed = np.abs(np.diff(x)) * app.rate_hz
    assert speed.max() <= app.rate_limit_mm_s + 1e-9
    assert speed.max() > 0.9 * app.rate_limit_mm_s  # 20 mm at 3 Hz saturates the rate
    settled = np.flatnonzero(np.abs(x - 20.0) > 0.02)[-1] / app.rate_hz
    assert settled < 1.5  # 20 mm / 30 mm/s + a few time constants of a 3 Hz loop
    assert x.max() < 20.0 + 0.2  # damping 0.9: hardly any overshoot


def test_plant_rejects_bad_input() -> None:
    with pytest.raises(SimulationError, match=r"LabApparatus.rate_hz: expected a number > 0"):
        LabApparatus(rate_hz=0.0)
    with pytest.raises(SimulationError, match=r"LabApparatus.wrist0_mm: expected 3 finite"):
        LabApparatus(wrist0_mm=np.array([0.0, np.nan, 0.0]))
    with pytest.raises(SimulationError, match=r"support 0 \(y = 150.000 mm\)"):
        LabApparatus(wrist0_mm=np.array([0.0, 160.0, 0.0]))
    app = LabApparatus()
    plant = LabPlant(app, np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(SimulationError, match=r"wrist set-point must be finite, of shape \(3,\)"):
        plant.step([0.0, np.inf, 0.0])
    plant.sense()
    plant.step(app.wrist0_mm)
    plant.step(app.wrist0_mm)
    with pytest.raises(SimulationError, match=r"drawn for 2 periods"):
        plant.sense()
    with pytest.raises(SimulationError, match=r"tip_noise_mm: expected shape \(2, 3\)"):
        LabPlant(app, np.zeros((2, 3)), np.zeros((3, 3)))


# -- controller and study arguments ---------------------------------------------------------------


def test_controller_resolves_through_j_and_guards_its_inverse() -> None:
    j0 = np.diag([-0.5, 1.0, -0.4])
    ctl = JacobianController(j0)
    w = ctl.increment(j0, np.zeros(3), np.array([1.0, 2.0, -2.0]))
    np.testing.assert_allclose(w, [-2.0, 2.0, 5.0])
    # a sign flip or a near-singular estimate is not used: the last usable one is
    flipped = np.diag([0.3, 1.0, -0.4])
    np.testing.assert_allclose(
        ctl.increment(flipped, np.zeros(3), np.array([1.0, 0, 0])), [-2, 0, 0]
    )
    tiny = np.diag([-0.01, 1.0, -0.4])
    np.testing.assert_allclose(ctl.increment(tiny, np.zeros(3), np.array([1.0, 0, 0])), [-2, 0, 0])
    assert ctl.rejected == 2


def test_study_argument_errors() -> None:
    # estimator names have one check and one wording (core.jacobian.check_estimator_names)
    with pytest.raises(InvalidInputError) as err:
        run_control_study(estimators=("constant", "newton"))
    assert str(err.value) == (
        "estimators: expected one of 'constant', 'eq3', 'rls', 'kalman', 'broyden', "
        "'constant_fit', got 'newton'"
    )
    with pytest.raises(InvalidInputError) as err:
        run_control_study(estimators=())
    assert str(err.value) == "estimators: expected at least one estimator, got none"
    with pytest.raises(InvalidInputError) as err:
        run_control_study(estimators=("rls", "rls"))
    assert str(err.value) == "estimators: each estimator once, got rls, rls"
    with pytest.raises(InvalidInputError, match=r"^estimator: expected one of .*, got 'x'$"):
        make_estimator("x", np.eye(3))
