"""The gland, its biopsy sites, and the needle-guide aiming."""

from __future__ import annotations

import re

import numpy as np
import pytest

from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.sim.anatomy import NeedleGuide, aim_probe, make_prostate
from fulcrum_analysis.sim.tissue import DriftingRest, Support, TissueModel
from fulcrum_analysis.sites import SYSTEMATIC_SITES

CENTRE = np.array([1.0, 268.0, 23.0])


def model() -> TissueModel:
    drift = DriftingRest(rest0_mm=[0.0, 0.0], relax_mm=[4.0, -3.0], relax_tau_s=100.0)
    return TissueModel(
        (
            Support(170.0, drift, [[1.2, 0.2], [0.2, 0.5]], 10.0),
            Support(210.0, [0.5, 0.0], np.diag([0.2, 0.6]), 6.0),
        ),
        250.0,
    )


@pytest.mark.parametrize("seed", range(12))
def test_every_site_is_inside_the_gland(seed: int) -> None:
    rng = np.random.default_rng(seed)
    prostate = make_prostate(rng, centre_mm=CENTRE)
    assert prostate.labels == (*SYSTEMATIC_SITES, "T1", "T2", "T3")
    assert prostate.contains(prostate.site_array_mm).all()
    lo, hi = np.array([20, 17, 14]), np.array([26, 22, 19])
    assert ((prostate.semi_axes_mm >= lo) & (prostate.semi_axes_mm <= hi)).all()
    # the mesh is closed and close to the ellipsoid it approximates
    mesh = prostate.mesh()
    assert mesh.is_watertight
    ellipsoid = 4 / 3 * np.pi * np.prod(prostate.semi_axes_mm)
    assert 0.97 * ellipsoid < mesh.volume < ellipsoid
    # points just outside the ellipsoid along each axis are outside the mesh
    outside = CENTRE + np.diag(1.02 * prostate.semi_axes_mm)
    assert not prostate.contains(outside).any()


def test_sites_follow_the_sextant_scheme() -> None:
    prostate = make_prostate(np.random.default_rng(4), centre_mm=CENTRE)
    q = {s: (p - CENTRE) / prostate.semi_axes_mm for s, p in prostate.sites_mm.items()}
    for s in SYSTEMATIC_SITES:
        side, _zone, lat = s
        assert (q[s][0] < 0) == (side == "R")  # +x is the patient's left
        assert q[s][2] < 0  # posterior (peripheral) zone, toward the rectum
        other = s[:2] + ("M" if lat == "L" else "L")
        assert (abs(q[s][0]) > abs(q[other][0])) == (lat == "L")
    for side in "RL":
        for lat in "LM":
            ys = [q[f"{side}{zone}{lat}"][1] for zone in "BMA"]
            assert ys[0] > ys[1] > ys[2]  # base cranial (deeper) of mid, mid of apex
    for k in (1, 2, 3):
        d = np.linalg.norm(prostate.sites_mm[f"T{k}"] - prostate.lesion_centre_mm)
        assert d == pytest.approx(0.6 * prostate.lesion_radius_mm)
        assert 3.0 <= prostate.lesion_radius_mm <= 5.0


def test_same_rng_same_gland_other_rng_other_gland() -> None:
    a = make_prostate(np.random.default_rng(7), centre_mm=CENTRE)
    b = make_prostate(np.random.default_rng(7), centre_mm=CENTRE)
    c = make_prostate(np.random.default_rng(8), centre_mm=CENTRE)
    np.testing.assert_array_equal(a.site_array_mm, b.site_array_mm)
    assert np.abs(a.site_array_mm - c.site_array_mm).max() > 0.1


def test_the_needle_guide_reaches_every_site() -> None:
    tissue = model()
    prostate = make_prostate(np.random.default_rng(1), centre_mm=CENTRE)
    guide = NeedleGuide(angle_rad=np.deg2rad(35.0), tilt_gain=0.4)
    t = np.linspace(0.0, 600.0, len(prostate.labels))
    shift = np.column_stack([np.linspace(0, 6, t.size), np.linspace(0, -4, t.size)])
    cfg = aim_probe(tissue, prostate.site_array_mm, t, guide, shift_mm=shift)
    # the anatomy moved: the targets are the displaced sites
    np.testing.assert_allclose(cfg.site_mm[:, [0, 2]] - prostate.site_array_mm[:, [0, 2]], shift)
    np.testing.assert_allclose(cfg.site_mm[:, 1], prostate.site_array_mm[:, 1])
    # the configuration is the tissue's own equilibrium ...
    np.testing.assert_allclose(tissue.tip(cfg.wrist_mm, t), cfg.tip_mm, atol=1e-8)
    np.testing.assert_allclose(tissue.axis(cfg.wrist_mm, t), cfg.axis, atol=1e-10)
    # ... from which the needle, at the guide's angle, hits the site
    hit = cfg.tip_mm + cfg.needle_depth_mm[:, None] * cfg.needle_direction
    np.testing.assert_allclose(hit, cfg.site_mm, atol=1e-9)
    angle = np.arccos(np.einsum("ka,ka->k", cfg.needle_direction, cfg.axis))
    np.testing.assert_allclose(angle, guide.angle_rad, atol=1e-9)
    assert (cfg.needle_depth_mm > 5.0).all() and (cfg.needle_depth_mm < 80.0).all()
    # the urologist tilts the tip toward the site: left sites are reached from further left
    left = [i for i, s in enumerate(prostate.labels) if s.startswith("L")]
    right = [i for i, s in enumerate(prostate.labels) if s.startswith("R")]
    assert (cfg.tip_mm[left, 0] - shift[left, 0]).min() > (
        cfg.tip_mm[right, 0] - shift[right, 0]
    ).max()


def test_anatomy_errors_name_the_parameter() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(
        SimulationError,
        match=re.escape("semi_axes_mm: expected 3 lengths > 0 mm, got [20.0, -1.0, 15.0]"),
    ):
        make_prostate(rng, centre_mm=CENTRE, semi_axes_mm=[20.0, -1.0, 15.0])
    with pytest.raises(SimulationError, match=r"fall outside the gland .* use a smaller"):
        make_prostate(rng, centre_mm=CENTRE, site_jitter=0.9)
    with pytest.raises(SimulationError, match=re.escape("expected an angle in (0, pi/2) rad")):
        NeedleGuide(angle_rad=2.0)
