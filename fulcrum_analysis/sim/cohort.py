r"""Synthetic patients and cohorts.

Each patient's parameters are drawn from a generator seeded by ``SeedSequence(seed,
spawn_key=(patient_index,))``, so patient ``i`` of seed ``s`` is the same whatever the number of
patients, the executor or the order the work is done in; the procedure's own randomness (motion,
tremor, noise) comes from a second child of the same sequence.

What differs between patients (ranges of the uniform draws; see :func:`draw_patient`):

* anatomy: anal canal depth 155-185 mm from the wrist, rectal contact 30-45 mm deeper (at most
  220 mm, so the tip always passes it); gland semi-axes 20-26 x 17-22 x 14-19 mm, centred 20-26
  mm anterior of the rectal axis and 14-22 mm cranial of the nominal tip (250 mm from W);
* tissue: anal canal 0.4-2.0 N/mm (the sphincter grips the probe), rectal wall 0.15-0.6 N/mm,
  each anisotropic (ratio 1.5-4 between its principal stiffnesses, principal axes turned by up
  to 40 deg; the two supports stiff along different axes), stiffening lengths 6-15 mm (anal) and
  4-10 mm (rectal);
* motion of the rest points, ``severity`` times (``severity`` drawn per patient in 0.4-1.6, which
  is what spreads the patients' errors): a *common* part, the patient moving on the table, that
  moves the anal canal, the rectum and the gland together (relaxation of up to 7 mm per axis
  with a time constant of 100-500 s, a slow sway of up to 3.5 mm with a period of 60-240 s,
  and 1-3 smooth shifts of 6-14 mm at random times), plus each support's own part (relaxation of up
  to 3 mm, sway of up to 1 mm, breathing of 0.2-0.6 mm with a period of 3.5-5.5 s);
* motion: tilt gain 0.25-0.6, pace 0.8-1.3, via-point spread 3-6 mm.

The calibration of these ranges against the paper is described in docs/guide/simulation.md
("How the default cohort was calibrated").
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import re
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from fulcrum_analysis._atomic import locked_beside, remove_partial_files, write_bytes_atomic
from fulcrum_analysis._pool import local_process_pool, map_ordered, shut_down_after
from fulcrum_analysis._resources import FOXGLOVE_LAYOUT, data_file
from fulcrum_analysis.core.checks import AT_LEAST_ONE, SEED, check_option
from fulcrum_analysis.errors import FulcrumAnalysisError, InvalidInputError, SimulationError
from fulcrum_analysis.session import Session
from fulcrum_analysis.sim.anatomy import NeedleGuide, Prostate, make_prostate
from fulcrum_analysis.sim.procedure import ProcedureParams, SimulatedProcedure, simulate_procedure
from fulcrum_analysis.sim.tissue import DriftingRest, Support, TissueModel

__all__ = [
    "PatientSetup",
    "draw_patient",
    "patient_file_name",
    "patient_pseudonym",
    "patient_seeds",
    "regenerate_session",
    "simulate_cohort",
    "simulate_patient",
    "simulate_patient_procedure",
]

FloatArray = npt.NDArray[np.float64]
Progress = Callable[[int, int], None]
Compression = Literal["zstd", "lz4", "none"]
#: What ``simulate_cohort`` logs: the probe pose and tip, or the robot's joints.
LogKind = Literal["poses", "joints"]

PROBE_LENGTH_MM = 250.0
# Calibrated against the paper (docs/guide/simulation.md): tissue stiffness ranges, N/mm ...
ANAL_K = (0.4, 2.0)
RECT_K = (0.15, 0.6)
# ... and the amplitudes of the rest points' motion, mm (times the patient's severity)
COMMON_RELAX_MM = 7.0
COMMON_SWAY_MM = 3.5
COMMON_SHIFT_MM = (6.0, 14.0)
LOCAL_RELAX_MM = 3.0
LOCAL_SWAY_MM = 1.0


@dataclass(frozen=True, eq=False)
class PatientSetup:
    """Everything drawn for one patient before the procedure runs."""

    model: TissueModel
    prostate: Prostate
    guide: NeedleGuide
    procedure: ProcedureParams
    severity: float


def patient_seeds(seed: int, patient_index: int) -> tuple[np.random.SeedSequence, ...]:
    """The (anatomy, procedure) seed sequences of patient ``patient_index`` (0-based)."""
    check_option("patient_index", patient_index, SEED, error=SimulationError)
    check_option("seed", seed, SEED, error=SimulationError)
    root = np.random.SeedSequence(seed, spawn_key=(patient_index,))
    return tuple(root.spawn(2))


def patient_pseudonym(patient_index: int, seed: int) -> str:
    """Pseudonym of a synthetic patient, e.g. ``"SYN-S0-P01"`` (no name, never a real id)."""
    return f"SYN-S{seed}-P{patient_index + 1:02d}"


def patient_file_name(patient_index: int) -> str:
    """File name of patient ``patient_index`` (0-based) in a cohort: ``patient-01.mcap``..."""
    return f"patient-{patient_index + 1:02d}.mcap"


#: The names :func:`patient_file_name` gives: the only files ``overwrite=True`` ever replaces or
#: removes, and only once their metadata shows they are sessions of ours (:func:`_simulated`).
_PATIENT_FILE = re.compile(r"patient-[0-9]{2,}\.mcap")
#: The ``generator`` of the ``sim_params`` that :func:`simulate_patient` writes in a session.
_GENERATOR = "fulcrum_analysis.sim.cohort.simulate_patient"


def _simulated(path: Path) -> bool:
    """Whether ``path`` is a session this simulator wrote (source synthetic, its sim_params)."""
    from fulcrum_analysis.io import METADATA_NAME, describe_file

    try:
        meta = dict(describe_file(path).metadata).get(METADATA_NAME, {})
        params = json.loads(meta.get("sim_params", "{}"))
        return meta.get("source") == "synthetic" and params.get("generator") == _GENERATOR
    except (FulcrumAnalysisError, OSError, ValueError, AttributeError):  # not a session of ours
        return False


def _session_files(directory: Path) -> list[Path]:
    """The ``.mcap`` files of ``directory`` (as ``report`` finds them), sorted by name."""
    return sorted(p for p in directory.iterdir() if p.suffix.lower() == ".mcap" and p.is_file())


def _listing(files: list[Path], at_most: int = 3) -> str:
    names = ", ".join(p.name for p in files[:at_most])
    return f"{names}, ... ({len(files)} in all)" if len(files) > at_most else names


def _check_cohort_dir(out: Path, n_patients: int, overwrite: bool) -> list[Path]:
    """Refuse an output directory holding sessions (unless ``overwrite``); return the stale ones.

    The stale files are the ``patient-NN.mcap`` of an earlier run that this one (``n_patients``)
    will not rewrite: left in place they would make ``report`` mix two cohorts.
    """
    if (out.exists() or out.is_symlink()) and not out.is_dir():  # a file, a broken link
        raise InvalidInputError(
            "exists and is not a directory: the cohort is written as patient-01.mcap ... into a "
            "directory; give the path of a new or empty directory",
            path=out,
        )
    if not out.exists():
        return []
    existing = _session_files(out)
    if not existing:
        return []
    if not overwrite:
        raise InvalidInputError(
            f"already holds {len(existing)} .mcap file(s) ({_listing(existing)}): refusing to "
            "overwrite them or mix a new cohort with them; choose a new or empty directory, or "
            "pass overwrite=True (--force) to replace the patient-NN.mcap files of an earlier run",
            path=out,
        )
    named = [p for p in existing if _PATIENT_FILE.fullmatch(p.name)]
    foreign = [p for p in named if not _simulated(p)]
    if foreign:
        raise InvalidInputError(
            f"holds {len(foreign)} file(s) named like the sessions of a cohort that are not "
            f"sessions this simulator wrote ({_listing(foreign)}; their metadata has no "
            f"sim_params of {_GENERATOR}): refusing to replace or remove them, even with "
            "overwrite=True (--force); move them elsewhere or choose another directory",
            path=out,
        )
    rewritten = {patient_file_name(i) for i in range(n_patients)}
    return [p for p in named if p.name not in rewritten]


@dataclass(frozen=True)
class _DriftParts:
    """Components of a rest point's motion (the arguments of DriftingRest, without rest0)."""

    relax_mm: FloatArray
    relax_tau_s: float
    sway_amplitude_mm: FloatArray
    sway_period_s: FloatArray
    sway_phase_rad: FloatArray
    shift_mm: FloatArray
    shift_t_s: FloatArray
    shift_width_s: FloatArray


def _common_motion(rng: np.random.Generator, severity: float) -> _DriftParts:
    """Patient motion: moves the anal canal, the rectum and the gland together."""
    n_shift = int(rng.integers(1, 4))
    shift_dir = rng.normal(size=(n_shift, 2))
    shift_dir /= np.linalg.norm(shift_dir, axis=1, keepdims=True)
    return _DriftParts(
        relax_mm=rng.uniform(-1.0, 1.0, 2) * COMMON_RELAX_MM * severity,
        relax_tau_s=float(rng.uniform(100.0, 500.0)),
        sway_amplitude_mm=rng.uniform(0.0, COMMON_SWAY_MM, (1, 2)) * severity,
        sway_period_s=np.array([rng.uniform(60.0, 240.0)]),
        sway_phase_rad=rng.uniform(0, 2 * np.pi, 1),
        shift_mm=shift_dir * rng.uniform(*COMMON_SHIFT_MM, (n_shift, 1)) * severity,
        shift_t_s=rng.uniform(60.0, 900.0, n_shift),
        shift_width_s=rng.uniform(2.0, 10.0, n_shift),
    )


def _local_drift(rng: np.random.Generator, severity: float, common: _DriftParts) -> DriftingRest:
    """One support's rest point: the common motion plus its own relaxation, sway, breathing."""
    relax = rng.uniform(-1.0, 1.0, 2) * LOCAL_RELAX_MM * severity
    sway = np.vstack(
        [rng.uniform(0.2, 0.6, (1, 2)), rng.uniform(0.0, LOCAL_SWAY_MM, (1, 2)) * severity]
    )
    periods = np.array([rng.uniform(3.5, 5.5), rng.uniform(60.0, 240.0)])
    phases = rng.uniform(0, 2 * np.pi, 2)
    # one relaxation time constant per support: the common and the local relaxations add
    return DriftingRest(
        rest0_mm=[0.0, 0.0],
        relax_mm=common.relax_mm + relax,
        relax_tau_s=common.relax_tau_s,
        sway_amplitude_mm=np.vstack([common.sway_amplitude_mm, sway]),
        sway_period_s=np.concatenate([common.sway_period_s, periods]),
        sway_phase_rad=np.concatenate([common.sway_phase_rad, phases]),
        shift_mm=common.shift_mm,
        shift_t_s=common.shift_t_s,
        shift_width_s=common.shift_width_s,
    )


def _stiffness(rng: np.random.Generator, lo: float, hi: float, stiff_x: bool) -> FloatArray:
    k_soft = rng.uniform(lo, hi)
    ratio = rng.uniform(1.5, 4.0)
    diag = np.array([k_soft * ratio, k_soft]) if stiff_x else np.array([k_soft, k_soft * ratio])
    ang = rng.uniform(-np.deg2rad(40.0), np.deg2rad(40.0))
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    k = rot @ np.diag(diag) @ rot.T
    return np.asarray(0.5 * (k + k.T), dtype=np.float64)


def draw_patient(
    rng: np.random.Generator,
    *,
    procedure: ProcedureParams | None = None,
    rectal_support: bool = True,
    drift: bool = True,
) -> PatientSetup:
    """Draw one synthetic patient (see the module docstring for the ranges).

    Parameters
    ----------
    rng : numpy.random.Generator
        The patient's anatomy generator.
    procedure : ProcedureParams, optional
        Base procedure parameters; the patient's pace and via-point spread are drawn on top.
    rectal_support : bool
        False: the anal canal alone holds the probe (with ``drift=False``, the ideal lever).
    drift : bool
        False: rest points do not move.

    Returns
    -------
    PatientSetup
    """
    base = procedure if procedure is not None else ProcedureParams()
    severity = float(rng.uniform(0.4, 1.6))
    y_anal = float(rng.uniform(155.0, 185.0))
    y_rect = float(min(y_anal + rng.uniform(30.0, 45.0), 220.0))
    # the two supports are stiff along different axes, so the x and z pivots sit at different
    # depths (an astigmatic lever, which no single fulcrum describes)
    anal_stiff_x = bool(rng.uniform() < 0.5)
    k_anal = _stiffness(rng, ANAL_K[0], ANAL_K[1], anal_stiff_x)
    k_rect = _stiffness(rng, RECT_K[0], RECT_K[1], not anal_stiff_x)
    d0_anal = float(rng.uniform(6.0, 15.0))
    d0_rect = float(rng.uniform(4.0, 10.0))
    common = _common_motion(rng, severity)
    drift_anal = _local_drift(rng, severity, common)
    drift_rect = _local_drift(rng, severity, common)
    anal = Support(y_anal, drift_anal if drift else [0.0, 0.0], k_anal, d0_anal)
    supports = [anal]
    if rectal_support:
        supports.append(Support(y_rect, drift_rect if drift else [0.0, 0.0], k_rect, d0_rect))
    model = TissueModel(tuple(supports), PROBE_LENGTH_MM)
    semi = np.array([rng.uniform(20, 26), rng.uniform(17, 22), rng.uniform(14, 19)])
    centre = np.array(
        [rng.uniform(-3.0, 3.0), PROBE_LENGTH_MM + rng.uniform(14.0, 22.0), rng.uniform(20.0, 26.0)]
    )
    prostate = make_prostate(rng, centre_mm=centre, semi_axes_mm=semi)
    guide = NeedleGuide(tilt_gain=float(rng.uniform(0.25, 0.6)))
    proc = replace(
        base,
        pace=base.pace * float(rng.uniform(0.8, 1.3)),
        via_spread_mm=float(rng.uniform(3.0, 6.0)),
    )
    return PatientSetup(model, prostate, guide, proc, severity)


def simulate_patient_procedure(
    patient_index: int,
    seed: int = 0,
    *,
    procedure: ProcedureParams | None = None,
    rectal_support: bool = True,
    drift: bool = True,
    progress: Progress | None = None,
) -> SimulatedProcedure:
    """Like :func:`simulate_patient`, returning the session with its plan (for tests, figures)."""
    anatomy_seq, procedure_seq = patient_seeds(seed, patient_index)
    setup = draw_patient(
        np.random.default_rng(anatomy_seq),
        procedure=procedure,
        rectal_support=rectal_support,
        drift=drift,
    )
    start = (procedure or ProcedureParams()).start_ns + patient_index * 86_400 * 10**9
    proc = replace(setup.procedure, start_ns=start)
    base = procedure or ProcedureParams()
    sim_params: dict[str, Any] = {
        "generator": _GENERATOR,
        "seed": seed,
        "patient_index": patient_index,
        "rectal_support": rectal_support,
        "drift": drift,
        "severity": setup.severity,
        "procedure_base": base.to_dict(),
    }
    return simulate_procedure(
        setup.model,
        setup.prostate,
        setup.guide,
        proc,
        np.random.default_rng(procedure_seq),
        metadata={
            "patient_id": patient_pseudonym(patient_index, seed),
            "patient_index": str(patient_index),
            "seed": str(seed),
        },
        sim_params=sim_params,
        progress=progress,
    )


def simulate_patient(
    patient_index: int,
    seed: int = 0,
    *,
    procedure: ProcedureParams | None = None,
    rectal_support: bool = True,
    drift: bool = True,
    progress: Progress | None = None,
) -> Session:
    """Simulate one synthetic patient's biopsy session.

    Parameters
    ----------
    patient_index : int
        0-based index of the patient in the cohort.
    seed : int
        Cohort seed (>= 0); with ``patient_index`` it fixes every random draw.
    procedure : ProcedureParams, optional
        Base procedure parameters (rate, noise, durations); default :class:`ProcedureParams()`.
    rectal_support, drift : bool
        Switch off the rectal support / the drift of the rest points (physics checks).
    progress : callable, optional
        ``progress(done, total)`` over the simulation's stages.

    Returns
    -------
    Session
        With events, truth (``fulcrum``, ``anal_rest``, ``tip``) and metadata (``sim_params``
        holds every generating parameter as JSON).
    """
    return simulate_patient_procedure(
        patient_index,
        seed,
        procedure=procedure,
        rectal_support=rectal_support,
        drift=drift,
        progress=progress,
    ).session


def regenerate_session(metadata: Mapping[str, str]) -> Session:
    """Simulate again the session whose metadata is ``metadata`` (from its ``sim_params``).

    Parameters
    ----------
    metadata : mapping of str to str
        A simulated session's metadata (``session.metadata``), with the JSON ``sim_params``
        written by :func:`simulate_patient`.

    Returns
    -------
    Session
        The same session (same stamps, poses, events, truth and metadata).

    Raises
    ------
    SimulationError
        The metadata holds no ``sim_params`` of this simulator, or another simulator version.
    """
    from fulcrum_analysis.sim.procedure import SIM_VERSION

    try:
        params = json.loads(metadata["sim_params"])
        generator = params["generator"]
        version = params["sim_version"]
        base: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in params["procedure_base"].items()
        }
        index, seed = int(params["patient_index"]), int(params["seed"])
        rectal, drift = bool(params["rectal_support"]), bool(params["drift"])
    except (KeyError, TypeError, ValueError) as err:
        raise SimulationError(
            f"metadata: expected the sim_params of fulcrum_analysis.sim.cohort "
            f"(JSON with generator, seed, patient_index, procedure_base), found none ({err!r})"
        ) from None
    if generator != _GENERATOR or version != SIM_VERSION:
        raise SimulationError(
            f"metadata: sim_params come from {generator} version {version}; this is "
            f"fulcrum_analysis.sim.cohort.simulate_patient version {SIM_VERSION}: install the "
            "version that wrote the session to regenerate it"
        )
    return simulate_patient(
        index, seed, procedure=ProcedureParams(**base), rectal_support=rectal, drift=drift
    )


def _write_patient(
    patient_index: int,
    seed: int,
    out_dir: str,
    procedure: ProcedureParams | None,
    compression: Compression,
    log: LogKind = "poses",
) -> str:
    """Simulate and write one patient (module level, so processes can pickle it)."""
    from fulcrum_analysis.io import write_session

    session = simulate_patient(patient_index, seed, procedure=procedure)
    final = Path(out_dir) / patient_file_name(patient_index)
    joints = None
    if log == "joints":
        from fulcrum_analysis.sim.robot import FREE_WRIST_BASE, FREE_WRIST_PROBE, joint_log

        joints = joint_log(session)
        session = replace(
            session,
            metadata={
                **session.metadata,
                "robot_model": "free-wrist.urdf (data_schema/robots/)",
                "robot_links": f"{FREE_WRIST_BASE} {FREE_WRIST_PROBE}",
            },
        )
    # atomic: temporary name, rename
    write_session(session, final, compression=compression, joints=joints)
    return os.fspath(final)


def simulate_cohort(
    out_dir: str | os.PathLike[str],
    n_patients: int = 9,
    seed: int = 0,
    *,
    procedure: ProcedureParams | None = None,
    executor: concurrent.futures.Executor | None = None,
    compression: Compression = "zstd",
    progress: Progress | None = None,
    overwrite: bool = False,
    on_remove: Callable[[Path], None] | None = None,
    log: LogKind = "poses",
) -> list[Path]:
    """Simulate ``n_patients`` synthetic patients and write ``patient-01.mcap``... in ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output directory (created if missing), refused if it already holds a ``.mcap`` file
        (unless ``overwrite``). Each file is written under a temporary name and renamed, so an
        interrupted run leaves no half-written session.
    n_patients : int
        Number of patients (>= 1).
    seed : int
        Cohort seed (>= 0). Patient ``i`` depends only on ``(seed, i)``: the same seed gives the
        same bytes whatever the executor.
    procedure : ProcedureParams, optional
        Base procedure parameters (rate, noise, durations).
    executor : concurrent.futures.Executor, optional
        Where the per-patient work runs (e.g. a Dask distributed executor). Default: a local
        process pool of ``min(n_patients, os.cpu_count())`` workers.
    compression : str
        MCAP chunk compression (``"zstd"``, ``"lz4"`` or ``"none"``).
    progress : callable, optional
        ``progress(done, total)`` in patients as they finish.
    overwrite : bool
        Write into a directory that already holds ``.mcap`` files: ``patient-NN.mcap`` files
        are replaced, and those of an earlier run that this one does not rewrite (an earlier,
        larger cohort) are removed once every patient is written. Other files are kept, and a
        ``patient-NN.mcap`` that is not a session this simulator wrote (by its metadata) is
        refused before anything is written.
    on_remove : callable, optional
        ``on_remove(path)`` for each earlier file removed (``overwrite=True``).
    log : {"poses", "joints"}
        ``poses``: ``/probe/pose`` and ``/probe/tip``; ``joints``: the same motion as the
        ``/joint_states`` of the example robot ``data_schema/robots/free-wrist.urdf``
        (:mod:`fulcrum_analysis.sim.robot`), read back with ``--robot``.

    Returns
    -------
    list of Path
        The files written, in patient order.

    Raises
    ------
    InvalidInputError
        ``out_dir`` is not a directory, or already holds ``.mcap`` files and ``overwrite`` is
        False (checked before any simulation starts).
    """
    check_option("n_patients", n_patients, AT_LEAST_ONE, error=SimulationError)
    check_option("seed", seed, SEED, error=SimulationError)
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    with locked_beside(out):  # a second run into `out` waits; and the first's files are its own
        stale = _check_cohort_dir(out, n_patients, overwrite)
        out.mkdir(parents=True, exist_ok=True)
        remove_partial_files(out, _PATIENT_FILE.pattern)  # of a run killed while writing
        return _simulate_into(
            out, n_patients, seed, stale, procedure=procedure, executor=executor,
            compression=compression, progress=progress, on_remove=on_remove, log=log,
        )  # fmt: skip


def _simulate_into(
    out: Path,
    n_patients: int,
    seed: int,
    stale: list[Path],
    *,
    procedure: ProcedureParams | None,
    executor: concurrent.futures.Executor | None,
    compression: Compression,
    progress: Progress | None,
    on_remove: Callable[[Path], None] | None,
    log: LogKind,
) -> list[Path]:
    """The work of :func:`simulate_cohort` once ``out`` is checked (and locked)."""
    with (
        shut_down_after(local_process_pool(min(n_patients, os.cpu_count() or 1)))
        if executor is None
        else nullcontext(executor)
    ) as pool:
        written = map_ordered(pool, _write_patient, range(n_patients), seed, os.fspath(out),
                              procedure, compression, log, on_done=progress)  # fmt: skip
    # only once the new cohort is complete: a failed run removes nothing it did not rewrite
    for path in stale:
        path.unlink(missing_ok=True)
        if on_remove is not None:
            on_remove(path)
    layout = out / FOXGLOVE_LAYOUT
    if log == "poses" and not layout.exists():  # a session in Foxglove, 3D and plots: one file
        # (a layout of the user's there is theirs: kept)
        write_bytes_atomic(layout, data_file(FOXGLOVE_LAYOUT).read_bytes())
    return [Path(p) for p in written]
