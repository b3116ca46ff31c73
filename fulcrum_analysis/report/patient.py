"""One patient of a cohort report: load a session, analyse it, keep what the report needs.

:func:`analyze_patient` is the unit of work that
:func:`fulcrum_analysis.report.cohort.report_cohort` maps over the sessions of a cohort through
a :class:`concurrent.futures.Executor`. It runs in a worker process (or on a Dask worker), so it
takes a path and plain options and returns a small, picklable record: :class:`PatientResult`
with the numbers and the (subsampled) data of the figures, or :class:`FailedSession` with the
one-line error when the file cannot be read or analysed. It never raises for a bad session: a
cohort run reports it and goes on with the others.

A worker sends back kilobytes of subsampled arrays rather than the session's full streams; the
figures are drawn from these records in a second pass, and the same records feed the tables and
the HTML.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis.analysis import (
    SITE_FRAME_COLUMNS,
    Estimator,
    analyze_session,
    moving_fulcrum_json,
)
from fulcrum_analysis.core.budget import KinematicBudget
from fulcrum_analysis.core.checks import AT_LEAST_ONE, POSITIVE, Range, check_option
from fulcrum_analysis.core.fulcrum import DEFAULT_FULCRUM_ESTIMATOR, fulcrum_estimator
from fulcrum_analysis.core.moving import (
    FulcrumTrajectory,
    diameter_mm,
    mean_axis,
    track_fulcrum,
)
from fulcrum_analysis.errors import FulcrumAnalysisError
from fulcrum_analysis.io import LoadOptions, SessionTopics, read_session
from fulcrum_analysis.io.session_io import (
    file_sha256,
    hashing,
    load_joint_session,
    session_kinematic_budget,
)
from fulcrum_analysis.report.figures import subsample_indices
from fulcrum_analysis.session import Session, patient_id_problem

__all__ = [
    "SITE_COLUMNS",
    "TRUE_FULCRUM_TOPIC",
    "FailedSession",
    "PatientOptions",
    "PatientResult",
    "Trajectory",
    "analyze_patient",
    "budget_row",
    "failure_message",
    "file_sha256",
    "result_from_session",
]

#: The columns of a site table (``SessionAnalysis.sites_frame()``), in this order.
SITE_COLUMNS: tuple[str, ...] = SITE_FRAME_COLUMNS

#: The ground-truth topic of the simulator's true instantaneous fulcrum.
TRUE_FULCRUM_TOPIC = "fulcrum"


@fill_doc
@dataclass(frozen=True)
class PatientOptions:
    """How each patient of a cohort is analysed.

    Attributes
    ----------
    %(estimator)s
    window_s
        Length of the sliding window of the moving-fulcrum tracker, s; ``None`` skips it. The
        default, 60 s, is longer than a locked hold (20-45 s in the simulator, similar in the
        clinic): a window that holds only a still probe has nearly parallel axes and puts the
        fulcrum anywhere along them.
    max_lines
        At most this many probe axes are kept for the 3D figure.
    max_trajectory_points
        At most this many points of the tracked (and of the true) fulcrum are kept.
    topics
        Topic names to read (default: those of the session format).
    load
        How to read the recordings (TF, probe axis, tip offset, ...; ``topics`` overrides its
        topic names).
    kinematic_sd
        With ``load.robot``: the ``--kinematic-sd`` file; each session's kinematic budget is
        computed in the same task, from the joint log its one read gave
        (:attr:`PatientResult.budget_row`).
    """

    estimator: Estimator = DEFAULT_FULCRUM_ESTIMATOR
    window_s: float | None = 60.0
    max_lines: int = 150
    max_trajectory_points: int = 600
    topics: SessionTopics | None = None
    load: LoadOptions | None = None
    kinematic_sd: str | None = None

    def __post_init__(self) -> None:
        fulcrum_estimator(self.estimator)
        if self.window_s is not None:
            check_option("window_s", self.window_s, POSITIVE)
        check_option("max_lines", self.max_lines, AT_LEAST_ONE)
        check_option("max_trajectory_points", self.max_trajectory_points, Range(2, integer=True))


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A fulcrum path over time (tracked or true), subsampled for plotting.

    Attributes
    ----------
    t_s : (m,) float64
        Times from the session's first sample, s.
    fulcrum_mm : (m, 3) float64
        Fulcrum positions, mm.
    sd_mm : (m, 3) float64 or None
        Standard deviation of each coordinate, mm, allowing for serially correlated residuals
        (the tracker's ``cov_serial_mm2``; ``None`` for the truth).
    span_mm
        How far the fulcrum moved in 3D: the largest distance between two points of the full
        (not subsampled) path, mm. For the tracker this is mostly its wander along the probe
        axis, which a window determines badly: see ``lateral_span_mm``.
    lateral_span_mm
        The same perpendicular to the session's mean probe axis, mm: how far the fulcrum moved
        sideways (the paper's "the fulcrum can move more than 2 cm"; the tracker's primary
        number).
    axial_span_mm
        Range of the path along the mean probe axis, mm.
    path_mm
        Length of the 3D path, mm (for the tracker: through windows that do not overlap, so
        that noise does not add up; ``None`` for the truth).
    lateral_path_mm
        Length of the path perpendicular to the mean probe axis, mm (tracker only).
    """

    t_s: npt.NDArray[np.float64]
    fulcrum_mm: npt.NDArray[np.float64]
    sd_mm: npt.NDArray[np.float64] | None
    span_mm: float
    lateral_span_mm: float
    axial_span_mm: float
    path_mm: float | None = None
    lateral_path_mm: float | None = None


@dataclass(frozen=True, eq=False)
class PatientResult:
    """What the report keeps of one analysed session.

    Attributes
    ----------
    patient_id
        The session's pseudonym (metadata ``patient_id``, else the file stem).
    file_name
        The session file's name (no directory).
    sha256
        SHA-256 of the session file (empty for a session that was never a file).
    source
        Metadata ``source``: ``clinical``, ``synthetic`` or ``lab`` (``""`` if absent).
    n_samples, duration_s
        Pose samples and length of the session, s.
    fulcrum_mm : (3,)
        Whole-session least-squares (or robust) fulcrum A, mm.
    fulcrum_cov_mm2 : (3, 3)
        Its covariance for independent line noise, mm^2 (docs/models/fulcrum.md).
    eigenvalues : (3,)
        Eigenvalues of ``sum P_i``, ascending (conditioning of A).
    rms_mm
        RMS distance of the probe axes to A, mm.
    sites : DataFrame
        One row per biopsy core, columns :data:`SITE_COLUMNS` (eps = T - T_r, mm).
    lines_wrist_mm, lines_axis, lines_length_mm : (k, 3), (k, 3), (k,)
        The probe axes kept for the 3D figure.
    tracked : Trajectory or None
        Moving-fulcrum trajectory (``None`` if not asked for or if the tracker failed).
    truth : Trajectory or None
        True fulcrum path (synthetic sessions).
    notes : tuple of str
        Warnings about this patient (e.g. why the tracker is missing).
    analysis_json : dict
        The ``analyze --json`` document of this session.
    fulcrum_cov_serial_mm2 : (3, 3) or None
        Covariance of A allowing for serially correlated residuals, mm^2
        (``FulcrumFit.cov_serial_mm2``).
    lines_t_s : (k,)
        Times of the kept probe axes, s.
    budget_row : dict or None
        The kinematic budget's row (:func:`budget_row`)
        when :attr:`PatientOptions.kinematic_sd` is set.
    """

    patient_id: str
    file_name: str
    sha256: str
    source: str
    n_samples: int
    duration_s: float
    fulcrum_mm: npt.NDArray[np.float64]
    fulcrum_cov_mm2: npt.NDArray[np.float64]
    eigenvalues: npt.NDArray[np.float64]
    rms_mm: float
    sites: pd.DataFrame
    lines_wrist_mm: npt.NDArray[np.float64]
    lines_axis: npt.NDArray[np.float64]
    lines_length_mm: npt.NDArray[np.float64]
    event_t_s: npt.NDArray[np.float64]
    tracked: Trajectory | None = None
    truth: Trajectory | None = None
    notes: tuple[str, ...] = ()
    analysis_json: dict[str, Any] = field(default_factory=dict)
    fulcrum_cov_serial_mm2: npt.NDArray[np.float64] | None = None
    lines_t_s: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    budget_row: dict[str, Any] | None = None

    @property
    def is_lab(self) -> bool:
        """A lab recording: reported in its own section, out of the cohort statistics."""
        return self.source == "lab"

    @property
    def ok(self) -> bool:
        """Always ``True`` (a :class:`FailedSession` says ``False``)."""
        return True

    @property
    def fulcrum_sd_iid_lower_bound_mm(self) -> npt.NDArray[np.float64]:
        """(3,) sd of each coordinate of A for independent line noise, mm: a lower bound on a
        recording, whose successive samples are far from independent (see
        :attr:`fulcrum_sd_serial_mm`)."""
        return np.sqrt(np.clip(np.diag(self.fulcrum_cov_mm2), 0.0, None))

    @property
    def fulcrum_sd_serial_mm(self) -> npt.NDArray[np.float64]:
        """(3,) sd of each coordinate of A allowing for serial correlation, mm (NaN if unknown)."""
        if self.fulcrum_cov_serial_mm2 is None:
            return np.full(3, np.nan)
        return np.sqrt(np.clip(np.diag(self.fulcrum_cov_serial_mm2), 0.0, None))


@dataclass(frozen=True)
class FailedSession:
    """A session of the cohort that could not be loaded or analysed.

    Attributes
    ----------
    file_name
        The file's name (no directory).
    sha256
        SHA-256 of the file ("" if it could not even be read).
    error
        One line: what is wrong (the message of the package's error).
    """

    file_name: str
    sha256: str
    error: str

    @property
    def ok(self) -> bool:
        """Always ``False``."""
        return False


def _trajectory(
    t_s: npt.NDArray[np.float64],
    fulcrum_mm: npt.NDArray[np.float64],
    sd_mm: npt.NDArray[np.float64] | None,
    max_points: int,
    axis: npt.NDArray[np.float64],
) -> Trajectory:
    keep = subsample_indices(t_s.shape[0], max_points)
    pts = np.asarray(fulcrum_mm, dtype=np.float64)
    along = pts @ axis
    return Trajectory(
        t_s=np.asarray(t_s[keep], dtype=np.float64),
        fulcrum_mm=np.asarray(fulcrum_mm[keep], dtype=np.float64),
        sd_mm=None if sd_mm is None else np.asarray(sd_mm[keep], dtype=np.float64),
        span_mm=diameter_mm(pts),
        lateral_span_mm=diameter_mm(pts - np.outer(along, axis)),
        axial_span_mm=float(along.max() - along.min()) if along.size > 1 else 0.0,
    )


def budget_row(file_name: str, patient_id: str, budget: KinematicBudget) -> dict[str, Any]:
    """One session's kinematic budget as a row of the report's budget section
    (:func:`~fulcrum_analysis.report.budget_section.budget_section`): ``file``, ``patient_id``,
    ``n_sites``, ``mean_error_norm_mm``, ``rms_kinematic_sd_mm``, ``rms_encoder_noise_sd_mm``
    (its per-sample noise part), ``max_kinematic_sd_mm``, ``kinematic_share``,
    ``fulcrum_kinematic_sd_mm``, the largest constant parameter's part (``top_parameter``,
    ``top_parameter_mm``)."""
    contrib = budget.parameter_contributions_mm()
    top = int(np.argmax(contrib)) if contrib.size else 0
    par = budget.parameters[top] if budget.parameters else None
    return {
        "file": file_name,
        "patient_id": patient_id,
        "n_sites": len(budget.sites),
        "mean_error_norm_mm": budget.mean_error_norm_mm,
        "rms_kinematic_sd_mm": budget.rms_kinematic_sd_mm,
        "rms_encoder_noise_sd_mm": budget.rms_encoder_noise_sd_mm,
        "max_kinematic_sd_mm": max((s.kinematic_sd_mm for s in budget.sites), default=0.0),
        "kinematic_share": budget.kinematic_share,
        "fulcrum_kinematic_sd_mm": float(np.sqrt(np.trace(budget.fulcrum_cov_mm2))),
        "top_parameter": f"{par.joint} {par.kind}" if par else "",
        "top_parameter_mm": float(contrib[top]) if contrib.size else 0.0,
    }


def result_from_session(
    session: Session,
    options: PatientOptions | None = None,
    *,
    file_name: str = "",
    sha256: str = "",
) -> PatientResult:
    """Analyse one loaded session and keep what the report needs.

    Parameters
    ----------
    session
        The session (with ``truth`` loaded if its true fulcrum should be drawn).
    options
        Estimator, tracker window and subsampling; defaults to :class:`PatientOptions()`.
    file_name, sha256
        Provenance of the file the session was read from.

    Returns
    -------
    PatientResult

    Raises
    ------
    FulcrumAnalysisError
        If the session cannot be analysed (e.g. ill-conditioned axes).
    """
    opts = options or PatientOptions()
    notes: list[str] = []
    if session.salvage is not None and session.salvage.lost_anything:
        notes.append(f"salvaged: {session.salvage.summary()}")
    # the tracker, then the analysis, each keeping only what the report draws and tabulates:
    # the per-window and the per-sample arrays are never held at the same time
    tracked, moving_json = None, None
    if opts.window_s is not None:
        try:
            moving = track_fulcrum(  # a Session's arrays: checked where it was built
                session.t_s, session.wrist_mm, session.axis, window_s=opts.window_s, trusted=True
            )
        except FulcrumAnalysisError as err:
            # the whole-session fit may still stand when the sliding windows do not: say so
            notes.append(
                f"moving-fulcrum tracker ({opts.window_s:g} s window) failed: {err.message}"
            )
        else:
            tracked = _moving_trajectory(moving, opts.max_trajectory_points)
            moving_json = moving_fulcrum_json(moving)
            del moving
    analysis = analyze_session(session, estimator=opts.estimator)
    analysis_json = analysis.to_json_dict()
    if moving_json is not None:  # as analyze_session(window_s=...) would have said
        analysis_json.update(window_s=moving_json["window_s"], moving_fulcrum=moving_json)

    pid = session.metadata.get("patient_id")
    pid_problem = patient_id_problem(pid) if isinstance(pid, str) else None
    if pid_problem is not None:  # the rule validate applies: the session goes by its file
        notes.append(f"{pid_problem}; the session is named after its file: {session.patient_id}")

    notes += [
        f"core {s.site} at {s.t_s:.1f} s is not inside a locked hold (a late event stamp, or a "
        "core taken while the probe moved)"
        for s in analysis.sites_outside_holds
    ]
    if analysis.behind_wrist_note is not None:
        notes.append(analysis.behind_wrist_note)
    fit = analysis.fit
    sites = analysis.sites_frame().reindex(columns=list(SITE_COLUMNS))

    idx = subsample_indices(session.n_samples, opts.max_lines)
    length = session.probe_length_mm

    truth = None
    series = session.truth.get(TRUE_FULCRUM_TOPIC)
    if series is not None and series.values.shape[0] > 0 and series.values.shape[1] == 3:
        t_true = (series.stamp_ns - session.start_ns).astype(np.float64) * 1e-9
        truth = _trajectory(
            t_true, series.values, None, opts.max_trajectory_points, mean_axis(session.axis)
        )

    return PatientResult(
        patient_id=session.patient_id,
        file_name=file_name,
        sha256=sha256,
        source=str(session.metadata.get("source", "")),
        n_samples=session.n_samples,
        duration_s=session.duration_s,
        fulcrum_mm=np.array(fit.fulcrum_mm, dtype=np.float64),
        fulcrum_cov_mm2=np.array(fit.cov_mm2, dtype=np.float64),
        eigenvalues=np.array(fit.eigenvalues, dtype=np.float64),
        rms_mm=float(fit.rms_mm),
        sites=sites,
        lines_wrist_mm=np.array(session.wrist_mm[idx]),
        lines_axis=np.array(session.axis[idx]),
        lines_length_mm=np.array(length[idx]),
        event_t_s=session.event_t_s,
        tracked=tracked,
        truth=truth,
        notes=tuple(notes),
        analysis_json=analysis_json,
        fulcrum_cov_serial_mm2=np.array(fit.cov_serial_mm2, dtype=np.float64),
        lines_t_s=np.array(session.t_s[idx], dtype=np.float64),
    )


def _moving_trajectory(moving: FulcrumTrajectory, max_points: int) -> Trajectory:
    """The analysis core's moving fulcrum as a plotted :class:`Trajectory`.

    Each window's estimate is placed at the mean time of its samples (``t_mid_s``), where a
    centred estimate belongs, so that it lines up with the true fulcrum without the window's lag.
    Spans and paths are the core's (:attr:`FulcrumTrajectory.lateral_span_mm` ...); the standard
    deviations come from ``cov_serial_mm2`` (serially correlated residuals), not from the iid
    ``cov_mm2``, which is smaller by one to two orders of magnitude on a real recording.
    """
    t = np.asarray(moving.t_mid_s, dtype=np.float64)
    a = np.asarray(moving.fulcrum_mm, dtype=np.float64)
    sd = np.asarray(moving.sd_serial_mm, dtype=np.float64)
    keep = np.asarray(moving.valid, dtype=bool) & np.isfinite(a).all(axis=1)
    keep &= np.isfinite(sd).all(axis=1)
    idx = np.flatnonzero(keep)
    idx = idx[subsample_indices(idx.size, max_points)] if idx.size else idx
    return Trajectory(
        t_s=t[idx],
        fulcrum_mm=a[idx],
        sd_mm=sd[idx],
        span_mm=float(moving.span_mm),
        lateral_span_mm=float(moving.lateral_span_mm),
        axial_span_mm=float(moving.axial_span_mm),
        path_mm=float(moving.travel_mm),
        lateral_path_mm=float(moving.lateral_travel_mm),
    )


def analyze_patient(
    path: str | os.PathLike[str],
    options: PatientOptions | None = None,
) -> PatientResult | FailedSession:
    """Load one session file, analyse it and keep what the report needs; never raises for bad data.

    Parameters
    ----------
    path
        An MCAP session file.
    options
        See :class:`PatientOptions`.

    Returns
    -------
    PatientResult or FailedSession
        The latter, with a one-line message naming the file, if the file cannot be read or
        the session cannot be analysed.
    """
    opts = options or PatientOptions()
    p = Path(path)
    # the digest comes from the bytes the reader reads (one pass over an MCAP file: io/_digest)
    sha = ""
    try:
        with hashing(p) as digest:
            try:
                load = opts.load or LoadOptions()
                if opts.topics is not None:
                    load = replace(load, topics=opts.topics)
                if opts.kinematic_sd is None:
                    session = read_session(p, options=load, truth=True)
                else:  # the joint log kept for the kinematic budget: one read of the file
                    (session, _, _), joints = load_joint_session(p, options=load, truth=True)
            finally:
                sha = digest.hexdigest()
        result = result_from_session(session, opts, file_name=p.name, sha256=sha)
        if opts.kinematic_sd is None:
            return result
        try:
            budget = session_kinematic_budget(session, load, opts.kinematic_sd, joints)
        except FulcrumAnalysisError as err:
            row: dict[str, Any] = {"file": p.name, "error": str(err.with_path(p))}
        else:
            row = budget_row(p.name, session.patient_id, budget)
        return replace(result, budget_row=row)
    except OSError as err:
        if not sha:
            return FailedSession(p.name, "", f"{p}: cannot read the file: {err.strerror or err}")
        return FailedSession(p.name, sha, failure_message(p, err))
    except FulcrumAnalysisError as err:
        if err.path is None:
            err.with_path(p)
        return FailedSession(p.name, sha, str(err))
    except Exception as err:
        # whatever a library below us let through (MemoryError included): one bad session
        # never stops a report; it is listed with its one-line error
        # (docs/design/conventions.md, Reliability)
        return FailedSession(p.name, sha, failure_message(p, err))


def failure_message(path: str | os.PathLike[str], err: BaseException) -> str:
    """One line naming ``path`` and an error that is not one of the package's own.

    ``"<path>: <ExceptionType>: <message>"`` with the message's whitespace (new lines among it)
    collapsed; ``"<path>: MemoryError (out of memory)"`` when the error says nothing.
    """
    if isinstance(err, FulcrumAnalysisError):
        return str(err.with_path(path))
    name = type(err).__name__
    text = " ".join(str(err).split())
    said = f": {text}" if text else " (out of memory)" if isinstance(err, MemoryError) else ""
    return f"{os.fspath(path)}: {name}{said}"
