"""One session's fixed-fulcrum analysis (paper §2.2-2.3): fit A, tip errors, per-site results.

:func:`analyze_session` is what ``fulcrum-analysis analyze`` and the report run on every session:

1. the fulcrum A of all the probe axes of the session (plain least squares, the paper's method,
   or the robust fit of :func:`~fulcrum_analysis.core.fulcrum.fit_fulcrum_robust`);
2. the lever-model tip ``T_ri`` and the tip error ``eps_i = T_i - T_ri`` of every sample;
3. the same at every biopsy event, at the pose sample nearest the event's stamp, with the tip
   error covariance that the uncertainty of A alone would explain;
4. optionally the moving fulcrum over a sliding window (``window_s``), whose motion is reported
   perpendicular to the session's mean probe axis (lateral: well determined) and along it
   (axial: mostly estimation wander, since a pivoting probe determines A badly along itself);
5. the locked holds, detected from the wrist's motion (:mod:`fulcrum_analysis.core.holds`): each
   site says whether its core was taken inside one (``in_hold``, ``hold_s``);
6. A and the per-site errors under every *fulcrum definition* (:data:`FULCRUM_DEFINITIONS`): which
   samples A is fitted on. ``all``: every sample (the paper's, in-sample); ``survey``: the samples
   before the first core (A registered before any core: the prospective question); ``holds``: the
   samples inside the locked holds; ``sites``: the pose sample nearest each core (one line per
   core); ``cross``: leave one core out, the error of core i with A fitted on every sample except
   those within ``cross_exclude_s`` of core i (:mod:`fulcrum_analysis.core.crossval`, O(n)).
   ``fulcrum_from`` names the primary definition, which fills ``fit``, ``errors`` and ``sites``
   (``cross`` has no single A: its ``fit`` and ``errors`` are those of ``all``, its sites' errors
   are out of sample). A definition that cannot be computed (no sample before the first core, too
   few lines, ill-conditioned) has no numbers and a ``reason``. Every definition uses the chosen
   estimator, except ``cross``, which is least squares (running sums have no robust form).

Uncertainty: ``fit.cov_mm2`` is the covariance of docs/models/fulcrum.md for independent line
noise; samples
of a recording are serially correlated, so ``fit.cov_serial_mm2`` (and each window's
``cov_serial_mm2``) also gives the covariance with an AR(1) effective sample size (see
:mod:`fulcrum_analysis.core.fulcrum`).

The result is a frozen :class:`SessionAnalysis` with a tidy per-site table
(:meth:`SessionAnalysis.sites_frame`) and the JSON document of ``analyze --json``
(:meth:`SessionAnalysis.to_json_dict`, schema ``data_schema/analyze-output.schema.json``).

The session's arrays were checked once, when the :class:`~fulcrum_analysis.session.Session` was
built: the core is called with ``trusted=True`` (:mod:`fulcrum_analysis.core.checks`), which
skips its checks of them and none of its computations (the same numbers, bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis._text import summary_html, summary_repr
from fulcrum_analysis.core.accuracy import (
    ERROR_STATISTICS,
    TipErrors,
    error_norm_sd_mm,
    error_norm_statistics,
    predicted_tip_cov_mm2,
    tip_errors,
)
from fulcrum_analysis.core.checks import NON_NEGATIVE, check_option
from fulcrum_analysis.core.crossval import DEFAULT_EXCLUDE_S, leave_one_out_fulcrum
from fulcrum_analysis.core.definitions import (
    DEFAULT_DEFINITION,
    DEFINITIONS,
    Samples,
    definition,
)
from fulcrum_analysis.core.fulcrum import (
    DEFAULT_FULCRUM_ESTIMATOR,
    FULCRUM_ESTIMATORS,
    FulcrumFit,
    RobustFulcrumFit,
    fulcrum_estimator,
)
from fulcrum_analysis.core.holds import Holds, detect_holds
from fulcrum_analysis.core.moving import FulcrumTrajectory, track_fulcrum
from fulcrum_analysis.errors import FulcrumAnalysisError, IllConditionedError, InvalidInputError
from fulcrum_analysis.session import Session
from fulcrum_analysis.sites import site_kind

__all__ = [
    "ANALYSIS_SCHEMA_VERSION",
    "CROSS_VARIANTS",
    "FULCRUM_DEFINITIONS",
    "FULCRUM_ESTIMATORS",
    "SITE_FRAME_COLUMNS",
    "DefinitionSite",
    "Estimator",
    "FulcrumDefinition",
    "FulcrumFrom",
    "SessionAnalysis",
    "SiteResult",
    "analyze_session",
    "moving_fulcrum_json",
]

#: A name of :data:`FULCRUM_ESTIMATORS` (the registry of
#: :mod:`fulcrum_analysis.core.fulcrum`: an estimator added there is known here).
Estimator = str
#: A name of :data:`~fulcrum_analysis.core.definitions.DEFINITIONS`.
FulcrumFrom = str
#: The names of the fulcrum definitions, the paper's first (see the module docstring), in the
#: order of :data:`fulcrum_analysis.core.definitions.DEFINITIONS`, the registry.
FULCRUM_DEFINITIONS: tuple[str, ...] = tuple(DEFINITIONS)
#: The other choices of what ``cross`` leaves out, for the sensitivity table: name -> (half-width
#: of the window, s; whether the core's whole hold is left out too). ``cross`` itself leaves out
#: the core's hold and ``cross_exclude_s`` around it; these leave out a window only, so part of a
#: long hold stays in the fit (``cross_window_15s`` is ``cross`` before issue 21).
CROSS_VARIANTS: Mapping[str, tuple[float, bool]] = {
    "cross_window_15s": (15.0, False),
    "cross_window_30s": (30.0, False),
    "cross_window_60s": (60.0, False),
}
#: Version of the ``analyze --json`` document (``schema_version`` field).
ANALYSIS_SCHEMA_VERSION = "1"
#: Columns of :meth:`SessionAnalysis.sites_frame`.
SITE_FRAME_COLUMNS: tuple[str, ...] = (
    "patient",
    "site",
    "kind",
    "t_s",
    "ex_mm",
    "ey_mm",
    "ez_mm",
    "error_norm_mm",
    "error_norm_sd_serial_mm",
)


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
    in_hold : bool
        Whether the core was taken inside a detected locked hold.
    hold_s : float or None
        That hold's duration, s (None outside a hold).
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
    in_hold: bool = False
    hold_s: float | None = None

    @property
    def predicted_sd_mm(self) -> float:
        """``sqrt(trace(predicted_cov_mm2))``: rms tip error that A's uncertainty explains, mm."""
        return float(np.sqrt(max(float(np.trace(self.predicted_cov_mm2)), 0.0)))

    @property
    def predicted_sd_serial_mm(self) -> float:
        """``sqrt(trace(predicted_cov_serial_mm2))``, mm: the rms length of the tip's 3D error
        that A's serial uncertainty explains, not the sd of ``|eps|`` (see
        :attr:`error_norm_sd_serial_mm`)."""
        return float(np.sqrt(max(float(np.trace(self.predicted_cov_serial_mm2)), 0.0)))

    @property
    def error_norm_sd_serial_mm(self) -> float:
        """sd of ``|eps|`` that A's serial uncertainty explains, to first order, mm.

        ``sqrt(u^T C u)`` with ``u = eps / |eps|`` and ``C = predicted_cov_serial_mm2``: the
        covariance projected on eps's direction (only the part of a change of eps along eps
        changes its norm). Smaller than :attr:`predicted_sd_serial_mm`, which counts the
        perpendicular parts too. At ``|eps| = 0`` (no direction) it is that sqrt of the trace.
        """
        return error_norm_sd_mm(self.error_mm, self.predicted_cov_serial_mm2)


@dataclass(frozen=True, eq=False)
class DefinitionSite:
    """The tip error at one core under one fulcrum definition.

    Attributes
    ----------
    site : str
        Site label.
    error_mm : (3,) float64
        ``eps = T - T_r`` at the core's pose sample, mm.
    error_norm_mm : float
        ``|eps|``, mm.
    fulcrum_mm : (3,) float64 or None
        The A this core's error used, for ``cross`` (its own leave-one-out fit); None otherwise.
    """

    site: str
    error_mm: npt.NDArray[np.float64]
    error_norm_mm: float
    fulcrum_mm: npt.NDArray[np.float64] | None = None


@dataclass(frozen=True, eq=False)
class FulcrumDefinition:
    """A and the per-site tip errors under one fulcrum definition.

    Attributes
    ----------
    name : str
        One of :data:`FULCRUM_DEFINITIONS`.
    fit : FulcrumFit or None
        The fit on the definition's samples; None for ``cross`` (one A per core) and when the
        definition could not be computed.
    n_samples : int
        Samples the definition selects (for ``cross``: the fewest any fold was fitted on).
    sites : tuple of DefinitionSite
        One per core, in time order (empty if not computed).
    reason : str or None
        Why the definition could not be computed; None if it was.
    """

    name: str
    fit: FulcrumFit | None
    n_samples: int
    sites: tuple[DefinitionSite, ...]
    reason: str | None = None

    @property
    def computed(self) -> bool:
        """True when the definition has numbers."""
        return self.reason is None

    @property
    def mean_error_norm_mm(self) -> float | None:
        """Mean ``|eps|`` over the cores, mm (None if not computed or no core)."""
        if not self.computed or not self.sites:
            return None
        return float(np.mean([s.error_norm_mm for s in self.sites]))

    def to_json_dict(self) -> dict[str, Any]:
        """The definition's entry of ``analyze --json`` ``definitions``."""
        fit = self.fit
        return {
            "fulcrum_mm": None if fit is None else _floats(fit.fulcrum_mm),
            "fulcrum_cov_serial_mm2": None if fit is None else _floats(fit.cov_serial_mm2),
            "n_samples": self.n_samples,
            "mean_error_norm_mm": self.mean_error_norm_mm,
            "sites": [
                {
                    "site": s.site,
                    "error_mm": _floats(s.error_mm),
                    "error_norm_mm": s.error_norm_mm,
                    **({} if s.fulcrum_mm is None else {"fulcrum_mm": _floats(s.fulcrum_mm)}),
                }
                for s in self.sites
            ],
            "reason": self.reason,
        }


@fill_doc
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
    %(estimator)s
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
    %(fulcrum_from)s
    definitions : mapping of str to FulcrumDefinition
        Every definition of :data:`FULCRUM_DEFINITIONS`, in that order.
    holds : Holds or None
        The locked holds detected from the wrist's motion.
    cross_exclude_s : float
        Half-width of the window ``cross`` leaves out around each core (with the core's hold), s.
    source : str
        The session's metadata ``source`` (``clinical``, ``synthetic``, ``lab``; ``""`` if
        absent). A ``lab`` session has no per-site tip errors: :attr:`is_lab`.
    cross_variants : mapping of str to FulcrumDefinition
        ``cross`` under each choice of :data:`CROSS_VARIANTS` (window only, no hold).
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
    fulcrum_from: str = "all"
    definitions: Mapping[str, FulcrumDefinition] = field(default_factory=dict)
    holds: Holds | None = None
    cross_exclude_s: float = DEFAULT_EXCLUDE_S
    cross_variants: Mapping[str, FulcrumDefinition] = field(default_factory=dict)
    source: str = ""

    @property
    def is_lab(self) -> bool:
        """A lab recording: the fulcrum and its uncertainty, no per-site tip errors."""
        return self.source == "lab"

    @property
    def behind_wrist_note(self) -> str | None:
        """One line when A lies behind the pose's origin on some line, else None.

        The pose's origin must be outside the patient (the shaft's frame: a flange, a marker
        body, the last link before the wrist). A frame after a bending wrist (the tip or jaw
        frame) has its origin inside, beyond the fulcrum, so A projects behind it on every line;
        so does a reversed probe axis. The lines of such a frame are not told from a fulcrum
        that moves with the axis by how near they meet (docs/guide/recordings.md).
        """
        fit = self.fit
        if not fit.behind_wrist:
            return None
        return (
            f"A lies behind the wrist on {fit.n_behind_wrist} of {fit.n} lines: not a physical "
            "fulcrum (a reversed --probe-axis, or a pose that is not the instrument's shaft "
            "frame: a tip frame after a bending wrist misplaces the fulcrum, see "
            "data_schema/README.md)"
        )

    @property
    def fulcrum_definition(self) -> str:
        """The definition whose A fills ``fit`` (the top-level A of the JSON): ``fulcrum_from``,
        except for ``cross``, which has one A per core and leaves ``fit`` to ``all``."""
        return "all" if self.fulcrum_from == "cross" else self.fulcrum_from

    def _summary_rows(self) -> list[tuple[str, object]]:
        a, sd = self.fit.fulcrum_mm, self.fit.sd_serial_mm
        rows: list[tuple[str, object]] = [
            ("patient_id", self.patient_id),
            ("file", self.source_path or "–"),
            ("samples", self.n_samples),
            ("duration_s", f"{self.duration_s:.1f}"),
            ("estimator", self.estimator),
            ("fulcrum_from", self.fulcrum_from),
            ("A_mm", "({:.2f}, {:.2f}, {:.2f})".format(*a)),
            ("A_sd_serial_mm", "({:.2f}, {:.2f}, {:.2f})".format(*sd)),
            ("cores", len(self.sites)),
        ]
        if self.sites:
            rows.append(("mean_error_norm_mm", f"{self.mean_error_norm_mm:.2f}"))
        return rows

    def __repr__(self) -> str:
        """One line: the session, A with its serial sd, the mean ``|eps|`` (not the arrays)."""
        return summary_repr("SessionAnalysis", self._summary_rows())

    def _repr_html_(self) -> str:
        """Jupyter: the same as a small table."""
        return summary_html("SessionAnalysis", self._summary_rows())

    @property
    def sites_outside_holds(self) -> tuple[SiteResult, ...]:
        """The cores not taken inside a detected hold (a late stamp, or taken while moving)."""
        return tuple(s for s in self.sites if not s.in_hold)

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

    def error_statistics(self) -> dict[str, float]:
        """The six statistics of ``|eps|`` over the sites (over all samples if there are none),
        mm, by name: mean, median, rmse, sd (n - 1), min, max
        (:func:`~fulcrum_analysis.core.accuracy.error_norm_statistics`)."""
        return error_norm_statistics(self._basis_norms())

    @property
    def mean_error_norm_mm(self) -> float:
        """Mean ``|eps|`` over the biopsy sites (over all samples if there are none), mm."""
        return self.error_statistics()["mean"]

    @property
    def median_error_norm_mm(self) -> float:
        """Median ``|eps|`` over the sites (or samples), mm."""
        return self.error_statistics()["median"]

    @property
    def max_error_norm_mm(self) -> float:
        """Largest ``|eps|`` over the sites (or samples), mm."""
        return self.error_statistics()["max"]

    def sites_frame(self) -> pd.DataFrame:
        """Tidy table, one row per biopsy event.

        Columns: ``patient``, ``site``, ``kind``, ``t_s``, ``ex_mm``, ``ey_mm``, ``ez_mm`` (eps),
        ``error_norm_mm`` (``|eps|``) and ``error_norm_sd_serial_mm`` (the sd of ``|eps|`` that
        A's serial uncertainty explains, :attr:`SiteResult.error_norm_sd_serial_mm`). Empty (with
        these columns) when there are no events.
        """
        rows = {
            "patient": [self.patient_id] * len(self.sites),
            "site": [s.site for s in self.sites],
            "kind": [s.kind for s in self.sites],
            "t_s": np.array([s.t_s for s in self.sites], dtype=np.float64),
            "ex_mm": np.array([s.error_mm[0] for s in self.sites], dtype=np.float64),
            "ey_mm": np.array([s.error_mm[1] for s in self.sites], dtype=np.float64),
            "ez_mm": np.array([s.error_mm[2] for s in self.sites], dtype=np.float64),
            "error_norm_mm": self.site_error_norms_mm,
            "error_norm_sd_serial_mm": np.array(
                [s.error_norm_sd_serial_mm for s in self.sites], dtype=np.float64
            ),
        }
        return pd.DataFrame(rows, columns=list(SITE_FRAME_COLUMNS))

    def samples_frame(self) -> pd.DataFrame:
        """Every sample's tip error: ``t_s``, ``ex_mm``, ``ey_mm``, ``ez_mm``, ``error_norm_mm``."""
        eps = self.errors.error_mm
        return pd.DataFrame(
            {
                "t_s": self.t_s,
                "ex_mm": eps[:, 0],
                "ey_mm": eps[:, 1],
                "ez_mm": eps[:, 2],
                "error_norm_mm": self.errors.error_norm_mm,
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
            "fulcrum_from": self.fulcrum_from,
            "fulcrum_definition": self.fulcrum_definition,
            "fulcrum_mm": _floats(fit.fulcrum_mm),
            "fulcrum_cov_serial_mm2": _floats(fit.cov_serial_mm2),
            "fulcrum_sd_serial_mm": _floats(fit.sd_serial_mm),
            "fulcrum_cov_iid_lower_bound_mm2": _floats(fit.cov_mm2),
            "fulcrum_sd_iid_lower_bound_mm": _floats(fit.sd_mm),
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
                    "error_norm_sd_serial_mm": s.error_norm_sd_serial_mm,
                    "in_hold": s.in_hold,
                    "hold_s": s.hold_s,
                }
                for s in self.sites
            ],
            "n_sites": len(self.sites),
            "error_basis": self.error_basis,
            **{
                f"{name}_error_norm_mm": _finite_or_none(value)
                for name, value in self.error_statistics().items()
            },
            "samples": {
                "mean_error_norm_mm": self.errors.mean_norm_mm,
                "median_error_norm_mm": self.errors.median_norm_mm,
                "max_error_norm_mm": self.errors.max_norm_mm,
                "rms_error_norm_mm": self.errors.rms_norm_mm,
            },
            "moving_fulcrum": None,
            "holds": None if self.holds is None else _holds_json(self.holds),
            "cross_exclude_s": self.cross_exclude_s,
            "definitions": {name: d.to_json_dict() for name, d in self.definitions.items()},
            "cross_variants": {name: d.to_json_dict() for name, d in self.cross_variants.items()},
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
            doc["moving_fulcrum"] = moving_fulcrum_json(self.moving)
        doc["source"] = self.source or None
        if self.is_lab:  # no biopsy sites: no per-site number, never one over the samples
            doc["error_basis"] = None
            for name in ERROR_STATISTICS:
                doc[f"{name}_error_norm_mm"] = None
        return doc


def moving_fulcrum_json(mv: FulcrumTrajectory) -> dict[str, Any]:
    """The ``moving_fulcrum`` entry of ``analyze --json``: the tracker's summary, no arrays."""
    return {
        "window_s": mv.window_s,
        "min_spread_deg": mv.min_spread_deg,
        "n_windows": mv.m,
        "n_valid": int(np.count_nonzero(mv.valid)),
        "mean_axis": _floats(mv.mean_axis),
        "determined": mv.determined,
        # not determined (fewer than two valid windows one window apart): null, never 0
        "lateral_travel_mm": _finite_or_none(mv.lateral_travel_mm),
        "lateral_span_mm": _finite_or_none(mv.lateral_span_mm),
        "axial_span_mm": _finite_or_none(mv.axial_span_mm),
        "travel_mm": _finite_or_none(mv.travel_mm),
        "span_mm": _finite_or_none(mv.span_mm),
    }


def _floats(a: npt.ArrayLike) -> Any:
    return np.asarray(a, dtype=np.float64).tolist()


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _holds_json(h: Holds) -> dict[str, Any]:
    return {
        "rule": (
            f"still where the wrist's mean over {h.window_s:.3g} s before and after a sample "
            f"differ by less than its {h.noise_mm:.2g} mm encoder noise allows (chi-square "
            f"below {h.motion_threshold:.3g}), for at least {h.min_hold_s:g} s; a hold where, "
            f"besides, the wrist's 6-12 Hz power is below {h.tremor_threshold:.3g} x its noise's "
            f"(free mode: {h.tremor_free:.3g} x), a run of at least {h.min_resolvable_s:.3g} s"
            if h.determined
            else f"undetermined: {h.reason}"
        ),
        "determined": h.determined,
        "reason": h.reason,
        "window_s": h.window_s,
        "min_hold_s": h.min_hold_s,
        "noise_mm": h.noise_mm,
        "motion_threshold": h.motion_threshold,
        "tremor_free": _finite_or_none(h.tremor_free),
        "tremor_threshold": _finite_or_none(h.tremor_threshold),
        "min_resolvable_s": _finite_or_none(h.min_resolvable_s),
        "unresolved_s": h.unresolved_s,
        "n_holds": h.n,
        "total_s": float(h.durations_s.sum()),
        "intervals_s": _floats(h.intervals_s.reshape(-1, 2)),
    }


def _site_results(
    session: Session,
    fit: FulcrumFit,
    errors: TipErrors,
    t_s: npt.NDArray[np.float64],
    holds: Holds,
    fold_fulcrum_mm: npt.NDArray[np.float64] | None = None,
) -> tuple[SiteResult, ...]:
    """One SiteResult per event; with ``fold_fulcrum_mm`` (k, 3), core k uses its own A."""
    if not session.events:
        return ()
    idx = session.event_indices()
    ev_t = session.event_t_s
    wrist, tip, length = session.wrist_mm[idx], session.tip_mm[idx], errors.length_mm[idx]
    if fold_fulcrum_mm is None:
        a_at = np.broadcast_to(fit.fulcrum_mm, (idx.size, 3))
        pred, eps = errors.predicted_tip_mm[idx], errors.error_mm[idx]
    else:
        a_at = fold_fulcrum_mm
        fold = tip_errors(wrist, tip, fold_fulcrum_mm, length_mm=length, trusted=True)
        pred, eps = fold.predicted_tip_mm, fold.error_mm
    # Session itself refuses an event with no pose sample near it (in a gap or outside);
    # for cross, A's covariance is the whole fit's, propagated at each core's own A
    cov, cov_serial = (
        np.stack(
            [predicted_tip_cov_mm2(wrist[k : k + 1], a_at[k], length[k : k + 1], c, trusted=True)[0]
             for k in range(idx.size)]
        )
        if fold_fulcrum_mm is not None
        else predicted_tip_cov_mm2(wrist, fit.fulcrum_mm, length, c, trusted=True)
        for c in (fit.cov_mm2, fit.cov_serial_mm2)
    )  # fmt: skip
    hold_idx = holds.containing(ev_t)
    dur = holds.durations_s
    return tuple(
        SiteResult(
            site=e.site,
            kind=site_kind(e.site),
            t_s=float(ev_t[k]),
            sample_index=int(i),
            sample_offset_s=float(t_s[i] - ev_t[k]),
            wrist_mm=session.wrist_mm[i].copy(),
            tip_mm=session.tip_mm[i].copy(),
            predicted_tip_mm=np.array(pred[k], dtype=np.float64),
            error_mm=np.array(eps[k], dtype=np.float64),
            error_norm_mm=float(np.sqrt(eps[k] @ eps[k]))
            if fold_fulcrum_mm is not None
            else float(errors.error_norm_mm[i]),
            predicted_cov_mm2=cov[k],
            predicted_cov_serial_mm2=cov_serial[k],
            in_hold=bool(hold_idx[k] >= 0),
            hold_s=float(dur[hold_idx[k]]) if hold_idx[k] >= 0 else None,
        )
        for k, (e, i) in enumerate(zip(session.events, idx, strict=True))
    )


def _fit_subset(
    session: Session, mask: npt.NDArray[np.bool_], estimator: str, seed: int
) -> FulcrumFit:
    lines = fulcrum_estimator(estimator).fit_session_lines
    return lines(session.wrist_mm[mask], session.axis[mask], seed)[0]


def _definition_sites(
    session: Session,
    fulcrum_mm: npt.NDArray[np.float64],
    per_core: bool = False,
    errors: TipErrors | None = None,
) -> tuple[DefinitionSite, ...]:
    """Each core's eps with one A (or, ``per_core``, row k of ``fulcrum_mm`` for core k).

    ``errors``: the every-sample tip errors of this A, reused as they are (``all``'s, computed
    for the analysis).
    """
    idx = session.event_indices()
    wrist, tip = session.wrist_mm[idx], session.tip_mm[idx]
    a = fulcrum_mm if per_core else np.broadcast_to(fulcrum_mm, (idx.size, 3))
    if errors is None:  # the lever model at the cores only (core.accuracy's one formula)
        eps = tip_errors(wrist, tip, a, trusted=True).error_mm
    else:
        eps = errors.error_mm[idx]
    norms = np.sqrt(np.einsum("ij,ij->i", eps, eps))
    return tuple(
        DefinitionSite(
            site=e.site,
            error_mm=eps[k].copy(),
            error_norm_mm=float(norms[k]),
            fulcrum_mm=a[k].copy() if per_core else None,
        )
        for k, e in enumerate(session.events)
    )


def _cross(
    session: Session, holds: Holds, exclude_s: float, whole_hold: bool, name: str = "cross"
) -> FulcrumDefinition:
    """Leave one core out: its window of ``exclude_s`` (and, ``whole_hold``, its hold)."""
    if not session.events:
        return FulcrumDefinition(name, None, 0, (), reason="the session has no biopsy event")
    ev_t = session.event_t_s
    try:
        loo = leave_one_out_fulcrum(
            session.t_s,
            session.wrist_mm,
            session.axis,
            ev_t,
            exclude_s=exclude_s,
            spans_s=_hold_spans(holds, ev_t) if whole_hold else None,
            trusted=True,
        )
    except IllConditionedError as err:
        return FulcrumDefinition(name, None, 0, (), reason=str(err))
    sites = _definition_sites(session, loo.fulcrum_mm, per_core=True)
    return FulcrumDefinition(name, None, int(loo.n_samples.min()), sites)


def _hold_spans(holds: Holds, ev_t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(k, 2) the still run containing each core (NaN where none does), for ``cross``.

    Taken whether or not the holds are ``determined``: a core's own still poses are left out
    whether they were a lock or a pause.
    """
    k = holds.containing(ev_t)
    spans = np.full((ev_t.size, 2), np.nan)
    spans[k >= 0] = holds.intervals_s[k[k >= 0]]
    return spans


def _definitions(
    session: Session,
    all_fit: FulcrumFit,
    all_errors: TipErrors,
    holds: Holds,
    estimator: str,
    seed: int,
    cross_exclude_s: float,
    cross_whole_hold: bool = True,
) -> dict[str, FulcrumDefinition]:
    """Every fulcrum definition of the module docstring; one that cannot be computed says why.

    ``all``'s cores' eps are taken from ``all_errors``, the every-sample tip errors of its fit.
    """
    n = session.n_samples
    out: dict[str, FulcrumDefinition] = {
        "all": FulcrumDefinition(
            "all", all_fit, n, _definition_sites(session, all_fit.fulcrum_mm, errors=all_errors)
        )
    }
    samples = None
    if session.events:
        ev_ns = np.array([e.stamp_ns for e in session.events], dtype=np.int64)
        samples = Samples(session.stamp_ns, ev_ns, session.event_indices(), holds)
    for name, entry in DEFINITIONS.items():
        if entry.select is None:  # all (above) and cross (below)
            continue
        if samples is None:
            out[name] = FulcrumDefinition(
                name, None, 0, (), reason="the session has no biopsy event"
            )
            continue
        chosen = entry.select(samples)
        count = int(np.count_nonzero(chosen.mask))
        if chosen.reason is not None:
            out[name] = FulcrumDefinition(name, None, count, (), reason=chosen.reason)
            continue
        try:
            fit = _fit_subset(session, chosen.mask, estimator, seed)
        except IllConditionedError as err:
            out[name] = FulcrumDefinition(
                name, None, count, (), reason=f"{count} samples {chosen.where}: {err}"
            )
            continue
        out[name] = FulcrumDefinition(name, fit, count, _definition_sites(session, fit.fulcrum_mm))
    out["cross"] = _cross(session, holds, cross_exclude_s, cross_whole_hold)
    return {name: out[name] for name in DEFINITIONS}


@fill_doc
def analyze_session(
    session: Session,
    *,
    estimator: Estimator = DEFAULT_FULCRUM_ESTIMATOR,
    window_s: float | None = None,
    seed: int = 0,
    fulcrum_from: FulcrumFrom = DEFAULT_DEFINITION,
    cross_exclude_s: float = DEFAULT_EXCLUDE_S,
    progress: Callable[[int, int], None] | None = None,
) -> SessionAnalysis:
    """Fit the fixed fulcrum of a session and compute the lever-model tip errors.

    Parameters
    ----------
    session : Session
        The session (its ``wrist_mm``, ``axis``, ``tip_mm`` and ``events``).
    %(estimator)s
    window_s : float, optional
        Also track the fulcrum over a trailing window of this length, s.
    seed : int
        Seed of the robust fit's random pairs (ignored by ``"lsq"``).
    %(fulcrum_from)s
    cross_exclude_s : float
        ``cross`` leaves out the samples within this of each core's stamp, s (>= 0).
    progress : callable, optional
        ``progress(done, total)`` from the moving-fulcrum tracker.

    Returns
    -------
    SessionAnalysis

    Raises
    ------
    InvalidInputError
        Unknown estimator or definition, bad window, or the primary definition cannot be
        computed (the message gives the reason).
    IllConditionedError
        Too few samples or (nearly) parallel probe axes.
    SessionFormatError
        A biopsy event outside the recorded poses.

    Errors name the session's file when it has one.
    """
    fit_lines = fulcrum_estimator(estimator).fit_session_lines
    definition(fulcrum_from)
    check_option("cross_exclude_s", cross_exclude_s, NON_NEGATIVE)
    try:
        fit, robust = fit_lines(session.wrist_mm, session.axis, seed)
        t_s = session.t_s
        holds = detect_holds(t_s, session.wrist_mm, trusted=True)
        errors = tip_errors(session.wrist_mm, session.tip_mm, fit.fulcrum_mm, trusted=True)
        definitions = _definitions(session, fit, errors, holds, estimator, seed, cross_exclude_s)
        variants = {
            name: _cross(session, holds, x, whole, name)
            for name, (x, whole) in CROSS_VARIANTS.items()
        }
        primary = definitions[fulcrum_from]
        if not primary.computed:
            raise InvalidInputError(
                f"--fulcrum-from {fulcrum_from}: the definition cannot be computed: "
                f"{primary.reason}"
            )
        if primary.fit is not None and fulcrum_from != "all":
            fit = primary.fit
            errors = tip_errors(session.wrist_mm, session.tip_mm, fit.fulcrum_mm, trusted=True)
        fold = None
        if fulcrum_from == "cross":
            fold = np.array([s.fulcrum_mm for s in primary.sites], dtype=np.float64)
        sites = _site_results(session, fit, errors, t_s, holds, fold)
        moving = None
        if window_s is not None:
            moving = track_fulcrum(
                t_s,
                session.wrist_mm,
                session.axis,
                window_s=window_s,
                progress=progress,
                trusted=True,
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
        fulcrum_from=fulcrum_from,
        definitions=definitions,
        holds=holds,
        cross_exclude_s=float(cross_exclude_s),
        source=session.metadata.get("source", ""),
        cross_variants=variants,
    )
