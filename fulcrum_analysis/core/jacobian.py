"""On-line estimators of the local map ``dT = J dW`` between wrist and tip displacements.

Only the transverse block of ``J`` is unknown (paper, Eq. 1): structure ``"diagonal"``
(``theta = [J_xx, J_zz]``) or ``"full"`` (``theta = [J_xx, J_xz, J_zx, J_zz]``). Every estimator
reads samples ``(W_k, T_k)`` and regresses tip displacements on wrist displacements over ``lag``
samples (Eq. 2), learning a column of J only while the motion along its axis exceeds a directional
dead-zone. The estimators share :class:`JacobianEstimator`'s interface:
:class:`ConstantJacobian` (the lever model, :func:`lever_jacobian`), :class:`SmoothedLeastSquares`
(``"eq3"``: the paper's Eq. 3), :class:`ForgettingRLS`, :class:`RandomWalkKalman` and
:class:`BroydenJacobian`; :func:`fulcrum_analysis.core.jacobian_track.replay` runs one over
recorded arrays. The regression, the
dead-zone and each estimator are derived in the documentation, :doc:`/models/jacobian`
(``docs/models/jacobian.rst``). Pure numpy: no files, no plotting.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from typing import Literal, Protocol, cast, runtime_checkable

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.checks import (
    AT_LEAST_ONE,
    NON_NEGATIVE,
    POSITIVE,
    Range,
    check_option,
)
from fulcrum_analysis.errors import IllConditionedError, InvalidInputError

__all__ = [
    "ESTIMATORS",
    "RENAMED_ESTIMATORS",
    "STRUCTURES",
    "STUDY_VARIANTS",
    "BroydenJacobian",
    "ConstantJacobian",
    "EstimatorVariant",
    "ForgettingRLS",
    "JacobianEstimator",
    "RandomWalkKalman",
    "SmoothedLeastSquares",
    "Structure",
    "check_estimator_names",
    "estimator_colour",
    "estimator_label",
    "jacobian_from_params",
    "lever_jacobian",
    "make_estimator",
    "n_params",
    "params_from_jacobian",
    "renamed_estimator",
    "structured",
    "study_estimators",
]

Structure = Literal["diagonal", "full"]
STRUCTURES: tuple[Structure, ...] = ("diagonal", "full")

_FloatArray = npt.NDArray[np.float64]

# Transverse coordinates (x, z) in a 3-vector: y (index 1) is the penetration axis.
_XZ = np.array([0, 2])


# -- parametrisation -------------------------------------------------------------------------


def _check_structure(structure: str) -> Structure:
    return cast(Structure, check_option("structure", structure, STRUCTURES))


def n_params(structure: Structure) -> int:
    """Number of unknown entries of J: 2 for ``"diagonal"``, 4 for ``"full"``."""
    return 2 if _check_structure(structure) == "diagonal" else 4


def jacobian_from_params(theta: npt.ArrayLike, structure: Structure) -> _FloatArray:
    """Build the (3, 3) J of Eq. 1 from its unknown entries.

    Parameters
    ----------
    theta : (2,) or (4,) float
        ``[J_xx, J_zz]`` (diagonal) or ``[J_xx, J_xz, J_zx, J_zz]`` (full), dimensionless.
    structure
        ``"diagonal"`` or ``"full"``.

    Returns
    -------
    (3, 3) float64
        J with middle row ``[0, 1, 0]`` and zero y column off the diagonal.
    """
    p = n_params(structure)
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (p,):
        raise InvalidInputError(f"theta has shape {th.shape}, expected ({p},) for {structure!r}")
    jac = np.zeros((3, 3))
    jac[1, 1] = 1.0
    if structure == "diagonal":
        jac[0, 0], jac[2, 2] = th
    else:
        jac[0, 0], jac[0, 2], jac[2, 0], jac[2, 2] = th
    return jac


def params_from_jacobian(jacobian: npt.ArrayLike, structure: Structure) -> _FloatArray:
    """The unknown entries of a (3, 3) J for ``structure`` (other entries are dropped).

    Parameters
    ----------
    jacobian : (3, 3) float
        Any local map; only its transverse entries are read.
    structure
        ``"diagonal"`` or ``"full"``.

    Returns
    -------
    (2,) or (4,) float64
        See :func:`jacobian_from_params`.
    """
    _check_structure(structure)
    jac = _matrix3("jacobian", jacobian)
    if structure == "diagonal":
        return np.array([jac[0, 0], jac[2, 2]])
    return np.array([jac[0, 0], jac[0, 2], jac[2, 0], jac[2, 2]])


def structured(jacobian: npt.ArrayLike, structure: Structure) -> _FloatArray:
    """Project any (3, 3) J onto the form of Eq. 1 (``"full"``) or its diagonal (``"diagonal"``)."""
    return jacobian_from_params(params_from_jacobian(jacobian, structure), structure)


def _matrix3(name: str, value: npt.ArrayLike) -> _FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3, 3):
        raise InvalidInputError(f"{name} has shape {arr.shape}, expected (3, 3)")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} is not finite (NaN or Inf): {arr.tolist()}")
    return arr


def _vector3(name: str, value: npt.ArrayLike) -> _FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise InvalidInputError(f"{name} has shape {arr.shape}, expected (3,)")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} is not finite (NaN or Inf): {arr.tolist()}")
    return arr


def _positive(name: str, value: float, *, allow_zero: bool = False) -> float:
    return float(check_option(name, value, NON_NEGATIVE if allow_zero else POSITIVE))


#: A gain, a forgetting factor, a damping: in (0, 1].
_FRACTION = Range(0.0, 1.0, low_open=True)


# -- the lever model ---------------------------------------------------------------------------


@fill_doc
def lever_jacobian(
    fulcrum_mm: npt.ArrayLike, wrist_mm: npt.ArrayLike, probe_length_mm: float
) -> _FloatArray:
    """Analytic J of the fixed-fulcrum lever model at one wrist position.

    The lever model puts the tip on the line from W through the fulcrum A at the probe length L:
    ``T_r = W + L n`` with ``n = (A - W) / |A - W|``. Differentiating, with ``rho = |A - W|``,
    ``dn/dW = -(I - n n^T) / rho`` so ::

        J = dT_r / dW = I - (L / rho) (I - n n^T).

    Along the probe (``n``) the tip follows the wrist one to one; across it the lever ratio
    ``1 - L / rho`` is negative when the fulcrum lies between wrist and tip (the tip moves
    opposite to the wrist).

    Parameters
    ----------
    fulcrum_mm : (3,) float
        Fulcrum A, mm.
    wrist_mm : (3,) float
        Wrist centre W, mm.
    %(probe_length_mm)s

    Returns
    -------
    (3, 3) float64
        The full derivative (not yet put in the form of Eq. 1: use :func:`structured`).
    """
    a = _vector3("fulcrum_mm", fulcrum_mm)
    w = _vector3("wrist_mm", wrist_mm)
    length = _positive("probe_length_mm", probe_length_mm)
    r = a - w
    rho = float(np.linalg.norm(r))
    if rho < 1e-6 * max(length, 1.0):
        raise IllConditionedError(
            "lever_jacobian: the fulcrum coincides with the wrist centre (|A - W| = "
            f"{rho:.3g} mm); the lever model needs the fulcrum away from W"
        )
    n = r / rho
    return np.eye(3) - (length / rho) * (np.eye(3) - np.outer(n, n))


def _consider_update(
    theta: _FloatArray,
    cov: _FloatArray,
    phi: _FloatArray,
    resid: _FloatArray,
    noise_var: float,
    free: npt.NDArray[np.bool_],
) -> tuple[_FloatArray, _FloatArray]:
    """Kalman measurement update of the ``free`` parameters only (Schmidt's "consider" update).

    The gain's rows for the other parameters are zero, so they keep their value, and the Joseph
    form (valid for any gain) leaves their block of ``cov`` exactly as it was while it updates
    the free block and the cross-covariance consistently. With every parameter free this is the
    ordinary Kalman update.

    Parameters
    ----------
    theta : (p,) float
        Current parameters.
    cov : (p, p) float
        Their covariance.
    phi : (m, p) float
        Regressor rows, zero in the columns of the parameters that are not free.
    resid : (m,) float
        Innovation ``y - Phi_full theta``, mm.
    noise_var : float
        Variance of one row's noise, mm^2.
    free : (p,) bool
        The parameters this measurement may update.

    Returns
    -------
    theta, cov
        Updated (new arrays).
    """
    m, p = phi.shape
    s = phi @ cov @ phi.T + np.eye(m) * noise_var
    gain = np.linalg.solve(s, phi @ cov).T
    gain[~free] = 0.0
    new_theta = theta + gain @ resid
    ikh = np.eye(p) - gain @ phi
    # Joseph form: stays symmetric positive definite in floating point
    new_cov = ikh @ cov @ ikh.T + gain @ gain.T * noise_var
    return new_theta, 0.5 * (new_cov + new_cov.T)


# -- the common interface ----------------------------------------------------------------------


@runtime_checkable
class JacobianEstimator(Protocol):
    """What every estimator of J offers.

    Attributes
    ----------
    name : str
        Short identifier (``"constant"``, ``"eq3"``, ``"rls"``, ``"kalman"``, ``"broyden"``).
    structure : {"diagonal", "full"}
        Which entries of J are unknown.
    last_updated : bool
        Whether the last :meth:`update` changed the estimate's information (it passed the guard).
    """

    name: str
    structure: Structure
    last_updated: bool

    def update(self, wrist_mm: npt.ArrayLike, tip_mm: npt.ArrayLike) -> None:
        """Feed one sample: wrist centre W (3,) mm and measured tip T (3,) mm."""
        ...

    def update_pair(self, d_wrist_mm: npt.ArrayLike, d_tip_mm: npt.ArrayLike) -> None:
        """Feed one displacement pair (dW, dT), each (3,) mm, already formed by the caller."""
        ...

    @property
    def estimate(self) -> _FloatArray:
        """(3, 3) current J (Eq. 1 form), dimensionless."""
        ...

    @property
    def covariance(self) -> _FloatArray | None:
        """(p, p) covariance of the unknown entries (order of :func:`params_from_jacobian`),
        or None for estimators without one."""
        ...

    def reset(self) -> None:
        """Forget every sample: back to the initial estimate (and covariance)."""
        ...


class _DisplacementEstimator:
    """Shared machinery: the lagged displacement pairs, the regression rows and the guard."""

    name = "base"
    #: Human-readable name (tables, figure legends).
    label = "on-line estimate of J"
    #: Its colour in every figure.
    colour = "#7f7f7f"

    def __init__(
        self,
        initial: npt.ArrayLike,
        *,
        structure: Structure = "diagonal",
        lag: int = 5,
        dead_zone_mm: float = 0.4,
    ) -> None:
        self.structure: Structure = _check_structure(structure)
        self._theta0 = params_from_jacobian(_matrix3("initial", initial), self.structure)
        self.lag = int(check_option("lag", lag, AT_LEAST_ONE))
        self.dead_zone_mm = _positive("dead_zone_mm", dead_zone_mm, allow_zero=True)
        self._p = n_params(self.structure)
        self._history: deque[tuple[_FloatArray, _FloatArray]] = deque(maxlen=self.lag + 1)
        self.theta = self._theta0.copy()
        self.last_updated = False
        self.n_updates = 0

    # public -------------------------------------------------------------------------------

    @property
    def estimate(self) -> _FloatArray:
        """(3, 3) current J (Eq. 1 form), dimensionless."""
        return jacobian_from_params(self.theta, self.structure)

    @property
    def covariance(self) -> _FloatArray | None:
        """(p, p) covariance of the unknown entries, or None."""
        return None

    def reset(self) -> None:
        """Forget every sample: back to the initial estimate."""
        self._history.clear()
        self.theta = self._theta0.copy()
        self.last_updated = False
        self.n_updates = 0
        self._reset_state()

    def update(self, wrist_mm: npt.ArrayLike, tip_mm: npt.ArrayLike) -> None:
        """Feed one sample.

        Parameters
        ----------
        wrist_mm : (3,) float
            Wrist centre W at this sample, mm.
        tip_mm : (3,) float
            Measured tip T at this sample, mm.
        """
        w = _vector3("wrist_mm", wrist_mm)
        t = _vector3("tip_mm", tip_mm)
        self._history.append((w[_XZ], t[_XZ]))
        self.last_updated = False
        self._tick()
        if len(self._history) <= self.lag:
            return
        w0, t0 = self._history[0]
        self._pair(w[_XZ] - w0, t[_XZ] - t0)

    def update_pair(self, d_wrist_mm: npt.ArrayLike, d_tip_mm: npt.ArrayLike) -> None:
        """Feed one displacement pair directly, instead of samples (one time step).

        For callers that compute the displacements themselves, e.g. in a frame that follows the
        probe (:mod:`fulcrum_analysis.replay`). Do not mix with :meth:`update` on one estimator.

        Parameters
        ----------
        d_wrist_mm : (3,) float
            Wrist displacement over the pair, mm, in a frame whose y is the penetration axis.
        d_tip_mm : (3,) float
            Tip displacement over the same interval, mm, same frame.
        """
        d_w = _vector3("d_wrist_mm", d_wrist_mm)
        d_t = _vector3("d_tip_mm", d_tip_mm)
        self.last_updated = False
        self._tick()
        self._pair(d_w[_XZ], d_t[_XZ])

    def _pair(self, d_w: _FloatArray, d_t: _FloatArray) -> None:
        rows = self._rows(d_w, d_t)
        if rows is None:
            return
        self._learn(*rows)
        self.last_updated = True
        self.n_updates += 1

    # for the subclasses -----------------------------------------------------------------

    def _rows(
        self, d_w: _FloatArray, d_t: _FloatArray
    ) -> tuple[_FloatArray, _FloatArray, npt.NDArray[np.bool_]] | None:
        """The regression rows of one pair and the parameters they excite, or None.

        Returns ``(phi (m, p), y (m,), free (p,) bool)``: ``phi`` is the whole regressor (its
        columns for the parameters that are not ``free`` hold the sub-dead-zone noise), ``free``
        marks the parameters whose regressor component passed the directional dead-zone. A
        learner uses ``y - phi @ theta`` as the residual (the known part of the unexcited
        columns on the left-hand side) and ``phi * free`` to update ``theta[free]`` only.
        """
        excited = np.abs(d_w) > self.dead_zone_mm
        if not excited.any():
            return None
        if self.structure == "diagonal":
            # one output row per axis, each with its own regressor: the rows of the unexcited
            # axes carry no information at all
            return np.diag(d_w)[excited], d_t[excited], excited.copy()
        phi = np.zeros((2, 4))
        phi[0, :2] = d_w
        phi[1, 2:] = d_w
        return phi, d_t.copy(), np.concatenate([excited, excited])

    def _tick(self) -> None:
        """Called once per sample, before any learning (time update)."""

    def _learn(self, phi: _FloatArray, y: _FloatArray, free: npt.NDArray[np.bool_]) -> None:
        raise NotImplementedError

    def _reset_state(self) -> None:
        """Reset what the subclass adds to the state."""

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(structure={self.structure!r}, "
            f"theta={np.array2string(self.theta, precision=4)})"
        )


# -- (1) constant ------------------------------------------------------------------------------


class ConstantJacobian(_DisplacementEstimator):
    """The baseline: a J fixed once and for all (usually the lever model, :meth:`from_lever`).

    Parameters
    ----------
    jacobian : (3, 3) float
        The map to use; it is put in the form of ``structure`` (Eq. 1 or its diagonal).
    structure
        ``"diagonal"`` or ``"full"``.
    """

    name = "constant"
    #: Human-readable name (tables, figure legends).
    label = "J constant (lever)"
    #: Its colour in every figure.
    colour = "#d62728"

    def __init__(self, jacobian: npt.ArrayLike, *, structure: Structure = "diagonal") -> None:
        super().__init__(jacobian, structure=structure, lag=1, dead_zone_mm=0.0)

    @fill_doc
    @classmethod
    def from_lever(
        cls,
        fulcrum_mm: npt.ArrayLike,
        wrist_mm: npt.ArrayLike,
        probe_length_mm: float,
        *,
        structure: Structure = "diagonal",
    ) -> ConstantJacobian:
        """The lever model's J about ``fulcrum_mm`` at ``wrist_mm`` (see :func:`lever_jacobian`).

        Parameters
        ----------
        fulcrum_mm : (3,) float
            Measured fulcrum A, mm.
        wrist_mm : (3,) float
            Wrist centre where the map is linearised, mm.
        %(probe_length_mm)s
        structure
            ``"diagonal"`` or ``"full"``.
        """
        return cls(lever_jacobian(fulcrum_mm, wrist_mm, probe_length_mm), structure=structure)

    def update(self, wrist_mm: npt.ArrayLike, tip_mm: npt.ArrayLike) -> None:
        """Check the sample and ignore it: the estimate never changes."""
        _vector3("wrist_mm", wrist_mm)
        _vector3("tip_mm", tip_mm)
        self.last_updated = False

    def update_pair(self, d_wrist_mm: npt.ArrayLike, d_tip_mm: npt.ArrayLike) -> None:
        """Check the pair and ignore it."""
        _vector3("d_wrist_mm", d_wrist_mm)
        _vector3("d_tip_mm", d_tip_mm)
        self.last_updated = False


# -- (2) the paper's: windowed least squares smoothed by Eq. 3 ---------------------------------


@fill_doc
class SmoothedLeastSquares(_DisplacementEstimator):
    """``"eq3"``, the paper's Eq. 3: ``J_k = (1 - lambda) J_(k-1) + lambda J_inst``.

    The toolkit's implementation of the estimator the paper describes (its settings, window and
    ``lambda``, are not the paper's, which it does not give); its results are this code's, not
    the paper's published ones.

    ``J_inst`` is the least-squares solution of the last ``window`` regression rows that passed
    the dead-zone, each row with only its excited columns (a regressor component below the
    dead-zone is dropped from the row and its known part, at the current estimate, kept in the
    residual: see the module's directional dead-zone). The solution is also restricted to the
    directions of parameter space that the window excites (eigenvalues of ``sum Phi^T Phi``
    above ``window * dead_zone_mm**2``, i.e. an average excitation of at least
    ``dead_zone_mm`` per row); along the others ``J_inst`` keeps the current estimate. Without
    the dead-zone's column dropping and this restriction a motion along x alone would make
    ``J_inst`` fit ``J_zz`` (or ``J_xz``) to noise. Note the weakness the restriction only
    reduces: every ``J_inst`` enters Eq. 3 with the same weight ``lambda``, however little the
    window excited it, and a weakly excited least squares is biased toward zero by the noise on
    the regressor (errors in variables); RLS and the Kalman filter weight by information.

    Parameters
    ----------
    %(initial_j)s
    structure
        ``"diagonal"`` or ``"full"``.
    gain : float
        ``lambda`` of Eq. 3, in (0, 1]: small filters noise, large adapts fast.
    window : int
        ``n``: number of regression rows in ``J_inst``'s least squares.
    lag : int
        Samples between the two ends of a displacement pair.
    dead_zone_mm : float
        Smallest displacement (over ``lag`` samples) that counts as motion, mm.
    """

    name = "eq3"
    #: Human-readable name (tables, figure legends).
    label = "J updated (Eq. 3)"
    #: Its colour in every figure.
    colour = "#1f77b4"

    def __init__(
        self,
        initial: npt.ArrayLike,
        *,
        structure: Structure = "diagonal",
        gain: float = 0.05,
        window: int = 20,
        lag: int = 5,
        dead_zone_mm: float = 0.4,
    ) -> None:
        super().__init__(initial, structure=structure, lag=lag, dead_zone_mm=dead_zone_mm)
        self.gain = float(check_option("gain", gain, _FRACTION))
        self.window = int(check_option("window", window, AT_LEAST_ONE))
        self._rows_window: deque[tuple[_FloatArray, _FloatArray, npt.NDArray[np.bool_]]] = deque(
            maxlen=self.window
        )

    def _reset_state(self) -> None:
        self._rows_window.clear()

    def _learn(self, phi: _FloatArray, y: _FloatArray, free: npt.NDArray[np.bool_]) -> None:
        self._rows_window.append((phi, y, free))
        # each row excites only its free parameters; the rest of its regressor (noise below the
        # dead-zone) stays in the residual, at the current estimate
        a = np.concatenate([r[0] * r[2] for r in self._rows_window])
        e = np.concatenate([r[1] - r[0] @ self.theta for r in self._rows_window])
        info = a.T @ a
        vals, vecs = np.linalg.eigh(info)
        threshold = max(self.window * self.dead_zone_mm**2, 1e-12)
        keep = vals > threshold
        if not keep.any():
            return
        v = vecs[:, keep]
        resid = a.T @ e
        theta_inst = self.theta + v @ ((v.T @ resid) / vals[keep])
        self.theta = (1.0 - self.gain) * self.theta + self.gain * theta_inst


# -- (3) RLS with directional forgetting -------------------------------------------------------


@fill_doc
class ForgettingRLS(_DisplacementEstimator):
    """Recursive least squares with directional forgetting and a dead-zone.

    Kept in information form, ``R = P^-1`` (``p x p``). At each row block ``Phi`` that passes the
    dead-zone, the information already held *along the excited directions* decays by
    ``forgetting`` and the new rows are added::

        R <- R - (1 - mu) R Phi^T (Phi R Phi^T)^-1 Phi R + Phi^T Phi / sigma^2
        theta <- theta + R^-1 Phi^T (y - Phi theta) / sigma^2

    Plain exponential forgetting (``R <- mu R + ...``) would also drain the information along
    directions that are not excited, so ``P`` would grow without bound while the probe moves
    along one axis only or stands still (wind-up); directional forgetting and the dead-zone leave
    ``R`` untouched there.

    ``Phi`` holds only the excited columns (the directional dead-zone: a component of ``dW``
    below ``dead_zone_mm`` is dropped, its known part kept in ``y - Phi theta``), so the
    forgetting acts on the excited parameters only. When the dropped parameters are correlated
    with the excited ones (``R`` couples them), the measurement update is a "consider" update
    in covariance form: the gain's rows for the dropped parameters are zero and the Joseph form
    keeps their block of ``P`` exactly as it was, so while the probe moves along x only the z
    column of J is neither updated nor forgotten (and its covariance does not grow).

    Parameters
    ----------
    %(initial_j)s
    structure
        ``"diagonal"`` or ``"full"``.
    forgetting : float
        ``mu`` in (0, 1]: 1 is ordinary least squares; ``1 / (1 - mu)`` rows is the memory.
    noise_mm : float
        Standard deviation of one regression residual, mm (sets the covariance scale).
    prior_std : float
        Standard deviation of the initial estimate's entries (dimensionless).
    lag, dead_zone_mm
        See :class:`SmoothedLeastSquares`.
    """

    name = "rls"
    #: Human-readable name (tables, figure legends).
    label = "RLS, directional forgetting"
    #: Its colour in every figure.
    colour = "#2ca02c"

    def __init__(
        self,
        initial: npt.ArrayLike,
        *,
        structure: Structure = "diagonal",
        forgetting: float = 0.97,
        noise_mm: float = 0.1,
        prior_std: float = 0.3,
        lag: int = 5,
        dead_zone_mm: float = 0.4,
    ) -> None:
        super().__init__(initial, structure=structure, lag=lag, dead_zone_mm=dead_zone_mm)
        self.forgetting = float(check_option("forgetting", forgetting, _FRACTION))
        self.noise_mm = _positive("noise_mm", noise_mm)
        self.prior_std = _positive("prior_std", prior_std)
        self._info = np.eye(self._p) / self.prior_std**2

    def _reset_state(self) -> None:
        self._info = np.eye(self._p) / self.prior_std**2

    @property
    def covariance(self) -> _FloatArray:
        """(p, p) covariance of the unknown entries (``R^-1``)."""
        return np.linalg.inv(self._info).astype(np.float64)

    def _learn(self, phi: _FloatArray, y: _FloatArray, free: npt.NDArray[np.bool_]) -> None:
        s2 = self.noise_mm**2
        resid = y - phi @ self.theta
        phi = phi * free
        r_phi = self._info @ phi.T
        inner = phi @ r_phi
        # forgetting along the excited directions only: the covariance of the other parameters,
        # and their cross-covariance with these, is unchanged (Woodbury: P grows by a multiple
        # of phi^T (phi R phi^T)^-1 phi, which lives in the free block)
        decay = (1.0 - self.forgetting) * r_phi @ np.linalg.solve(inner, r_phi.T)
        if free.all() or not self._info[np.ix_(free, ~free)].any():
            # nothing to hold, or held parameters uncoupled from the free ones in R: the
            # ordinary update leaves them exactly as they are
            info = self._info - decay + phi.T @ phi / s2
            self._info = 0.5 * (info + info.T)
            self.theta = self.theta + np.linalg.solve(self._info, phi.T @ resid) / s2
            return
        cov: _FloatArray = np.linalg.inv(self._info - decay).astype(np.float64)
        self.theta, cov = _consider_update(self.theta, cov, phi, resid, s2, free)
        info = np.linalg.inv(cov).astype(np.float64)
        self._info = 0.5 * (info + info.T)


# -- (4) Kalman filter, random walk ------------------------------------------------------------


@fill_doc
class RandomWalkKalman(_DisplacementEstimator):
    """A Kalman filter on the unknown entries of J, modelled as a random walk.

    State ``theta_k = theta_(k-1) + w_k``, ``w_k ~ N(0, q^2 I)`` per sample; measurement
    ``y_k = Phi_k theta_k + v_k``, ``v_k ~ N(0, r^2 I)``. The time update runs every sample,
    the measurement update only for rows that pass the dead-zone, and only for the excited
    parameters (directional dead-zone: the gain's rows for the parameters of a component of
    ``dW`` below the dead-zone are zero, a "consider" update whose Joseph form leaves their
    block of ``P`` as the time update made it). While nothing is measured the
    random walk makes ``P`` grow linearly; it is capped at the prior covariance (the entries of J
    are never more uncertain than before the first sample), so a long still period leaves the
    filter exactly as uncertain as at the start, no more.

    Parameters
    ----------
    %(initial_j)s
    structure
        ``"diagonal"`` or ``"full"``.
    process_std : float
        ``q``: how much an entry of J may change per sample (dimensionless).
    noise_mm : float
        ``r``: standard deviation of one measured tip displacement, mm. Successive displacement
        pairs overlap by ``lag - 1`` samples, so their errors are correlated; an ``r`` above the
        white-noise value accounts for that.
    prior_std : float
        Standard deviation of the initial estimate's entries, and the cap of ``sqrt(P_ii)``.
    lag, dead_zone_mm
        See :class:`SmoothedLeastSquares`.
    """

    name = "kalman"
    #: Human-readable name (tables, figure legends).
    label = "Kalman, random walk"
    #: Its colour in every figure.
    colour = "#9467bd"

    def __init__(
        self,
        initial: npt.ArrayLike,
        *,
        structure: Structure = "diagonal",
        process_std: float = 0.004,
        noise_mm: float = 0.15,
        prior_std: float = 0.3,
        lag: int = 5,
        dead_zone_mm: float = 0.4,
    ) -> None:
        super().__init__(initial, structure=structure, lag=lag, dead_zone_mm=dead_zone_mm)
        self.process_std = _positive("process_std", process_std, allow_zero=True)
        self.noise_mm = _positive("noise_mm", noise_mm)
        self.prior_std = _positive("prior_std", prior_std)
        self._cov = np.eye(self._p) * self.prior_std**2

    def _reset_state(self) -> None:
        self._cov = np.eye(self._p) * self.prior_std**2

    @property
    def covariance(self) -> _FloatArray:
        """(p, p) covariance ``P`` of the unknown entries."""
        return self._cov.copy()

    def _tick(self) -> None:
        cov = self._cov + np.eye(self._p) * self.process_std**2
        cap = self.prior_std**2
        vals, vecs = np.linalg.eigh(cov)
        if vals[-1] > cap:
            cov = (vecs * np.minimum(vals, cap)) @ vecs.T
        self._cov = cov

    def _learn(self, phi: _FloatArray, y: _FloatArray, free: npt.NDArray[np.bool_]) -> None:
        resid = y - phi @ self.theta
        self.theta, self._cov = _consider_update(
            self.theta, self._cov, phi * free, resid, self.noise_mm**2, free
        )


# -- (5) Broyden -------------------------------------------------------------------------------


@fill_doc
class BroydenJacobian(_DisplacementEstimator):
    """Broyden's rank-one secant update, damped.

    The smallest change of ``theta`` that would make the newest displacement pair fit exactly
    (``Phi theta = y``), scaled by ``damping``::

        theta <- theta + beta Phi^T (Phi Phi^T + delta I)^-1 (y - Phi theta)

    For the full structure this is the classical ``J <- J + beta (dT - J dW) dW^T / (dW^T dW)``
    on the transverse block. ``delta = dead_zone_mm**2`` keeps the step finite for small motions.
    ``Phi`` holds only the excited columns (directional dead-zone): a component of ``dW`` below
    the dead-zone stays in the residual with the current estimate, and the secant step does not
    move its column of J.

    Parameters
    ----------
    %(initial_j)s
    structure
        ``"diagonal"`` or ``"full"``.
    damping : float
        ``beta`` in (0, 1]: 1 is Broyden's original (fits each new pair exactly, so follows the
        noise); smaller averages over about ``1 / beta`` pairs.
    lag, dead_zone_mm
        See :class:`SmoothedLeastSquares`.
    """

    name = "broyden"
    #: Human-readable name (tables, figure legends).
    label = "Broyden, damped"
    #: Its colour in every figure.
    colour = "#8c564b"

    def __init__(
        self,
        initial: npt.ArrayLike,
        *,
        structure: Structure = "diagonal",
        damping: float = 0.05,
        lag: int = 5,
        dead_zone_mm: float = 0.4,
    ) -> None:
        super().__init__(initial, structure=structure, lag=lag, dead_zone_mm=dead_zone_mm)
        self.damping = float(check_option("damping", damping, _FRACTION))

    def _learn(self, phi: _FloatArray, y: _FloatArray, free: npt.NDArray[np.bool_]) -> None:
        resid = y - phi @ self.theta
        phi = phi * free  # the secant step moves the free parameters only
        m = phi.shape[0]
        gram = phi @ phi.T + np.eye(m) * max(self.dead_zone_mm**2, 1e-12)
        step = phi.T @ np.linalg.solve(gram, resid)
        self.theta = self.theta + self.damping * step


#: The estimators by name, the one registry of the control study, the replay, the command line's
#: help, the figures' colours and the tables' columns: each is built with its class's settings
#: (the study's), by :func:`make_estimator`; its ``label`` and ``colour`` are the class's. Adding
#: an estimator is adding its class here.
ESTIMATORS: dict[str, type[_DisplacementEstimator]] = {
    c.name: c
    for c in (
        ConstantJacobian,
        SmoothedLeastSquares,
        ForgettingRLS,
        RandomWalkKalman,
        BroydenJacobian,
    )
}


@dataclass(frozen=True)
class EstimatorVariant:
    """A column of the control study that runs an estimator of :data:`ESTIMATORS` under
    another name, from another start (the study says which)."""

    #: The estimator of :data:`ESTIMATORS` it builds.
    base: str
    label: str
    colour: str
    #: Where its J starts: the lever about the ``"measured"`` fulcrum (the estimators' start)
    #: or about the ``"fitted"`` one (the least-squares fulcrum of a calibration sweep).
    start: Literal["measured", "fitted"] = "measured"


#: The control study's variants: ``constant_fit``, the second baseline, is the constant J
#: started from the lever about the fitted fulcrum instead of the measured one.
STUDY_VARIANTS: Mapping[str, EstimatorVariant] = {
    "constant_fit": EstimatorVariant(
        "constant", "J constant (fitted fulcrum)", "#ff9896", start="fitted"
    ),
}


def study_estimators() -> tuple[str, ...]:
    """The control study's columns, in Table 1's order: :data:`ESTIMATORS`, then the
    :data:`STUDY_VARIANTS` of estimators registered there. Read by the study, the command
    line's help, the figures and the tables: an estimator added to :data:`ESTIMATORS` appears
    in each."""
    return (*ESTIMATORS, *(n for n, v in STUDY_VARIANTS.items() if v.base in ESTIMATORS))


def estimator_label(name: str) -> str:
    """The human-readable name of an estimator or a variant (tables, legends); ``name``
    itself if it is neither."""
    if name in ESTIMATORS:
        return str(ESTIMATORS[name].label)
    variant = STUDY_VARIANTS.get(name)
    return name if variant is None else variant.label


def estimator_colour(name: str) -> str:
    """The colour of an estimator or a variant in every figure (grey if it is neither)."""
    if name in ESTIMATORS:
        return str(ESTIMATORS[name].colour)
    variant = STUDY_VARIANTS.get(name)
    return "#7f7f7f" if variant is None else variant.colour


#: Former names of estimators, with their name now. ``"paper"`` was Eq. 3's estimator: it is
#: ``"eq3"`` since "paper" names only the paper's published numbers (2.36 / 0.81 mm).
RENAMED_ESTIMATORS: Mapping[str, str] = {"paper": "eq3"}


def renamed_estimator(option: str, name: object) -> None:
    """Raise :class:`InvalidInputError` in one line if ``name`` is a former estimator name."""
    if isinstance(name, str) and name in RENAMED_ESTIMATORS:
        new = RENAMED_ESTIMATORS[name]
        raise InvalidInputError(
            f"{option}: the estimator {name!r} is now {new!r} (the toolkit's estimator of Eq. 3; "
            f"'paper' names the paper's published numbers only)"
        )


def check_estimator_names(
    option: str, names: Iterable[object], allowed: Collection[str]
) -> tuple[str, ...]:
    """``names`` as a tuple, if it names at least one estimator of ``allowed``, each once.

    The one check of estimator names (the library, the control study, the replay and their
    commands): a former name (:data:`RENAMED_ESTIMATORS`) is told its new one, any other
    unknown name is refused in :func:`~fulcrum_analysis.core.checks.check_option`'s wording.

    Raises
    ------
    InvalidInputError
        In one line naming ``option``.
    """
    got = tuple(names)
    if not got:
        raise InvalidInputError(f"{option}: expected at least one estimator, got none")
    for name in got:
        renamed_estimator(option, name)
        check_option(option, name, allowed)
    checked = cast(tuple[str, ...], got)  # each one of allowed
    if len(set(checked)) != len(checked):
        raise InvalidInputError(f"{option}: each estimator once, got {', '.join(checked)}")
    return checked


def make_estimator(
    name: str, initial: npt.ArrayLike, *, structure: Structure = "diagonal"
) -> JacobianEstimator:
    """The estimator ``name`` of :data:`ESTIMATORS`, starting from ``initial``.

    Parameters
    ----------
    name
        ``"constant"``, ``"eq3"``, ``"rls"``, ``"kalman"`` or ``"broyden"`` (a former name,
        :data:`RENAMED_ESTIMATORS`, is refused with its new one).
    initial : (3, 3) float
        Starting J (for ``"constant"``, the J it keeps).
    structure
        ``"diagonal"`` or ``"full"`` (Eq. 1).
    """
    (name,) = check_estimator_names("estimator", (name,), ESTIMATORS)
    return ESTIMATORS[name](initial, structure=structure)
