"""One session's fixed-fulcrum analysis (paper §2.2-2.3): fit A, tip errors, per-site results.

:func:`analyze_session` is what ``fulcrum-analysis analyze`` and the report run on every session:

1. the fulcrum A of all the probe axes of the session (plain least squares, the paper's method,
   or the robust fit of :func:`~fulcrum_analysis.core.fulcrum.fit_fulcrum_robust`);
2. the lever-model tip ``T_ri`` and the tip error ``eps_i = T_i - T_ri`` of every sample;
3. the same at every biopsy event, at the pose sample nearest the event's stamp, with the tip
   error covariance that the uncertainty of A alone would explain;
4. optionally the moving fulcrum over a sliding window (``window_s``), whose motion is reported
   perpendicular to the session's mean probe axis (lateral: well determined) and along it
   (axial: mostly estimation wander, since a pivoting probe determines A badly along itself).

Uncertainty: ``fit.cov_mm2`` is the covariance of DESIGN.md §1 for independent line noise; samples
of a recording are serially correlated, so ``fit.cov_serial_mm2`` (and each window's
``cov_serial_mm2``) also gives the covariance with an AR(1) effective sample size (see
:mod:`fulcrum_analysis.core.fulcrum`).

The result is a frozen :class:`SessionAnalysis` with a tidy per-site table
(:meth:`SessionAnalysis.sites_frame`) and the JSON document of ``analyze --json``
(:meth:`SessionAnalysis.to_json_dict`, schema ``data_schema/analyze-output.schema.json``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from fulcrum_analysis.core.accuracy import TipErrors, predicted_tip_cov_mm2, tip_errors
from fulcrum_analysis.core.fulcrum import (
    FulcrumFit,
    RobustFulcrumFit,
    fit_fulcrum,
    fit_fulcrum_robust,
)
from fulcrum_analysis.core.moving import FulcrumTrajectory, track_fulcrum
from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError
from fulcrum_analysis.session import Session
from fulcrum_analysis.sites import site_kind

__all__ = [
    "ANALYSIS_SCHEMA_VERSION",
    "ESTIMATORS",
    "SITE_FRAME_COLUMNS",
    "Estimator",
    "SessionAnalysis",
    "SiteResult",
    "analyze_session",
]

Estimator = Literal["lsq", "robust"]
#: The fulcrum estimators :func:`analyze_session` knows.
ESTIMATORS: tuple[str, ...] = ("lsq", "robust")
#: Version of the ``analyze --json`` document (``schema_version`` field).
ANALYSIS_SCHEMA_VERSION = "1"
#: Columns of :meth:`SessionAnalysis.sites_frame`.
SITE_FRAME_COLUMNS: tuple[str, ...] = ("patient", "site", "kind", "t_s", "ex", "ey", "ez", "norm")


@dataclass(frozen=True, eq=False)
class SiteResult:
    """The lever-model tip error at one biopsy event.

    Attributes
    ----------
    site : str
        Site label (``RBL`` ... or ``T1`` ...).
    kind : str
        ``"systematic"`` or ``"targeted"``.
    t_s : float
        Event time, s from the session's first sample.
    sample_index : int
        Index of the pose sample nearest the event's stamp.
    sample_offset_s : float
        That sample's time minus the event's, s.
    wrist_mm : (3,) float64
        Wrist centre W at that sample, mm.
    tip_mm : (3,) float64
        Measured tip T, mm.
    predicted_tip_mm : (3,) float64
        Lever-model tip T_r, mm.
    error_mm : (3,) float64
        ``eps = T - T_r``, mm.
    error_norm_mm : float
        ``|eps|``, mm.
    predicted_cov_mm2 : (3, 3) float64
        Covariance of T_r due to the uncertainty of A alone, mm^2, from ``fit.cov_mm2``
        (independent line noise: a lower bound on a recording).
    predicted_cov_serial_mm2 : (3, 3) float64
        The same from ``fit.cov_serial_mm2`` (serially correlated residuals), mm^2.
    """

    site: str
    kind: str
    t_s: float
    sample_index: int
    sample_offset_s: float
    wrist_mm: npt.NDArray[np.float64]
    tip_mm: npt.NDArray[np.float64]
    predicted_tip_mm: npt.NDArray[np.float64]
    error_mm: npt.NDArray[np.float64]
    error_norm_mm: float
    predicted_cov_mm2: npt.NDArray[np.float64]
    predicted_cov_serial_mm2: npt.NDArray[np.float64]

    @property
    def predicted_sd_mm(self) -> float:
        """``sqrt(trace(predicted_cov_mm2))``: rms tip error that A's uncertainty explains, mm."""
        return float(np.sqrt(max(float(np.trace(self.predicted_cov_mm2)), 0.0)))

    @property
    def predicted_sd_serial_mm(self) -> float:
        """``sqrt(trace(predicted_cov_serial_mm2))``, mm: the honest one for a recording."""
        return float(np.sqrt(max(float(np.trace(self.predicted_cov_serial_mm2)), 0.0)))


@dataclass(frozen=True, eq=False)
class SessionAnalysis:
    """The fixed-fulcrum analysis of one session.

    Attributes
    ----------
    patient_id : str
        The session's pseudonym.
    source_path : str or None
        The file analysed, if any.
    n_samples : int
        Pose samples used.
    duration_s : float
        First to last sample, s.
    estimator : {"lsq", "robust"}
        How A was fitted.
    window_s : float or None
        Moving-fulcrum window, s, if one was asked for.
    fit : FulcrumFit
        The fulcrum fit (for ``"robust"``: the least-squares fit on the inliers).
    robust : RobustFulcrumFit or None
        The robust fit's details (inlier mask, scale) for ``"robust"``.
    t_s : (n,) float64
        Sample times, s.
    errors : TipErrors
        Lever-model tip and tip error of every sample.
    sites : tuple of SiteResult
        One per biopsy event, in time order.
    moving : FulcrumTrajectory or None
        Moving fulcrum, if ``window_s`` was given.
    """

    patient_id: str
    source_path: str | None
    n_samples: int
    duration_s: float
    estimator: str
    window_s: float | None
    fit: FulcrumFit
    robust: RobustFulcrumFit | None
    t_s: npt.NDArray[np.float64]
    errors: TipErrors
    sites: tuple[SiteResult, ...]
    moving: FulcrumTrajectory | None

    @property
    def site_error_norms_mm(self) -> npt.NDArray[np.float64]:
        """(k,) ``|eps|`` at each biopsy event, mm."""
        return np.array([s.error_norm_mm for s in self.sites], dtype=np.float64)

    @property
    def error_basis(self) -> str:
        """``"sites"`` if the session has biopsy events, else ``"samples"``."""
        return "sites" if self.sites else "samples"

    def _basis_norms(self) -> npt.NDArray[np.float64]:
        return self.site_error_norms_mm if self.sites else self.errors.error_norm_mm

    @property
    def mean_error_norm_mm(self) -> float:
        """Mean ``|eps|`` over the biopsy sites (over all samples if there are none), mm."""
        return float(self._basis_norms().mean())

    @property
    def median_error_norm_mm(self) -> float:
        """Median ``|eps|`` over the sites (or samples), mm."""
        return float(np.median(self._basis_norms()))

    @property
    def max_error_norm_mm(self) -> float:
        """Largest ``|eps|`` over the sites (or samples), mm."""
        return float(self._basis_norms().max())

    def sites_frame(self) -> pd.DataFrame:
        """Tidy table, one row per biopsy event.

        Columns: ``patient``, ``site``, ``kind``, ``t_s`` (s), ``ex``, ``ey``, ``ez`` (eps, mm),
        ``norm`` (``|eps|``, mm). Empty (with these columns) when there are no events.
        """
        rows = {
            "patient": [self.patient_id] * len(self.sites),
            "site": [s.site for s in self.sites],
            "kind": [s.kind for s in self.sites],
            "t_s": np.array([s.t_s for s in self.sites], dtype=np.float64),
            "ex": np.array([s.error_mm[0] for s in self.sites], dtype=np.float64),
            "ey": np.array([s.error_mm[1] for s in self.sites], dtype=np.float64),
            "ez": np.array([s.error_mm[2] for s in self.sites], dtype=np.float64),
            "norm": self.site_error_norms_mm,
        }
        return pd.DataFrame(rows, columns=list(SITE_FRAME_COLUMNS))

    def samples_frame(self) -> pd.DataFrame:
        """Tip error of every sample: ``t_s``, ``ex``, ``ey``, ``ez``, ``norm`` (s, mm)."""
        eps = self.errors.error_mm
        return pd.DataFrame(
            {
                "t_s": self.t_s,
                "ex": eps[:, 0],
                "ey": eps[:, 1],
                "ez": eps[:, 2],
                "norm": self.errors.error_norm_mm,
            }
        )

    def to_json_dict(self) -> dict[str, Any]:
        """The ``analyze --json`` document (``data_schema/analyze-output.schema.json``).

        Plain JSON types only (no numpy), finite numbers only.
        """
        fit = self.fit
        doc: dict[str, Any] = {
            "schema_version": ANALYSIS_SCHEMA_VERSION,
            "patient_id": self.patient_id,
            "source_path": self.source_path,
            "n_samples": self.n_samples,
            "duration_s": self.duration_s,
            "estimator": self.estimator,
            "window_s": self.window_s,
            "fulcrum_mm": _floats(fit.fulcrum_mm),
            "fulcrum_cov_mm2": _floats(fit.cov_mm2),
            "fulcrum_sd_mm": _floats(fit.sd_mm),
            "fulcrum_cov_serial_mm2": _floats(fit.cov_serial_mm2),
            "fulcrum_sd_serial_mm": _floats(fit.sd_serial_mm),
            "residual_lag1_autocorrelation": fit.lag1_autocorrelation,
            "n_effective_lines": fit.n_effective,
            "conditioning": {
                "eigenvalues": _floats(fit.eigenvalues),
                "condition_number": float(fit.condition_number),
                "weakest_direction": _floats(fit.eigenvectors[:, 0]),
            },
            "n_lines": fit.n,
            "line_rms_mm": fit.rms_mm,
            "line_sigma_mm": fit.sigma_mm,
            "behind_wrist": fit.behind_wrist,
            "n_behind_wrist": fit.n_behind_wrist,
            "robust": None,
            "sites": [
                {
                    "site": s.site,
                    "kind": s.kind,
                    "t_s": s.t_s,
                    "sample_index": s.sample_index,
                    "sample_offset_s": s.sample_offset_s,
                    "wrist_mm": _floats(s.wrist_mm),
                    "tip_mm": _floats(s.tip_mm),
                    "predicted_tip_mm": _floats(s.predicted_tip_mm),
                    "error_mm": _floats(s.error_mm),
                    "error_norm_mm": s.error_norm_mm,
                    "predicted_cov_mm2": _floats(s.predicted_cov_mm2),
                    "predicted_sd_mm": s.predicted_sd_mm,
                    "predicted_cov_serial_mm2": _floats(s.predicted_cov_serial_mm2),
                    "predicted_sd_serial_mm": s.predicted_sd_serial_mm,
                }
                for s in self.sites
            ],
            "n_sites": len(self.sites),
            "error_basis": self.error_basis,
            "mean_error_norm_mm": self.mean_error_norm_mm,
            "median_error_norm_mm": self.median_error_norm_mm,
            "max_error_norm_mm": self.max_error_norm_mm,
            "samples": {
                "mean_error_norm_mm": self.errors.mean_norm_mm,
                "median_error_norm_mm": self.errors.median_norm_mm,
                "max_error_norm_mm": self.errors.max_norm_mm,
                "rms_error_norm_mm": self.errors.rms_norm_mm,
            },
            "moving_fulcrum": None,
        }
        if self.robust is not None:
            doc["robust"] = {
                "n_inliers": int(np.count_nonzero(self.robust.inliers)),
                "n_outliers": self.robust.n_outliers,
                "scale_mm": self.robust.scale_mm,
                "tuning": self.robust.tuning,
                "converged": self.robust.converged,
            }
        if self.moving is not None:
            mv = self.moving
            doc["moving_fulcrum"] = {
                "window_s": mv.window_s,
                "min_spread_deg": mv.min_spread_deg,
                "n_windows": mv.m,
                "n_valid": int(np.count_nonzero(mv.valid)),
                "mean_axis": _floats(mv.mean_axis),
                "lateral_travel_mm": mv.lateral_travel_mm,
                "lateral_span_mm": mv.lateral_span_mm,
                "axial_span_mm": mv.axial_span_mm,
                "travel_mm": mv.travel_mm,
                "span_mm": mv.span_mm,
            }
        return doc


def _floats(a: npt.ArrayLike) -> Any:
    return np.asarray(a, dtype=np.float64).tolist()


def _site_results(
    session: Session, fit: FulcrumFit, errors: TipErrors, t_s: npt.NDArray[np.float64]
) -> tuple[SiteResult, ...]:
    if not session.events:
        return ()
    idx = session.event_indices()
    ev_t = session.event_t_s
    # Session itself refuses an event with no pose sample near it (in a gap or outside)
    cov, cov_serial = (
        predicted_tip_cov_mm2(session.wrist_mm[idx], fit.fulcrum_mm, errors.length_mm[idx], c)
        for c in (fit.cov_mm2, fit.cov_serial_mm2)
    )
    return tuple(
        SiteResult(
            site=e.site,
            kind=site_kind(e.site),
            t_s=float(ev_t[k]),
            sample_index=int(i),
            sample_offset_s=float(t_s[i] - ev_t[k]),
            wrist_mm=session.wrist_mm[i].copy(),
            tip_mm=session.tip_mm[i].copy(),
            predicted_tip_mm=errors.predicted_tip_mm[i].copy(),
            error_mm=errors.error_mm[i].copy(),
            error_norm_mm=float(errors.error_norm_mm[i]),
            predicted_cov_mm2=cov[k],
            predicted_cov_serial_mm2=cov_serial[k],
        )
        for k, (e, i) in enumerate(zip(session.events, idx, strict=True))
    )


def analyze_session(
    session: Session,
    *,
    estimator: Estimator = "lsq",
    window_s: float | None = None,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> SessionAnalysis:
    """Fit the fixed fulcrum of a session and compute the lever-model tip errors.

    Parameters
    ----------
    session : Session
        The session (its ``wrist_mm``, ``axis``, ``tip_mm`` and ``events``).
    estimator : {"lsq", "robust"}
        ``"lsq"``: closed-form least squares over all samples (the paper's method).
        ``"robust"``: RANSAC + Tukey biweight, rejecting whole samples with a wrong pose.
    window_s : float, optional
        Also track the fulcrum over a trailing window of this length, s.
    seed : int
        Seed of the robust fit's random pairs (ignored by ``"lsq"``).
    progress : callable, optional
        ``progress(done, total)`` from the moving-fulcrum tracker.

    Returns
    -------
    SessionAnalysis

    Raises
    ------
    InvalidInputError
        Unknown estimator or bad window.
    IllConditionedError
        Too few samples or (nearly) parallel probe axes.
    SessionFormatError
        A biopsy event outside the recorded poses.

    Errors name the session's file when it has one.
    """
    if estimator not in ESTIMATORS:
        raise InvalidInputError(
            f"unknown estimator {estimator!r}: expected one of {', '.join(ESTIMATORS)}"
        )
    try:
        robust = None
        if estimator == "robust":
            robust = fit_fulcrum_robust(session.wrist_mm, session.axis, rng=seed)
            fit = robust.fit
        else:
            fit = fit_fulcrum(session.wrist_mm, session.axis)
        t_s = session.t_s
        errors = tip_errors(session.wrist_mm, session.tip_mm, fit.fulcrum_mm)
        sites = _site_results(session, fit, errors, t_s)
        moving = None
        if window_s is not None:
            moving = track_fulcrum(
                t_s, session.wrist_mm, session.axis, window_s=window_s, progress=progress
            )
    except FulcrumAnalysisError as err:
        if session.source_path:
            raise err.with_path(session.source_path) from None
        raise
    return SessionAnalysis(
        patient_id=session.patient_id,
        source_path=session.source_path,
        n_samples=session.n_samples,
        duration_s=session.duration_s,
        estimator=estimator,
        window_s=None if window_s is None else float(window_s),
        fit=fit,
        robust=robust,
        t_s=t_s,
        errors=errors,
        sites=sites,
        moving=moving,
    )
