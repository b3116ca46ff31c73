r"""The kinematic error budget: how much of the tip error eps the robot's own uncertainty explains.

W, u and T of a joint-space session come from the robot's joint sensors through its kinematic
model. If that model is off (an encoder's zero, a link's length), W, u and T are off together,
and so are the fitted fulcrum A and the tip errors ``eps_i = T_i - T_ri`` of the fixed-fulcrum
lever model. This module propagates stated standard deviations of the kinematic parameters
(:attr:`~fulcrum_analysis.core.kinematics.KinematicChain.parameters`: an offset of every moving
joint, the length of every link) to A and to eps at each biopsy site, to first order:

* the Jacobian of the forward kinematics gives ``dW_i``, ``du_i = w_i x u_i``, ``dT_i`` per
  parameter (:meth:`~fulcrum_analysis.core.kinematics.KinematicChain.parameter_jacobian`);
* A solves ``sum_i P_i (A - W_i) = 0`` with ``P_i = I - u_i u_i^T``; differentiating,
  ``S dA = sum_i [P_i dW_i + (du_i u_i^T + u_i du_i^T)(A - W_i)]`` with ``S = sum_i P_i``;
* at a site, with ``d = A - W``, ``r = |d|``, ``n = d / r`` and ``L = |T - W|``,
  ``dT_r = dW + n dL + L (I - n n^T)(dA - dW) / r``, ``dL = (T - W) . (dT - dW) / L``, and
  ``d eps = dT - dT_r``.

The parameters are independent with the given sd, so ``cov(eps_k) = G_k diag(sd^2) G_k^T``.

Per-sample encoder noise (each reading of each joint off by an independent ``delta_i`` with sd
``sigma``: ``noise_sd``) is a change of the joint offsets *at one sample only*, so its
sensitivities are the offset columns of the same Jacobians, but it propagates differently:

* A averages it over every sample: ``dA = S^-1 sum_i m_i delta_i`` with ``m_i = P_i dW_i +
  (du_i u_i^T + u_i du_i^T)(A - W_i)``, so ``cov(dA) = S^-1 (sum_i m_i diag(sigma^2) m_i^T)
  S^-1``, which shrinks like 1/n;
* the site's own reading does not average: ``d eps_k = h_k delta_k - C_k dA`` with ``C_k = L (I
  - n n^T) / r`` and ``h_k`` the site formula above with ``dA = 0``, so ``cov = h_k diag(sigma^2)
  h_k^T + C_k cov(dA) C_k^T`` minus the two cross terms of ``delta_k``'s share of ``dA``
  (``h_k diag(sigma^2) m_k^T S^-1 C_k^T`` and its transpose). At 0.1 deg per rotary joint
  this is about 1.6 mm rms at the sites of a simulated session, against 0.14 mm for A at 10 Hz
  (0.03-0.04 mm at the default cohort's rate: A's part shrinks like 1/sqrt(n)).

What the budget covers: constant joint offsets (encoder zeros), link lengths and per-sample
encoder noise, as stated in the sd file; nothing else (joint compliance and backlash, the tip
offset's calibration, timing between the joint log and the events, the tracker, and the bias
of A that noisy axes cause, second order in the noise: about 0.5 mm on a 10 Hz session at 0.1
deg, where the first-order spread of A is 0.14 mm) is in it
(:data:`COVERS`, :data:`NOT_COVERED`, recorded in the JSON and printed by ``analyze``). The
model error is the tip error itself, ``|eps_k|``: the *kinematic part* is ``sqrt(trace
cov(eps_k))``, the rms size of the change of eps that the robot's uncertainty could make, set
beside it. (A is the plain least-squares fulcrum of all samples, the paper's, as ``analyze``'s
``--fulcrum-from all``.) The first-order result is checked against Monte Carlo in the tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.core.kinematics import KinematicChain, KinematicParameter
from fulcrum_analysis.errors import InvalidInputError

__all__ = [
    "COVERS",
    "NOT_COVERED",
    "KinematicBudget",
    "SiteBudget",
    "kinematic_budget",
    "lever_errors",
]

FloatArray = npt.NDArray[np.float64]
#: The error sources the budget propagates (each with the sd the file gives it).
COVERS = (
    "constant joint offsets (encoder zeros)",
    "link lengths",
    "per-sample encoder noise (independent from sample to sample)",
)
#: Error sources of a robot's kinematics that the budget does not contain.
NOT_COVERED = (
    "joint compliance and backlash",
    "the tip offset's calibration",
    "timing between the joint log and the events",
    "the bias of A that encoder noise causes (second order in its sd)",
)
#: Samples per block of the Jacobians (their (b, 3, p) arrays stay small).
_BLOCK = 1 << 15


@dataclass(frozen=True, eq=False)
class SiteBudget:
    """The tip error at one site and the part of it kinematic uncertainty explains.

    Attributes
    ----------
    sample_index : int
        The site's sample.
    error_mm : (3,) float64
        eps at the site, mm.
    error_norm_mm : float
        ``|eps|``, mm: the fixed-fulcrum model error.
    cov_mm2 : (3, 3) float64
        Covariance of eps due to the constant kinematic parameters, mm^2.
    sensitivity : (3, p) float64
        ``d eps / d parameter`` (mm per rad or per mm).
    sd : (p,) float64
        The parameters' sd (rad or mm), so that ``cov_mm2 = (sensitivity * sd**2) @
        sensitivity.T``.
    noise_cov_mm2 : (3, 3) float64
        Covariance of eps due to per-sample encoder noise, mm^2 (zero without it).
    """

    sample_index: int
    error_mm: FloatArray
    error_norm_mm: float
    cov_mm2: FloatArray
    sensitivity: FloatArray
    sd: FloatArray
    noise_cov_mm2: FloatArray

    @property
    def parameter_sd_mm(self) -> float:
        """``sqrt(trace(cov_mm2))``: the constant parameters' part, mm."""
        return float(np.sqrt(max(float(np.trace(self.cov_mm2)), 0.0)))

    @property
    def encoder_noise_sd_mm(self) -> float:
        """``sqrt(trace(noise_cov_mm2))``: per-sample encoder noise's part, mm."""
        return float(np.sqrt(max(float(np.trace(self.noise_cov_mm2)), 0.0)))

    @property
    def kinematic_sd_mm(self) -> float:
        """``sqrt(trace(cov + noise_cov))``: rms size of the change of eps the robot's
        uncertainty makes (both parts), mm."""
        return float(np.hypot(self.parameter_sd_mm, self.encoder_noise_sd_mm))

    @property
    def kinematic_norm_sd_mm(self) -> float:
        """First-order sd of ``|eps|`` itself (the part of the change along eps), mm.

        From the sensitivities, ``|(e . d eps/d p) sd_p|`` with ``e = eps/|eps|``, not as
        ``sqrt(e^T cov e)``: where the change is nearly perpendicular to eps (a rigid turn of
        the whole robot) the quadratic form is a difference of terms of the size of ``cov`` and
        its square root carried rounding of up to ``sqrt(1e-16 |cov|)``, about 1e-7 mm. The
        encoder noise's part is ``e^T noise_cov e``.
        """
        if self.error_norm_mm == 0.0:
            return self.kinematic_sd_mm
        e = self.error_mm / self.error_norm_mm
        noise = max(float(e @ self.noise_cov_mm2 @ e), 0.0)
        return float(np.sqrt(np.linalg.norm((e @ self.sensitivity) * self.sd) ** 2 + noise))


@dataclass(frozen=True, eq=False)
class KinematicBudget:
    """The kinematic error budget of one session.

    Attributes
    ----------
    parameters : tuple of KinematicParameter
        What was varied (the chain's parameters).
    sd : (p,) float64
        Their standard deviations (rad for rotary offsets, mm otherwise).
    fulcrum_mm : (3,) float64
        The least-squares fulcrum A of all samples, mm.
    fulcrum_sensitivity : (3, p) float64
        ``dA / d parameter``.
    fulcrum_cov_mm2 : (3, 3) float64
        Covariance of A due to the parameters and the encoder noise, mm^2.
    sites : tuple of SiteBudget
        One per site asked for.
    noise_sd : (p,) float64
        Per-sample encoder noise of each offset parameter's joint (rad or mm; 0 for lengths).
    fulcrum_noise_cov_mm2 : (3, 3) float64
        The encoder noise's part of ``fulcrum_cov_mm2``, mm^2.
    """

    parameters: tuple[KinematicParameter, ...]
    sd: FloatArray
    fulcrum_mm: FloatArray
    fulcrum_sensitivity: FloatArray
    fulcrum_cov_mm2: FloatArray
    sites: tuple[SiteBudget, ...]
    noise_sd: FloatArray
    fulcrum_noise_cov_mm2: FloatArray

    @property
    def mean_error_norm_mm(self) -> float:
        """Mean ``|eps|`` over the sites, mm (the fixed-fulcrum model error)."""
        return float(np.mean([s.error_norm_mm for s in self.sites])) if self.sites else 0.0

    @property
    def rms_kinematic_sd_mm(self) -> float:
        """rms over the sites of the kinematic part, mm."""
        if not self.sites:
            return 0.0
        return float(np.sqrt(np.mean([s.kinematic_sd_mm**2 for s in self.sites])))

    @property
    def rms_encoder_noise_sd_mm(self) -> float:
        """rms over the sites of the per-sample encoder noise's part, mm."""
        if not self.sites:
            return 0.0
        return float(np.sqrt(np.mean([s.encoder_noise_sd_mm**2 for s in self.sites])))

    @property
    def kinematic_share(self) -> float:
        """``sum trace(cov eps_k) / sum |eps_k|^2``: the share of the mean squared tip error
        that the kinematic uncertainty could account for."""
        total = sum(s.error_norm_mm**2 for s in self.sites)
        if total == 0.0:
            return 0.0
        return float(sum(s.kinematic_sd_mm**2 for s in self.sites) / total)

    def to_json_dict(self, site_labels: Sequence[str]) -> dict[str, Any]:
        """The ``kinematic_budget`` section of ``analyze --json`` (schema in data_schema/).

        Parameters
        ----------
        site_labels : sequence of str
            One label per site, in order.
        """
        if len(site_labels) != len(self.sites):
            raise InvalidInputError(f"{len(site_labels)} labels for {len(self.sites)} sites")
        contrib = self.parameter_contributions_mm()
        return {
            "method": "first order through the Jacobian of the forward kinematics; A of all "
            "samples (least squares)",
            "covers": list(COVERS),
            "not_covered": list(NOT_COVERED),
            "parameters": [
                {
                    "joint": p.joint,
                    "kind": p.kind,
                    "unit": p.unit,
                    "sd": float(sd),
                    "noise_sd": float(nsd),
                    "rms_contribution_mm": float(c),
                }
                for p, sd, nsd, c in zip(
                    self.parameters, self.sd, self.noise_sd, contrib, strict=True
                )
            ],
            "fulcrum_mm": [float(x) for x in self.fulcrum_mm],
            "fulcrum_cov_mm2": [[float(x) for x in row] for row in self.fulcrum_cov_mm2],
            "sites": [
                {
                    "site": label,
                    "error_norm_mm": s.error_norm_mm,
                    "kinematic_sd_mm": s.kinematic_sd_mm,
                    "parameter_sd_mm": s.parameter_sd_mm,
                    "encoder_noise_sd_mm": s.encoder_noise_sd_mm,
                    "kinematic_norm_sd_mm": s.kinematic_norm_sd_mm,
                }
                for label, s in zip(site_labels, self.sites, strict=True)
            ],
            "mean_error_norm_mm": self.mean_error_norm_mm,
            "rms_kinematic_sd_mm": self.rms_kinematic_sd_mm,
            "rms_encoder_noise_sd_mm": self.rms_encoder_noise_sd_mm,
            "kinematic_share": self.kinematic_share,
        }

    def parameter_contributions_mm(self) -> FloatArray:
        """(p,) rms over the sites of each constant parameter's part of the kinematic sd, mm
        (the encoder noise is apart: :attr:`rms_encoder_noise_sd_mm`)."""
        if not self.sites:
            return np.zeros(self.sd.shape)
        per = np.array([np.linalg.norm(s.sensitivity * self.sd, axis=0) for s in self.sites])
        return np.asarray(np.sqrt(np.mean(per**2, axis=0)), dtype=np.float64)


def lever_errors(
    wrist_mm: FloatArray, axis: FloatArray, tip_mm: FloatArray, index: npt.NDArray[np.intp]
) -> tuple[FloatArray, FloatArray]:
    """The least-squares fulcrum of all lines and eps at the samples ``index``.

    Parameters
    ----------
    wrist_mm, axis, tip_mm : (n, 3) float64
        W (mm), unit u, T (mm).
    index : (k,) int
        Samples to compute eps at.

    Returns
    -------
    fulcrum_mm : (3,) float64
    error_mm : (k, 3) float64
        ``eps = T - W - L (A - W) / |A - W|``.
    """
    s = wrist_mm.shape[0] * np.eye(3) - axis.T @ axis
    b = wrist_mm.sum(axis=0) - axis.T @ np.einsum("ij,ij->i", axis, wrist_mm)
    fulcrum = np.linalg.solve(s, b)
    w, t = wrist_mm[index], tip_mm[index]
    d = fulcrum - w
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    length = np.linalg.norm(t - w, axis=1, keepdims=True)
    return fulcrum, t - w - length * n


def _fulcrum_terms(u: FloatArray, d: FloatArray, dw: FloatArray, du: FloatArray) -> FloatArray:
    """``m_i = P_i dW_i + (du_i u_i^T + u_i du_i^T) d_i`` per sample, ``(n, 3, p)``: sample i's
    part of ``S dA`` (``d = A - W``)."""
    # P_i dW_i = dW_i - u_i (u_i . dW_i)
    m = dw - np.einsum("ni,np->nip", u, np.einsum("nj,njp->np", u, dw))
    # (du_i u_i^T + u_i du_i^T) d_i = du_i (u_i . d_i) + u_i (du_i . d_i)
    m += du * np.einsum("ni,ni->n", u, d)[:, None, None]
    m += np.einsum("ni,np->nip", u, np.einsum("nip,ni->np", du, d))
    return np.asarray(m, dtype=np.float64)


@fill_doc
def kinematic_budget(
    chain: KinematicChain,
    q: npt.ArrayLike,
    sd: npt.ArrayLike,
    site_index: npt.ArrayLike,
    *,
    wrist_link: str,
    probe_axis: npt.ArrayLike = (0.0, 0.0, 1.0),
    tip_offset_mm: npt.ArrayLike = (0.0, 0.0, 0.0),
    noise_sd: npt.ArrayLike | None = None,
) -> KinematicBudget:
    """First-order propagation of kinematic uncertainty to A and eps at each site.

    Parameters
    ----------
    chain : KinematicChain
        From the base to the probe link; the probe link's origin plus ``tip_offset_mm`` (in
        its frame) is T, its ``probe_axis`` is u.
    %(joint_q)s
    sd : (p,) array_like
        Standard deviation of each of ``chain.parameters`` (rad, mm); 0 leaves one out.
    site_index : (k,) array_like of int
        Samples of the biopsy sites.
    wrist_link : str
        The link whose origin is W.
    probe_axis : (3,) array_like
        Unit probe axis in the probe link's frame.
    tip_offset_mm : (3,) array_like
        Tip in the probe link's frame, mm.
    noise_sd : (p,) array_like, optional
        Per-sample encoder noise: the sd of each reading of the joint of each offset
        parameter (rad, mm), independent from sample to sample; 0 for the length parameters.
        None: no noise.

    Returns
    -------
    KinematicBudget

    Raises
    ------
    InvalidInputError
        ``sd`` or ``noise_sd`` of the wrong length or negative, noise on a length parameter,
        sites out of range, or the lines do not determine A.
    """
    params = chain.parameters
    sd_arr = np.asarray(sd, dtype=np.float64)
    if sd_arr.shape != (len(params),) or not np.isfinite(sd_arr).all() or (sd_arr < 0).any():
        raise InvalidInputError(
            f"sd has shape {sd_arr.shape}: expected {len(params)} finite values >= 0, one per "
            "kinematic parameter of the chain"
        )
    noise = np.zeros(len(params)) if noise_sd is None else np.asarray(noise_sd, dtype=np.float64)
    if noise.shape != (len(params),) or not np.isfinite(noise).all() or (noise < 0).any():
        raise InvalidInputError(
            f"noise_sd has shape {noise.shape}: expected {len(params)} finite values >= 0, one "
            "per kinematic parameter of the chain"
        )
    if any(x > 0 and par.kind != "offset" for par, x in zip(params, noise, strict=True)):
        raise InvalidInputError("noise_sd: encoder noise applies to joint offsets, not lengths")
    q_arr = np.asarray(q, dtype=np.float64)
    n = q_arr.shape[0]
    sites = np.asarray(site_index, dtype=np.intp).reshape(-1)
    if sites.size and (sites.min() < 0 or sites.max() >= n):
        raise InvalidInputError(f"site_index must lie in [0, {n}), got {sites.tolist()}")
    axis_local = np.asarray(probe_axis, dtype=np.float64)
    offset = np.asarray(tip_offset_mm, dtype=np.float64)

    # pass 1: W, u, T and their sensitivities, block by block; sums for A and dA
    p = len(params)
    wrist = np.empty((n, 3))
    axis = np.empty((n, 3))
    tip = np.empty((n, 3))
    d_wrist = np.empty((sites.size, 3, p))
    d_tip = np.empty((sites.size, 3, p))
    d_axis = np.empty((sites.size, 3, p))
    blocks: list[tuple[int, int, FloatArray, FloatArray]] = []  # (a, b, dW, du) per block
    for a in range(0, n, _BLOCK):
        b = min(a + _BLOCK, n)
        fw, jw, _ = chain.parameter_jacobian(q_arr[a:b], wrist_link)
        fp, jp, jr = chain.parameter_jacobian(q_arr[a:b], chain.tip_link)
        u = fp.rotation @ axis_local
        lever = fp.rotation @ offset
        du = np.cross(jr, u[:, :, None], axisa=1, axisb=1, axisc=1)
        dt = jp + np.cross(jr, lever[:, :, None], axisa=1, axisb=1, axisc=1)
        wrist[a:b], axis[a:b], tip[a:b] = fw.position_mm, u, fp.position_mm + lever
        here = (sites >= a) & (sites < b)
        d_wrist[here] = jw[sites[here] - a]
        d_tip[here] = dt[sites[here] - a]
        d_axis[here] = du[sites[here] - a]
        blocks.append((a, b, jw, du))
    s = n * np.eye(3) - axis.T @ axis
    if np.linalg.cond(s) > 1e12:
        raise InvalidInputError("the probe axes do not determine the fulcrum (parallel lines)")
    fulcrum = np.linalg.solve(s, wrist.sum(axis=0) - axis.T @ np.einsum("ij,ij->i", axis, wrist))
    rhs = np.zeros((3, p))
    noise_var = noise**2
    noisy = noise_var > 0
    noise_sum = np.zeros((3, 3))  # sum_i m_i diag(noise^2) m_i^T
    for a, b, jw, du in blocks:
        m = _fulcrum_terms(axis[a:b], fulcrum - wrist[a:b], jw, du)
        rhs += m.sum(axis=0)
        if noisy.any():
            mn = m[:, :, noisy]
            noise_sum += np.einsum("nip,p,njp->ij", mn, noise_var[noisy], mn)
    d_fulcrum = np.linalg.solve(s, rhs)
    var = sd_arr**2
    s_inv = np.linalg.inv(s)
    fulcrum_noise_cov = s_inv @ noise_sum @ s_inv
    fulcrum_cov = (d_fulcrum * var) @ d_fulcrum.T + fulcrum_noise_cov
    site_terms = _fulcrum_terms(axis[sites], fulcrum - wrist[sites], d_wrist, d_axis)

    out = []
    for k, i in enumerate(sites.tolist()):
        w, t = wrist[i], tip[i]
        d = fulcrum - w
        r = float(np.linalg.norm(d))
        nvec = d / r
        length = float(np.linalg.norm(t - w))
        dw, dt = d_wrist[k], d_tip[k]
        dl = ((t - w) / length) @ (dt - dw)
        proj = np.eye(3) - np.outer(nvec, nvec)
        c = length * proj / r  # d T_r / d A
        own = dt - (dw + np.outer(nvec, dl) - c @ dw)  # the site formula with dA = 0
        g = own - c @ d_fulcrum
        # encoder noise: the site's own reading, A's average of all, and delta_k's share in A
        cross = (own * noise_var) @ site_terms[k].T @ s_inv @ c.T
        noise_cov = (own * noise_var) @ own.T + c @ fulcrum_noise_cov @ c.T - cross - cross.T
        eps = t - w - length * nvec
        out.append(
            SiteBudget(
                sample_index=i,
                error_mm=eps,
                error_norm_mm=float(np.linalg.norm(eps)),
                cov_mm2=(g * var) @ g.T,
                sensitivity=g,
                sd=sd_arr,
                noise_cov_mm2=noise_cov,
            )
        )
    return KinematicBudget(
        parameters=params,
        sd=sd_arr,
        fulcrum_mm=fulcrum,
        fulcrum_sensitivity=d_fulcrum,
        fulcrum_cov_mm2=fulcrum_cov,
        sites=tuple(out),
        noise_sd=noise,
        fulcrum_noise_cov_mm2=fulcrum_noise_cov,
    )
