r"""A rigid probe held by compliant tissue supports: the plant of every simulation.

Robot base frame (y the penetration axis), mm, s, N. The probe ``p(s) = W + s u`` is held by
``k`` supports, each pushing it back toward a drifting rest point with an anisotropic, stiffening
lateral force; the free wrist transmits no moment, so the slopes of the axis solve
``sum_j h_j g_j(d_j) K_j d_j = 0`` (a strictly convex energy: one equilibrium), and
:meth:`TissueModel.jacobian` gives ``dT/dW`` by implicit differentiation. The model, its
simplifications, why a fixed fulcrum is wrong for it and the local map are derived in the
documentation, :doc:`/models/plant` (``docs/models/plant.rst``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.errors import SimulationError

__all__ = [
    "DriftingRest",
    "Equilibrium",
    "Support",
    "TissueModel",
]

FloatArray = npt.NDArray[np.float64]
RestFunction = Callable[[FloatArray], FloatArray]

#: Newton on the moment equations stops when every slope step is below this (rad-ish, 1e-13
#: in slope is ~2.5e-11 mm at the tip of a 250 mm probe).
_SLOPE_TOL = 1e-13
_MAX_NEWTON = 60
#: Longest wrist step of one Newton iteration of :meth:`TissueModel.inverse`, mm.
_MAX_INVERSE_STEP_MM = 20.0


def _readonly(a: npt.ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(a, dtype=np.float64, copy=True)
    if arr.shape != shape:
        raise SimulationError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise SimulationError(f"{name}: expected finite numbers, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class DriftingRest:
    """A rest point that moves slowly over the session (picklable, so cohorts can use processes).

    .. math::  r(t) = r_0 + \\Delta_{relax}(1 - e^{-t/\\tau})
               + \\sum_k a_k \\sin(2\\pi t / P_k + \\varphi_k)
               + \\sum_l \\delta_l\\, \\tfrac12 \\big(1 + \\tanh((t - t_l)/w_l)\\big)

    tissue relaxation toward a new rest position, slow sway (breathing, muscle tone) and smooth
    shifts (the patient moves on the bed).

    Parameters
    ----------
    rest0_mm : (2,) float
        Rest point (x, z) at t = 0, mm.
    relax_mm : (2,) float
        Total relaxation displacement, mm.
    relax_tau_s : float
        Relaxation time constant, s (> 0).
    sway_amplitude_mm : (k, 2) float
        Amplitudes of the slow sinusoids, mm.
    sway_period_s : (k,) float
        Their periods, s (> 0).
    sway_phase_rad : (k,) float
        Their phases, rad.
    shift_mm : (l, 2) float
        Displacements of the smooth shifts, mm.
    shift_t_s : (l,) float
        Their mid times, s.
    shift_width_s : (l,) float
        Their time scales, s (> 0).
    """

    rest0_mm: npt.ArrayLike
    relax_mm: npt.ArrayLike = field(default_factory=lambda: np.zeros(2))
    relax_tau_s: float = 300.0
    sway_amplitude_mm: npt.ArrayLike = field(default_factory=lambda: np.zeros((0, 2)))
    sway_period_s: npt.ArrayLike = field(default_factory=lambda: np.zeros(0))
    sway_phase_rad: npt.ArrayLike = field(default_factory=lambda: np.zeros(0))
    shift_mm: npt.ArrayLike = field(default_factory=lambda: np.zeros((0, 2)))
    shift_t_s: npt.ArrayLike = field(default_factory=lambda: np.zeros(0))
    shift_width_s: npt.ArrayLike = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "rest0_mm", _readonly(self.rest0_mm, (2,), "DriftingRest.rest0_mm"))
        set_(self, "relax_mm", _readonly(self.relax_mm, (2,), "DriftingRest.relax_mm"))
        k = np.shape(self.sway_period_s)[0] if np.ndim(self.sway_period_s) == 1 else -1
        set_(
            self,
            "sway_amplitude_mm",
            _readonly(self.sway_amplitude_mm, (k, 2), "DriftingRest.sway_amplitude_mm"),
        )
        set_(
            self, "sway_period_s", _readonly(self.sway_period_s, (k,), "DriftingRest.sway_period_s")
        )
        set_(
            self,
            "sway_phase_rad",
            _readonly(self.sway_phase_rad, (k,), "DriftingRest.sway_phase_rad"),
        )
        n_shift = np.shape(self.shift_t_s)[0] if np.ndim(self.shift_t_s) == 1 else -1
        set_(self, "shift_mm", _readonly(self.shift_mm, (n_shift, 2), "DriftingRest.shift_mm"))
        set_(self, "shift_t_s", _readonly(self.shift_t_s, (n_shift,), "DriftingRest.shift_t_s"))
        set_(
            self,
            "shift_width_s",
            _readonly(self.shift_width_s, (n_shift,), "DriftingRest.shift_width_s"),
        )
        if not self.relax_tau_s > 0:
            raise SimulationError(
                f"DriftingRest.relax_tau_s: expected > 0 s, got {self.relax_tau_s}"
            )
        if (np.asarray(self.sway_period_s) <= 0).any() or (
            np.asarray(self.shift_width_s) <= 0
        ).any():
            raise SimulationError("DriftingRest: sway periods and shift widths must be > 0 s")

    def __call__(self, t_s: FloatArray) -> FloatArray:
        """Rest point at times ``t_s`` ((n,) s) as an (n, 2) array, mm."""
        t = np.asarray(t_s, dtype=np.float64)[:, None]
        a = np.asarray  # the fields are read-only float arrays once constructed
        r = a(self.rest0_mm) + a(self.relax_mm) * (1.0 - np.exp(-t / self.relax_tau_s))
        periods = a(self.sway_period_s)
        if periods.size:
            phase = 2.0 * np.pi * t / periods + a(self.sway_phase_rad)  # (n, k)
            r = r + np.sin(phase) @ a(self.sway_amplitude_mm)
        shift_t = a(self.shift_t_s)
        if shift_t.size:
            step = 0.5 * (1.0 + np.tanh((t - shift_t) / a(self.shift_width_s)))  # (n, l)
            r = r + step @ a(self.shift_mm)
        return np.asarray(r, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able parameters (for the session metadata)."""
        return {
            "rest0_mm": np.asarray(self.rest0_mm).tolist(),
            "relax_mm": np.asarray(self.relax_mm).tolist(),
            "relax_tau_s": float(self.relax_tau_s),
            "sway_amplitude_mm": np.asarray(self.sway_amplitude_mm).tolist(),
            "sway_period_s": np.asarray(self.sway_period_s).tolist(),
            "sway_phase_rad": np.asarray(self.sway_phase_rad).tolist(),
            "shift_mm": np.asarray(self.shift_mm).tolist(),
            "shift_t_s": np.asarray(self.shift_t_s).tolist(),
            "shift_width_s": np.asarray(self.shift_width_s).tolist(),
        }


@dataclass(frozen=True, eq=False)
class Support:
    """One compliant support of the probe (anal canal, rectal wall, foam block...).

    Parameters
    ----------
    y_mm : float
        Depth of the support's plane ``y = y_mm`` in the base frame, mm.
    rest_mm : (2,) float or callable
        Rest point (x, z) in that plane, mm; or a function of ``t_s`` ((n,) s) returning (n, 2) mm
        (e.g. :class:`DriftingRest`) for a rest point that drifts.
    stiffness_n_per_mm : (2, 2) float
        Symmetric positive definite lateral stiffness ``K`` (x, z), N/mm. ``diag(kx, kz)`` for an
        anisotropic support along the axes; any rotation ``R diag R^T`` otherwise.
    stiffening_mm : float or None
        Stiffening length ``d0``, mm: the stiffness doubles at a deflection of about ``d0``.
        ``None``: linear tissue.
    """

    y_mm: float
    rest_mm: npt.ArrayLike | RestFunction
    stiffness_n_per_mm: npt.ArrayLike
    stiffening_mm: float | None = None

    def __post_init__(self) -> None:
        if not np.isfinite(self.y_mm):
            raise SimulationError(f"Support.y_mm: expected a finite depth in mm, got {self.y_mm}")
        object.__setattr__(self, "y_mm", float(self.y_mm))
        if not callable(self.rest_mm):
            object.__setattr__(self, "rest_mm", _readonly(self.rest_mm, (2,), "Support.rest_mm"))
        k = _readonly(self.stiffness_n_per_mm, (2, 2), "Support.stiffness_n_per_mm")
        if not np.allclose(k, k.T, rtol=1e-12, atol=1e-12):
            raise SimulationError(
                f"Support.stiffness_n_per_mm: expected a symmetric 2x2 matrix, got {k.tolist()}"
            )
        if np.linalg.eigvalsh(k).min() <= 0:
            raise SimulationError(
                "Support.stiffness_n_per_mm: expected a positive definite matrix (both "
                f"eigenvalues > 0 N/mm), got eigenvalues {np.linalg.eigvalsh(k).tolist()}"
            )
        object.__setattr__(self, "stiffness_n_per_mm", k)
        if self.stiffening_mm is not None:
            if not (np.isfinite(self.stiffening_mm) and self.stiffening_mm > 0):
                raise SimulationError(
                    f"Support.stiffening_mm: expected a length > 0 mm or None, "
                    f"got {self.stiffening_mm}"
                )
            object.__setattr__(self, "stiffening_mm", float(self.stiffening_mm))

    @property
    def drifts(self) -> bool:
        """Whether the rest point depends on time."""
        return callable(self.rest_mm)

    def rest_at(self, t_s: FloatArray) -> FloatArray:
        """(n, 2) rest point at times ``t_s`` ((n,) s), mm."""
        t = np.asarray(t_s, dtype=np.float64)
        if callable(self.rest_mm):
            r = np.asarray(self.rest_mm(t), dtype=np.float64)
            if r.shape != (t.shape[0], 2):
                raise SimulationError(
                    f"Support.rest_mm: the rest function returned shape {r.shape} for "
                    f"{t.shape[0]} times, expected ({t.shape[0]}, 2)"
                )
            return r
        return np.broadcast_to(self.rest_mm, (t.shape[0], 2))

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able parameters (for the session metadata)."""
        rest: Any
        if isinstance(self.rest_mm, DriftingRest):
            rest = {"drifting": self.rest_mm.to_dict()}
        elif callable(self.rest_mm):
            rest = {"callable": repr(self.rest_mm)}
        else:
            rest = np.asarray(self.rest_mm).tolist()
        return {
            "y_mm": self.y_mm,
            "rest_mm": rest,
            "stiffness_n_per_mm": np.asarray(self.stiffness_n_per_mm).tolist(),
            "stiffening_mm": self.stiffening_mm,
        }


@fill_doc
@dataclass(frozen=True, eq=False)
class Equilibrium:
    """The probe's equilibrium for n wrist positions.

    Attributes
    ----------
    slopes : (n, 2) float
        ``(u_x/u_y, u_z/u_y)``.
    %(unit_axis)s
    tip_mm : (n, 3) float
        Tip ``T = W + L u``, mm.
    fulcrum_mm : (n, 3) float
        True instantaneous fulcrum: the axis point in the plane of ``supports[0]``, mm.
    crossing_mm : (n, k, 2) float
        Lateral point (x, z) where the axis crosses each support's plane, mm.
    deflection_mm : (n, k, 2) float
        Crossing minus rest point per support, mm.
    force_n : (n, k, 2) float
        Lateral force of each support on the probe, N.
    moment_residual_nmm : (n,) float
        Norm of the remaining moment about the wrist, N mm (~0).
    """

    slopes: FloatArray
    axis: FloatArray
    tip_mm: FloatArray
    fulcrum_mm: FloatArray
    crossing_mm: FloatArray
    deflection_mm: FloatArray
    force_n: FloatArray
    moment_residual_nmm: FloatArray


def _as_points(
    wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float
) -> tuple[FloatArray, FloatArray, bool]:
    w = np.asarray(wrist_mm, dtype=np.float64)
    single = w.ndim == 1
    w2 = np.atleast_2d(w)
    if w2.ndim != 2 or w2.shape[1] != 3:
        raise SimulationError(f"wrist_mm: expected shape (3,) or (n, 3), got {w.shape}")
    n = w2.shape[0]
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim == 0:
        t = np.full(n, float(t))
    if t.shape != (n,):
        raise SimulationError(f"t_s: expected a scalar or shape ({n},), got {t.shape}")
    if not (np.isfinite(w2).all() and np.isfinite(t).all()):
        raise SimulationError("wrist_mm / t_s: expected finite numbers, found NaN or Inf")
    return w2, t, single


@fill_doc
@dataclass(frozen=True, eq=False)
class TissueModel:
    """A rigid probe of length ``probe_length_mm`` held by ``supports`` (see the module docstring).

    Parameters
    ----------
    supports : tuple of Support
        ``supports[0]`` is the anal canal: its plane defines the true fulcrum.
    %(probe_length_mm)s
    """

    supports: tuple[Support, ...]
    probe_length_mm: float = 250.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "supports", tuple(self.supports))
        if not self.supports:
            raise SimulationError("TissueModel.supports: expected at least one support, got none")
        if not (np.isfinite(self.probe_length_mm) and self.probe_length_mm > 0):
            raise SimulationError(
                f"TissueModel.probe_length_mm: expected a length > 0 mm, got {self.probe_length_mm}"
            )

    # -- the equilibrium ------------------------------------------------------------------

    def _parts(
        self, w: FloatArray, t: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Depths h (n,k), offsets a = W_xz - r (n,k,2), K (k,2,2), kbar*d0^2 (k,) (inf: linear)."""
        y = np.array([s.y_mm for s in self.supports])
        h = y[None, :] - w[:, 1:2]
        if (h <= 0).any():
            i, j = np.argwhere(h <= 0)[0]
            raise SimulationError(
                f"wrist_mm: sample {i} has the wrist at y = {w[i, 1]:.3f} mm, at or beyond "
                f"support {j} (y = {y[j]:.3f} mm); every support must lie in front of the wrist"
            )
        rest = np.stack([s.rest_at(t) for s in self.supports], axis=1)  # (n, k, 2)
        a = w[:, None, [0, 2]] - rest
        k = np.stack([np.asarray(s.stiffness_n_per_mm) for s in self.supports])
        scale = np.array(
            [
                np.inf
                if s.stiffening_mm is None
                else 0.5 * np.trace(np.asarray(s.stiffness_n_per_mm)) * s.stiffening_mm**2
                for s in self.supports
            ]
        )
        return h, a, k, scale, rest

    @staticmethod
    def _forces(
        d: FloatArray, k: FloatArray, scale: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Elastic force g K d (n,k,2), tangent G (n,k,2,2), g (n,k), energy (n,k)."""
        kd = np.einsum("kab,nkb->nka", k, d)
        s = np.einsum("nka,nka->nk", d, kd)
        g = 1.0 + s / scale
        f = g[..., None] * kd
        tangent = g[..., None, None] * k + (2.0 / scale)[None, :, None, None] * (
            kd[..., :, None] * kd[..., None, :]
        )
        energy = 0.5 * s + s**2 / (4.0 * scale)
        return f, tangent, g, energy

    def equilibrium(
        self, wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float = 0.0, *, check_reach: bool = True
    ) -> Equilibrium:
        """Solve the moment balance for every wrist position.

        Parameters
        ----------
        wrist_mm : (n, 3) or (3,) float
            Wrist centre W, mm.
        t_s : (n,) float or float
            Time of each sample, s (drifting rest points depend on it).
        check_reach : bool
            Refuse wrist positions whose tip does not reach every support's plane (default);
            False only for intermediate iterates (e.g. of :meth:`inverse`).

        Returns
        -------
        Equilibrium
            Arrays with a leading axis of length n (1 for a single wrist position).

        Raises
        ------
        SimulationError
            A support lies behind the wrist or beyond the tip, or the inputs are not finite.
        """
        w, t, _ = _as_points(wrist_mm, t_s)
        h, a, k, scale, rest = self._parts(w, t)
        n = w.shape[0]
        # the linear solution (exact for linear tissue) is the Newton start
        hess_lin = np.einsum("nk,kab->nab", h**2, k)
        rhs = -np.einsum("nk,kab,nkb->na", h, k, a)
        m = np.linalg.solve(hess_lin, rhs[..., None])[..., 0]
        if np.isfinite(scale).any():
            m = self._newton(m, h, a, k, scale)
        d = a + h[..., None] * m[:, None, :]
        f, _, _, _ = self._forces(d, k, scale)
        residual = np.linalg.norm(np.einsum("nk,nka->na", h, f), axis=1)
        v = np.concatenate([m[:, :1], np.ones((n, 1)), m[:, 1:]], axis=1)
        u = v / np.linalg.norm(v, axis=1, keepdims=True)
        tip = w + self.probe_length_mm * u
        y = np.array([s.y_mm for s in self.supports])
        beyond = tip[:, 1:2] <= y[None, :]
        if check_reach and beyond.any():
            i, j = np.argwhere(beyond)[0]
            raise SimulationError(
                f"wrist_mm: at sample {i} the tip (y = {tip[i, 1]:.3f} mm) does not reach "
                f"support {j} (y = {y[j]:.3f} mm); move the wrist in or the support out"
            )
        crossing = w[:, None, [0, 2]] + h[..., None] * m[:, None, :]
        fulcrum = np.column_stack([crossing[:, 0, 0], np.full(n, y[0]), crossing[:, 0, 1]])
        return Equilibrium(
            slopes=m,
            axis=u,
            tip_mm=tip,
            fulcrum_mm=fulcrum,
            crossing_mm=crossing,
            deflection_mm=crossing - rest,
            force_n=-f,
            moment_residual_nmm=residual,
        )

    def _newton(
        self, m: FloatArray, h: FloatArray, a: FloatArray, k: FloatArray, scale: FloatArray
    ) -> FloatArray:
        # written out in components: 2x2 algebra on (n, k) arrays is several times faster than
        # einsum and batched solves on (n, k, 2, 2) ones, and this is the simulator's hot loop
        kxx, kxz, kzz = k[:, 0, 0], k[:, 0, 1], k[:, 1, 1]
        inv = 1.0 / scale  # 0 for linear supports
        ax, az = a[..., 0], a[..., 1]

        def deflect(
            idx: npt.NDArray[np.intp], mx: FloatArray, mz: FloatArray
        ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
            hh = h[idx]
            dx = ax[idx] + hh * mx[:, None]
            dz = az[idx] + hh * mz[:, None]
            kdx = kxx * dx + kxz * dz
            kdz = kxz * dx + kzz * dz
            return hh, kdx, kdz, dx * kdx + dz * kdz

        def energy(s: FloatArray) -> FloatArray:
            return np.asarray((0.5 * s + 0.25 * s * s * inv).sum(axis=1), dtype=np.float64)

        idx = np.arange(m.shape[0])
        mx, mz = m[:, 0].copy(), m[:, 1].copy()
        for _ in range(_MAX_NEWTON):
            hh, kdx, kdz, s = deflect(idx, mx[idx], mz[idx])
            g = 1.0 + s * inv
            c = 2.0 * inv
            h2 = hh * hh
            grad_x = (hh * g * kdx).sum(axis=1)
            grad_z = (hh * g * kdz).sum(axis=1)
            hxx = (h2 * (g * kxx + c * kdx * kdx)).sum(axis=1)
            hxz = (h2 * (g * kxz + c * kdx * kdz)).sum(axis=1)
            hzz = (h2 * (g * kzz + c * kdz * kdz)).sum(axis=1)
            det = hxx * hzz - hxz * hxz
            step_x = -(hzz * grad_x - hxz * grad_z) / det
            step_z = -(hxx * grad_z - hxz * grad_x) / det
            e0 = energy(s)
            # halve the steps that do not decrease the (convex) energy
            for _ in range(30):
                e1 = energy(deflect(idx, mx[idx] + step_x, mz[idx] + step_z)[3])
                worse = e1 > e0 + 1e-12 * np.abs(e0)
                if not worse.any():
                    break
                step_x[worse] *= 0.5
                step_z[worse] *= 0.5
            mx[idx] += step_x
            mz[idx] += step_z
            keep = np.maximum(np.abs(step_x), np.abs(step_z)) >= _SLOPE_TOL
            idx = idx[keep]
            if idx.size == 0:
                break
        return np.column_stack([mx, mz])

    # -- the public views -----------------------------------------------------------------

    def axis(self, wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float = 0.0) -> FloatArray:
        """(n, 3) unit probe axis for wrist positions ``wrist_mm`` ((n, 3) mm) at ``t_s`` (s)."""
        eq = self.equilibrium(wrist_mm, t_s)
        return eq.axis[0] if np.ndim(wrist_mm) == 1 else eq.axis

    def tip(self, wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float = 0.0) -> FloatArray:
        """(n, 3) tip ``W + L u``, mm, for wrist positions ``wrist_mm`` ((n, 3) mm)."""
        eq = self.equilibrium(wrist_mm, t_s)
        return eq.tip_mm[0] if np.ndim(wrist_mm) == 1 else eq.tip_mm

    def fulcrum(self, wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float = 0.0) -> FloatArray:
        """(n, 3) true instantaneous fulcrum (axis point in the anal plane), mm."""
        eq = self.equilibrium(wrist_mm, t_s)
        return eq.fulcrum_mm[0] if np.ndim(wrist_mm) == 1 else eq.fulcrum_mm

    def jacobian(self, wrist_mm: npt.ArrayLike, t_s: npt.ArrayLike | float = 0.0) -> FloatArray:
        """The local map ``dT/dW`` (analytic, by implicit differentiation of the moment balance).

        Parameters
        ----------
        wrist_mm : (3,) or (n, 3) float
            Wrist centre W, mm.
        t_s : float or (n,) float
            Time, s.

        Returns
        -------
        (3, 3) or (n, 3, 3) float
            ``J[a, b] = dT_a / dW_b`` (dimensionless). Its middle row is ``[0 1 0]`` only for a
            probe along y; for a tilted probe it deviates by terms of order the tilt (see the
            module docstring).
        """
        w, t, single = _as_points(wrist_mm, t_s)
        jac = self._jacobian(w, t, check_reach=True)
        return jac[0] if single else jac

    def _jacobian(self, w: FloatArray, t: FloatArray, *, check_reach: bool) -> FloatArray:
        eq = self.equilibrium(w, t, check_reach=check_reach)
        h, a, k, scale, _ = self._parts(w, t)
        m = eq.slopes
        d = a + h[..., None] * m[:, None, :]
        f, tangent, _, _ = self._forces(d, k, scale)
        hess = np.einsum("nk,nkab->nab", h**2, tangent)
        d_r = np.empty((w.shape[0], 2, 3))
        d_r[:, :, [0, 2]] = np.einsum("nk,nkab->nab", h, tangent)
        d_r[:, :, 1] = -(f + h[..., None] * np.einsum("nkab,nb->nka", tangent, m)).sum(axis=1)
        dm_dw = -np.linalg.solve(hess, d_r)  # (n, 2, 3)
        v = np.concatenate([m[:, :1], np.ones((m.shape[0], 1)), m[:, 1:]], axis=1)
        nv = np.linalg.norm(v, axis=1)
        u = eq.axis
        du_dv = (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / nv[:, None, None]
        dv_dw = np.zeros((w.shape[0], 3, 3))
        dv_dw[:, 0, :] = dm_dw[:, 0, :]
        dv_dw[:, 2, :] = dm_dw[:, 1, :]
        return np.asarray(np.eye(3)[None] + self.probe_length_mm * du_dv @ dv_dw, np.float64)

    def inverse(
        self,
        tip_mm: npt.ArrayLike,
        t_s: npt.ArrayLike | float = 0.0,
        wrist_guess_mm: npt.ArrayLike | None = None,
        *,
        tol_mm: float = 1e-9,
        max_iter: int = 50,
    ) -> FloatArray:
        """Wrist positions that put the tip at ``tip_mm`` (Newton on ``T(W) = T_target``).

        Parameters
        ----------
        tip_mm : (3,) or (n, 3) float
            Target tip positions, mm.
        t_s : float or (n,) float
            Time, s.
        wrist_guess_mm : (3,) or (n, 3) float, optional
            Starting wrist positions, mm. Default: the lever about the first support's rest point
            (the wrist on the line from the target through it, at distance L from the target).
        tol_mm : float
            Stop when every tip is within this distance of its target, mm.
        max_iter : int
            At most this many Newton steps.

        Returns
        -------
        (3,) or (n, 3) float
            Wrist centre W, mm.

        Raises
        ------
        SimulationError
            Newton did not reach ``tol_mm`` (the target is out of reach of the probe).
        """
        target = np.asarray(tip_mm, dtype=np.float64)
        single = target.ndim == 1
        tgt, t, _ = _as_points(target, t_s)
        if wrist_guess_mm is None:
            s0 = self.supports[0]
            r0 = s0.rest_at(t)
            pivot = np.column_stack([r0[:, 0], np.full(t.shape[0], s0.y_mm), r0[:, 1]])
            back = pivot - tgt
            w = tgt + self.probe_length_mm * back / np.linalg.norm(back, axis=1, keepdims=True)
        else:
            w = np.array(np.broadcast_to(np.asarray(wrist_guess_mm, float), tgt.shape))
        err = np.inf
        for _ in range(max_iter):
            tip = self.equilibrium(w, t, check_reach=False).tip_mm
            r = tgt - tip
            err = float(np.linalg.norm(r, axis=1).max())
            if err < tol_mm:
                self.equilibrium(w, t)  # the answer itself must be a valid configuration
                return w[0] if single else w
            jac = self._jacobian(w, t, check_reach=False)
            step = np.linalg.solve(jac, r[..., None])[..., 0]
            # damp long steps: the map is far from linear over tens of mm of stiffening tissue
            size = np.linalg.norm(step, axis=1, keepdims=True)
            w = w + step * np.minimum(1.0, _MAX_INVERSE_STEP_MM / np.maximum(size, 1e-300))
        raise SimulationError(
            f"TissueModel.inverse: no wrist position puts the tip on the target within {tol_mm} mm "
            f"after {max_iter} steps (worst {err:.3g} mm); is the target out of reach?"
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able parameters (for the session metadata)."""
        return {
            "probe_length_mm": float(self.probe_length_mm),
            "supports": [s.to_dict() for s in self.supports],
        }
