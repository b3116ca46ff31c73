r"""The prostate, its biopsy sites, and the probe configurations that reach them.

Frame: the robot base frame of :mod:`fulcrum_analysis.sim.tissue` (y the penetration axis, which is
the patient's cranio-caudal axis here: +y is cranial, toward the base of the gland; x left-right,
+x the patient's left; z antero-posterior, +z anterior). Lengths mm.

The gland
---------
An ellipsoid with semi-axes ``(a_x, a_y, a_z)`` = left-right, cranio-caudal, antero-posterior
(drawn per patient, about 20-26, 17-22 and 14-19 mm), centred at ``centre_mm``: in front of
(anterior to, +z) the rectum, a little cranial of the probe tip. Its surface is a trimesh
icosphere scaled to those semi-axes (642 vertices: the mesh is inscribed in the true ellipsoid,
within 1 % of each semi-axis), and "inside the gland" means inside that closed mesh
(``trimesh.Trimesh.contains``).

The sites
---------
The 12 systematic cores sample the posterior (peripheral) zone, where cancers mostly arise: in
the gland's normalised coordinates ``q = (p - centre) / semi_axes``, side ``R``/``L`` at
``q_x = -/+ 0.55`` (lateral) or ``-/+ 0.22`` (medial), zone base/mid/apex at ``q_y = +0.45, 0,
-0.45`` and ``q_z = -0.35`` (toward the rectum), each jittered by up to 0.04 per patient. The
lesion is a ball of radius 3-5 mm whose centre is drawn uniformly in the part of the gland at
normalised radius <= 0.5; the targeted cores ``T1..T3`` lie in the lesion, at 0.6 of its radius
from its centre (120 degrees apart about the probe's direction). Every site is checked to lie
inside the mesh.

The needle guide
----------------
A simple model of the guide of an end-fire probe: the needle leaves the probe at the tip ``T``,
along a direction at a fixed angle ``alpha`` (default 35 deg) from the probe axis ``u``, on the side
the probe's roll turns it to:

.. math::  n = \cos\alpha\, u + \sin\alpha\, v, \qquad v \perp u,\ |v| = 1,

and reaches the site ``S = T + \ell n`` at needle depth ``\ell``. The roll about the axis is free
(it does not change the axis line, hence not the fulcrum), so ``v`` is whatever points the guide at
``S``. To aim, the urologist tilts the probe toward the site (the tip's lateral position is the
rectal axis plus ``tilt_gain`` times the site's lateral offset from it, pressing the rectal wall
that way) and slides it in or out until ``S`` lies on the needle cone:
the component of ``S - T`` along ``u`` equals ``rho / tan(alpha)``, ``rho`` its distance from the
axis. The wrist position that puts the tip there follows from the tissue model
(:meth:`~fulcrum_analysis.sim.tissue.TissueModel.inverse`) at the moment of the core, so aiming
compensates whatever the tissue did so far (the urologist aims on the ultrasound image). When the
patient moves, the rectum and the gland move together: :func:`aim_probe` takes that lateral
displacement (``shift_mm``) and aims at the displaced sites from the displaced rectal axis.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import SimulationError
from fulcrum_analysis.sim.tissue import TissueModel
from fulcrum_analysis.sites import SYSTEMATIC_SITES

__all__ = [
    "SITE_NORMALISED",
    "NeedleGuide",
    "ProbeConfiguration",
    "Prostate",
    "aim_probe",
    "make_prostate",
]

FloatArray = npt.NDArray[np.float64]

_SIDE_X = {"R": -1.0, "L": 1.0}
_LAT_X = {"L": 0.55, "M": 0.22}
_ZONE_Y = {"B": 0.45, "M": 0.0, "A": -0.45}
_POSTERIOR_Z = -0.35

#: Normalised position (in units of the semi-axes, from the centre) of each systematic site.
SITE_NORMALISED: Mapping[str, tuple[float, float, float]] = MappingProxyType(
    {
        label: (_SIDE_X[label[0]] * _LAT_X[label[2]], _ZONE_Y[label[1]], _POSTERIOR_Z)
        for label in SYSTEMATIC_SITES
    }
)


@dataclass(frozen=True, eq=False)
class Prostate:
    """One patient's gland and biopsy sites.

    Attributes
    ----------
    centre_mm : (3,) float
        Centre of the ellipsoid, base frame, mm.
    semi_axes_mm : (3,) float
        Semi-axes along x (left-right), y (cranio-caudal), z (antero-posterior), mm.
    lesion_centre_mm : (3,) float
        Centre of the MRI lesion, mm.
    lesion_radius_mm : float
        Its radius, mm.
    sites_mm : mapping of str to (3,) float
        Every core's target, by site label (12 systematic then ``T1..T3``), mm.
    """

    centre_mm: FloatArray
    semi_axes_mm: FloatArray
    lesion_centre_mm: FloatArray
    lesion_radius_mm: float
    sites_mm: Mapping[str, FloatArray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("centre_mm", "semi_axes_mm", "lesion_centre_mm"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        sites = {}
        for label, p in self.sites_mm.items():
            arr = np.array(p, dtype=np.float64)
            arr.setflags(write=False)
            sites[label] = arr
        object.__setattr__(self, "sites_mm", MappingProxyType(sites))

    @property
    def labels(self) -> tuple[str, ...]:
        """Site labels in the order the cores are taken."""
        return tuple(self.sites_mm)

    @property
    def site_array_mm(self) -> FloatArray:
        """(k, 3) site targets in core order, mm."""
        return np.array([self.sites_mm[s] for s in self.labels])

    def mesh(self, subdivisions: int = 3) -> Any:
        """The gland's surface as a closed ``trimesh.Trimesh`` (scaled icosphere), mm."""
        import trimesh  # only the anatomy needs it; keep ``import fulcrum_analysis.sim`` light

        sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
        sphere.apply_scale(self.semi_axes_mm)
        sphere.apply_translation(self.centre_mm)
        return sphere

    def contains(self, points_mm: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Whether each point ((k, 3) mm) is inside the gland's mesh: (k,) bool."""
        pts = np.atleast_2d(np.asarray(points_mm, dtype=np.float64))
        return np.asarray(self.mesh().contains(pts), dtype=bool)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able parameters (for the session metadata)."""
        return {
            "centre_mm": self.centre_mm.tolist(),
            "semi_axes_mm": self.semi_axes_mm.tolist(),
            "lesion_centre_mm": self.lesion_centre_mm.tolist(),
            "lesion_radius_mm": float(self.lesion_radius_mm),
            "sites_mm": {k: v.tolist() for k, v in self.sites_mm.items()},
        }


def make_prostate(
    rng: np.random.Generator,
    *,
    centre_mm: npt.ArrayLike,
    semi_axes_mm: npt.ArrayLike | None = None,
    n_targeted: int = 3,
    site_jitter: float = 0.04,
) -> Prostate:
    """Draw one patient's gland, lesion and sites.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the patient's variability.
    centre_mm : (3,) float
        Centre of the gland, mm.
    semi_axes_mm : (3,) float, optional
        Semi-axes (x, y, z), mm. Default: drawn uniformly in 20-26, 17-22 and 14-19 mm.
    n_targeted : int
        Number of targeted cores in the lesion (``T1..``).
    site_jitter : float
        Largest per-patient shift of a systematic site, in units of the semi-axes.

    Returns
    -------
    Prostate
        With every site inside the mesh.

    Raises
    ------
    SimulationError
        A site would fall outside the gland (bad semi-axes or jitter).
    """
    if semi_axes_mm is None:
        semi = np.array([rng.uniform(20, 26), rng.uniform(17, 22), rng.uniform(14, 19)])
    else:
        semi = np.asarray(semi_axes_mm, dtype=np.float64)
    if semi.shape != (3,) or not (semi > 0).all():
        raise SimulationError(f"semi_axes_mm: expected 3 lengths > 0 mm, got {semi.tolist()}")
    centre = np.asarray(centre_mm, dtype=np.float64)
    norm = np.array([SITE_NORMALISED[s] for s in SYSTEMATIC_SITES])
    norm = norm + rng.uniform(-site_jitter, site_jitter, norm.shape)
    sites = {s: centre + semi * q for s, q in zip(SYSTEMATIC_SITES, norm, strict=True)}
    # lesion: uniform in the ellipsoid of normalised radius 0.5 (rejection-free: radius ~ u^(1/3))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    q_lesion = 0.5 * rng.uniform() ** (1.0 / 3.0) * direction
    lesion_centre = centre + semi * q_lesion
    lesion_radius = float(rng.uniform(3.0, 5.0))
    phase = rng.uniform(0, 2 * np.pi)
    for k in range(n_targeted):
        ang = phase + 2 * np.pi * k / max(n_targeted, 1)
        offset = 0.6 * lesion_radius * np.array([np.cos(ang), 0.0, np.sin(ang)])
        sites[f"T{k + 1}"] = lesion_centre + offset
    prostate = Prostate(centre, semi, lesion_centre, lesion_radius, sites)
    inside = prostate.contains(prostate.site_array_mm)
    if not inside.all():
        bad = [s for s, ok in zip(prostate.labels, inside, strict=True) if not ok]
        raise SimulationError(
            f"make_prostate: sites {bad} fall outside the gland of semi-axes "
            f"{semi.round(2).tolist()} mm; use a smaller site_jitter"
        )
    return prostate


@dataclass(frozen=True)
class NeedleGuide:
    """The needle guide and how the urologist aims it (see the module docstring).

    Parameters
    ----------
    angle_rad : float
        Angle between the needle and the probe axis, rad (0 < angle < pi/2).
    tilt_gain : float
        Fraction of the site's lateral offset from the rectal axis by which the tip is moved
        toward it (0: the tip stays on the rectal axis; 1: the tip under the site).
    rectal_axis_mm : (2,) float
        Lateral (x, z) position of the rectal axis, mm.
    """

    angle_rad: float = float(np.deg2rad(35.0))
    tilt_gain: float = 0.4
    rectal_axis_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not 0 < self.angle_rad < np.pi / 2:
            raise SimulationError(
                f"NeedleGuide.angle_rad: expected an angle in (0, pi/2) rad, got {self.angle_rad}"
            )


@dataclass(frozen=True, eq=False)
class ProbeConfiguration:
    """The probe configurations from which the needle reaches each of k sites.

    Attributes
    ----------
    site_mm : (k, 3) float
        Where each site was when its core was aimed (the anatomy may have moved), mm.
    wrist_mm : (k, 3) float
        Wrist centre W, mm.
    axis : (k, 3) float
        Unit probe axis.
    tip_mm : (k, 3) float
        Tip T (the needle's exit), mm.
    needle_direction : (k, 3) float
        Unit needle direction n.
    needle_depth_mm : (k,) float
        Distance from T to the site along n, mm.
    """

    site_mm: FloatArray
    wrist_mm: FloatArray
    axis: FloatArray
    tip_mm: FloatArray
    needle_direction: FloatArray
    needle_depth_mm: FloatArray


def aim_probe(
    model: TissueModel,
    sites_mm: npt.ArrayLike,
    t_s: npt.ArrayLike | float,
    guide: NeedleGuide,
    *,
    shift_mm: npt.ArrayLike | None = None,
    iterations: int = 30,
    tol_rad: float = 1e-10,
) -> ProbeConfiguration:
    """Find, for each site, the wrist position from which the needle guide reaches it.

    Parameters
    ----------
    model : TissueModel
        The tissue holding the probe.
    sites_mm : (k, 3) float
        Site targets, mm.
    t_s : float or (k,) float
        When each core is aimed, s (the tissue drifts).
    guide : NeedleGuide
        Needle-guide geometry and aiming rule.
    shift_mm : (k, 2) float, optional
        Lateral (x, z) displacement of the anatomy (rectum and gland together, e.g. the patient
        moved) at the time of each core, mm: added to the sites and to the rectal axis.
    iterations : int
        Largest number of fixed-point passes (the axis depends on where the tip is put).
    tol_rad : float
        Stop when the needle's angle to the axis is within this of ``guide.angle_rad``.

    Returns
    -------
    ProbeConfiguration

    Raises
    ------
    SimulationError
        The aiming did not converge (a site out of the probe's reach).
    """
    sites = np.array(np.atleast_2d(np.asarray(sites_mm, dtype=np.float64)))
    k = sites.shape[0]
    t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), (k,)).copy()
    rect = np.broadcast_to(np.asarray(guide.rectal_axis_mm, dtype=np.float64), (k, 2)).copy()
    if shift_mm is not None:
        shift = np.broadcast_to(np.asarray(shift_mm, dtype=np.float64), (k, 2))
        sites[:, [0, 2]] += shift
        rect += shift
    tan_a = np.tan(guide.angle_rad)
    # tip laterally between the rectal axis and the site; start with the probe along y
    lateral = rect + guide.tilt_gain * (sites[:, [0, 2]] - rect)
    u = np.tile([0.0, 1.0, 0.0], (k, 1))
    tip = np.column_stack([lateral[:, 0], sites[:, 1], lateral[:, 1]])
    wrist = None
    err = np.inf
    for _ in range(iterations):
        # slide the tip along the current axis until the site lies on the needle cone
        rel = sites - tip
        along = np.einsum("ka,ka->k", rel, u)
        rho = np.linalg.norm(rel - along[:, None] * u, axis=1)
        tip = tip + (along - rho / tan_a)[:, None] * u
        wrist = model.inverse(tip, t, wrist_guess_mm=wrist)
        u_new = model.axis(wrist, t)
        rel = sites - tip
        cosang = np.einsum("ka,ka->k", rel, u_new) / np.linalg.norm(rel, axis=1)
        err = float(np.abs(np.arccos(np.clip(cosang, -1, 1)) - guide.angle_rad).max())
        u = u_new
        if err < tol_rad:
            break
    if wrist is None or err >= tol_rad:
        raise SimulationError(
            f"aim_probe: the needle guide does not reach every site after {iterations} passes "
            f"(worst angle error {err:.3g} rad); are the sites within reach of the probe?"
        )
    rel = sites - tip
    depth = np.linalg.norm(rel, axis=1)
    return ProbeConfiguration(
        site_mm=sites,
        wrist_mm=wrist,
        axis=u,
        tip_mm=tip,
        needle_direction=rel / depth[:, None],
        needle_depth_mm=depth,
    )
