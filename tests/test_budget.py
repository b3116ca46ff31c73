"""The kinematic error budget: first order against Monte Carlo through the perturbed robot."""

from __future__ import annotations

import numpy as np
import pytest

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.core.budget import kinematic_budget, lever_errors
from fulcrum_analysis.core.kinematics import KinematicChain
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.session import Session
from fulcrum_analysis.sim.cohort import simulate_patient
from fulcrum_analysis.sim.procedure import ProcedureParams
from fulcrum_analysis.sim.robot import free_wrist

WRIST = "wrist_yoke"


@pytest.fixture(scope="module")
def session() -> Session:
    return simulate_patient(1, 0, procedure=ProcedureParams(rate_hz=10.0))


def _sd(chain: KinematicChain) -> np.ndarray:
    """0.1 deg per encoder, 0.05 mm per prismatic offset, 0.2 mm per link length."""
    out = []
    for par in chain.parameters:
        if par.kind == "length":
            out.append(0.2)
        else:
            out.append(np.radians(0.1) if par.unit == "rad" else 0.05)
    return np.array(out)


def _eps(chain: KinematicChain, q: np.ndarray, sites: np.ndarray) -> tuple[np.ndarray, ...]:
    w, p = chain.forward_links(q, [WRIST, chain.tip_link])
    return lever_errors(w.position_mm, p.rotation[:, :, 2], p.position_mm, sites)


def test_budget_at_zero_is_the_analysis(session: Session) -> None:
    robot = free_wrist()
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    sites = session.event_indices()
    budget = kinematic_budget(robot.chain, q, _sd(robot.chain), sites, wrist_link=WRIST)
    analysis = analyze_session(session)
    np.testing.assert_allclose(budget.fulcrum_mm, analysis.fit.fulcrum_mm, atol=1e-6)
    for s, r in zip(budget.sites, analysis.sites, strict=True):
        np.testing.assert_allclose(s.error_mm, r.error_mm, atol=1e-6)
    assert 0 < budget.rms_kinematic_sd_mm < budget.mean_error_norm_mm


@pytest.mark.slow
def test_first_order_budget_matches_monte_carlo(session: Session) -> None:
    robot = free_wrist()
    chain = robot.chain
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    sites = session.event_indices()
    sd = _sd(chain)
    budget = kinematic_budget(chain, q, sd, sites, wrist_link=WRIST)
    a0, e0 = _eps(chain, q, sites)
    g = np.stack([s.sensitivity for s in budget.sites])  # (k, 3, p)
    rng = np.random.default_rng(12)
    draws = 300
    d_eps = np.empty((draws, sites.size, 3))
    d_a = np.empty((draws, 3))
    for d in range(draws):
        delta = rng.normal(0.0, sd)
        offsets = {
            p.joint: x for p, x in zip(chain.parameters, delta, strict=True) if p.kind == "offset"
        }
        lengths = {
            p.joint: x for p, x in zip(chain.parameters, delta, strict=True) if p.kind == "length"
        }
        moved, q_off = chain.perturbed(offsets, lengths)
        a, e = _eps(moved, q + q_off, sites)
        d_a[d], d_eps[d] = a - a0, e - e0
        # each draw: the linear prediction is the change, to second order in the (small) sd
        lin = g @ delta
        assert np.abs(d_eps[d] - lin).max() < 0.02 * np.abs(lin).max() + 1e-9
        lin_a = budget.fulcrum_sensitivity @ delta
        assert np.abs(d_a[d] - lin_a).max() < 0.02 * np.abs(lin_a).max() + 1e-9
    # and the spread over the draws is the predicted one (sampling error of 300 draws ~ 6 %)
    mc_sd = np.sqrt((d_eps**2).sum(axis=2).mean(axis=0))
    pred = np.array([s.kinematic_sd_mm for s in budget.sites])
    np.testing.assert_allclose(mc_sd, pred, rtol=0.2)
    np.testing.assert_allclose(
        np.sqrt(np.trace(np.cov(d_a.T))), np.sqrt(np.trace(budget.fulcrum_cov_mm2)), rtol=0.2
    )


def _noise_sd(chain: KinematicChain) -> np.ndarray:
    """Per-sample encoder noise: 0.1 deg per rotary joint, 0.05 mm per prismatic one."""
    return np.array(
        [0.0 if p.kind == "length" else np.radians(0.1) if p.unit == "rad" else 0.05
         for p in chain.parameters]
    )  # fmt: skip


@pytest.mark.slow
def test_encoder_noise_matches_monte_carlo_and_averages_down_in_a(session: Session) -> None:
    """Independent noise planted on every joint reading of every sample, 150 draws: the spread
    of eps at each site is the predicted one (a site's variance from 150 draws of about 3
    components has a relative sampling sd of about sqrt(2 / 450) = 7 %: 30 % allowed; pooled
    over the 15 sites about 2 %: 8 % allowed), and so is A's (dominated by one direction:
    sampling sd of its sd about 6 %, 25 % allowed). A's spread is a fraction of a site's: the
    fit averages the noise over every sample, a site's own reading does not. The noise also
    biases A (noisy axes, second order in the sd: about 0.5 mm here), which the first-order
    budget does not contain and says so; the spreads are compared about the draws' means."""
    robot = free_wrist()
    chain = robot.chain
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    sites = session.event_indices()
    noise = _noise_sd(chain)
    budget = kinematic_budget(chain, q, np.zeros(noise.size), sites, wrist_link=WRIST,
                              noise_sd=noise)  # fmt: skip
    a0, e0 = _eps(chain, q, sites)
    offsets = [i for i, p in enumerate(chain.parameters) if p.kind == "offset"]
    columns = [chain.joint_names.index(chain.parameters[i].joint) for i in offsets]
    rng = np.random.default_rng(31)
    draws = 150
    d_eps = np.empty((draws, sites.size, 3))
    d_a = np.empty((draws, 3))
    for d in range(draws):
        q_noisy = q.copy()
        for i, j in zip(offsets, columns, strict=True):
            q_noisy[:, j] += rng.normal(0.0, noise[i], q.shape[0])
        a, e = _eps(chain, q_noisy, sites)
        d_a[d], d_eps[d] = a - a0, e - e0
    mc = d_eps.var(axis=0, ddof=1).sum(axis=1)
    pred = np.array([s.encoder_noise_sd_mm**2 for s in budget.sites])
    np.testing.assert_allclose(mc, pred, rtol=0.3)
    assert mc.sum() == pytest.approx(pred.sum(), rel=0.08)
    a_sd = np.sqrt(np.trace(budget.fulcrum_noise_cov_mm2))
    assert np.sqrt(np.trace(np.cov(d_a.T))) == pytest.approx(a_sd, rel=0.25)
    np.testing.assert_allclose(budget.fulcrum_cov_mm2, budget.fulcrum_noise_cov_mm2)
    assert a_sd < 0.2 * budget.rms_encoder_noise_sd_mm
    # no constant part here: the total is the noise's part, and |eps|'s sd its projection
    for s in budget.sites:
        assert s.parameter_sd_mm == 0.0
        assert s.kinematic_sd_mm == pytest.approx(s.encoder_noise_sd_mm)
        e = s.error_mm / s.error_norm_mm
        assert s.kinematic_norm_sd_mm == pytest.approx(np.sqrt(e @ s.noise_cov_mm2 @ e))


def test_a_rigid_motion_of_the_base_leaves_eps_alone(session: Session) -> None:
    """An offset of the column's yaw turns every pose about the same axis: A turns with the
    lines and |eps| does not change to first order; the budget says so."""
    robot = free_wrist()
    chain = robot.chain
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    sd = np.array(
        [1.0 if (p.joint, p.kind) == ("column_yaw", "offset") else 0.0 for p in chain.parameters]
    )
    budget = kinematic_budget(chain, q, sd, session.event_indices(), wrist_link=WRIST)
    for s in budget.sites:
        assert s.kinematic_norm_sd_mm < 1e-9 * max(1.0, s.kinematic_sd_mm)


def test_budget_refuses_bad_sd(session: Session) -> None:
    robot = free_wrist()
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    with pytest.raises(InvalidInputError) as err:
        kinematic_budget(robot.chain, q, np.ones(3), [0], wrist_link=WRIST)
    assert str(err.value) == (
        "sd has shape (3,): expected 12 finite values >= 0, one per kinematic parameter of the "
        "chain"
    )
    with pytest.raises(InvalidInputError) as err:
        kinematic_budget(robot.chain, q, np.zeros(12), [0], wrist_link=WRIST, noise_sd=np.ones(12))
    assert str(err.value) == "noise_sd: encoder noise applies to joint offsets, not lengths"


# -- the --kinematic-sd file and a session's budget ----------------------------------------------


def test_kinematic_sd_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from fulcrum_analysis.io.robot import read_encoder_noise_sd, read_kinematic_sd

    chain = free_wrist().chain
    yaml_file = tmp_path / "sd.yaml"
    yaml_file.write_text(
        "encoder_offset_sd_deg: 0.1\nlink_length_sd_mm: {'*': 0.2, probe_shaft: 0.5}\n"
    )
    sd = dict(
        zip(
            ((p.joint, p.kind) for p in chain.parameters),
            read_kinematic_sd(yaml_file, chain),
            strict=True,
        )
    )
    assert sd[("column_yaw", "offset")] == pytest.approx(np.radians(0.1))
    assert sd[("wrist_roll", "offset")] == pytest.approx(np.radians(0.1))
    assert sd[("lift", "offset")] == 0.0  # prismatic: not an encoder angle
    assert sd[("reach", "length")] == 0.2
    assert sd[("probe_shaft", "length")] == 0.5
    json_file = tmp_path / "sd.json"
    json_file.write_text('{"prismatic_offset_sd_mm": {"lift": 0.05}}')
    sd = read_kinematic_sd(json_file, chain)
    assert sd[
        [i for i, p in enumerate(chain.parameters) if p.joint == "lift" and p.kind == "offset"]
    ] == [0.05]
    assert np.count_nonzero(sd) == 1
    # the per-sample noise keys are read apart from the constants, on the offsets only
    noisy = tmp_path / "noise.yaml"
    noisy.write_text("encoder_offset_sd_deg: 0.1\n"
                     "encoder_noise_sd_deg: {'*': 0.05, wrist_roll: 0.2}\n"
                     "prismatic_noise_sd_mm: 0.01\n")  # fmt: skip
    constant = dict(zip(((p.joint, p.kind) for p in chain.parameters),
                        read_kinematic_sd(noisy, chain), strict=True))  # fmt: skip
    noise = dict(zip(((p.joint, p.kind) for p in chain.parameters),
                     read_encoder_noise_sd(noisy, chain), strict=True))  # fmt: skip
    assert constant[("wrist_roll", "offset")] == pytest.approx(np.radians(0.1))
    assert noise[("wrist_roll", "offset")] == pytest.approx(np.radians(0.2))
    assert noise[("column_yaw", "offset")] == pytest.approx(np.radians(0.05))
    assert noise[("lift", "offset")] == 0.01 and constant[("lift", "offset")] == 0.0
    assert all(v == 0.0 for (j, kind), v in noise.items() if kind == "length")
    keys = (
        "encoder_offset_sd_deg, prismatic_offset_sd_mm, link_length_sd_mm, "
        "encoder_noise_sd_deg, prismatic_noise_sd_mm"
    )
    rotary = "column_yaw, wrist_pitch, wrist_roll, wrist_yaw"
    for text, message in (
        ("link_lengths: 0.2", f"unknown key 'link_lengths'; expected {keys}"),
        (
            "encoder_offset_sd_deg: {lift: 0.1}",
            f"encoder_offset_sd_deg: joint 'lift' is not one it applies to on the chain ({rotary})",
        ),
        ("link_length_sd_mm: -1", "link_length_sd_mm: sd -1 must be >= 0"),
        ("link_length_sd_mm: big", "link_length_sd_mm: 'big' is not a number"),
        ("[1, 2]", f"expected a mapping with keys {keys}"),
    ):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text)
        with pytest.raises(InvalidInputError) as err:
            read_kinematic_sd(bad, chain)
        assert str(err.value) == f"{bad}: {message}"


def test_session_budget_from_a_joint_log(tmp_path, session: Session) -> None:  # type: ignore[no-untyped-def]
    from fulcrum_analysis.io import read_session, write_session
    from fulcrum_analysis.io.session_io import session_kinematic_budget
    from fulcrum_analysis.sim.robot import joint_log
    from tests.test_joint_logs import ROBOT

    path = tmp_path / "joints.mcap"
    write_session(session, path, joints=joint_log(session))
    loaded = read_session(path, options=ROBOT)
    sd_file = tmp_path / "sd.json"
    sd_file.write_text('{"encoder_offset_sd_deg": 0.1, "link_length_sd_mm": 0.2}')
    budget = session_kinematic_budget(loaded, ROBOT, sd_file)
    robot = free_wrist()
    q = robot.solve(session.wrist_mm, session.axis, session.tip_mm)
    ref = kinematic_budget(
        robot.chain,
        q,
        _sd(robot.chain)
        * (np.array([p.kind == "length" or p.unit == "rad" for p in robot.chain.parameters])),
        session.event_indices(),
        wrist_link=WRIST,
    )
    np.testing.assert_allclose(
        [s.kinematic_sd_mm for s in budget.sites], [s.kinematic_sd_mm for s in ref.sites], rtol=1e-9
    )
    doc = budget.to_json_dict([e.site for e in loaded.events])
    assert doc["sites"][0]["site"] == loaded.events[0].site
    assert doc["kinematic_share"] == pytest.approx(budget.kinematic_share)
