"""The control study's own output directory (``simulate control -o OUT``): Table 1 as CSV with
its note, the figures of :mod:`fulcrum_analysis.report.control_figures` as PNG and SVG, and one
MCAP session per run, each file written atomically."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from matplotlib.figure import Figure

from fulcrum_analysis._atomic import atomic_path, write_text_atomic
from fulcrum_analysis.report._outdir import check_replaceable_dir
from fulcrum_analysis.report.control_figures import cross_figure, table1_figure, tip_steps_figure
from fulcrum_analysis.report.control_section import TABLE1_NOTE
from fulcrum_analysis.report.figures import PNG_DPI, save_png
from fulcrum_analysis.report.tables import write_csv

if TYPE_CHECKING:
    from fulcrum_analysis.sim.control import ControlStudy

__all__ = ["ControlOutputs", "check_control_dir", "write_control_study"]


@dataclass(frozen=True)
class ControlOutputs:
    """What :func:`write_control_study` wrote.

    Attributes
    ----------
    table_csv : Path
        Table 1 (:meth:`~fulcrum_analysis.sim.control.ControlStudy.table`).
    figures : tuple of Path
        Every figure, as PNG and SVG.
    sessions : tuple of Path
        One MCAP session per run.
    """

    table_csv: Path
    figures: tuple[Path, ...]
    sessions: tuple[Path, ...]


def _replace_into(path: Path, write: Callable[[Path], None]) -> Path:
    """Write through ``write(tmp)`` to a temporary name beside ``path``, then rename."""
    with atomic_path(path) as tmp:
        write(tmp)
    return path


def _saver(fig: Figure, ext: str, meta: dict[str, None]) -> Callable[[Path], None]:
    def save(path: Path) -> None:
        # no date or software version in the files: same seed, same bytes
        if ext == "png":
            save_png(fig, path)
        else:
            fig.savefig(path, format=ext, dpi=PNG_DPI, metadata=meta)

    return save


#: How the ``table1.csv`` of :func:`write_control_study` begins (``ControlStudy.table``).
_TABLE1_HEADER = "step,direction,"


def check_control_dir(out_dir: str | os.PathLike[str]) -> None:
    """Raise :class:`InvalidInputError` unless ``out_dir`` is absent, empty or a control study's.

    A directory is taken for the output of an earlier :func:`write_control_study` when its
    ``table1.csv`` is a control study's Table 1; any other directory with content is the user's,
    and nothing is written into it.
    """

    def is_ours(out: Path) -> bool:
        with open(out / "table1.csv", encoding="utf-8") as fh:
            return fh.readline().startswith(_TABLE1_HEADER)

    check_replaceable_dir(
        out_dir,
        is_ours=is_ours,
        refusal="exists and is not the output of an earlier control study (no table1.csv "
        "written by `simulate control`): refusing to write into it; choose a new or empty "
        "output directory",
    )


def write_control_study(
    study: ControlStudy,
    out_dir: str | os.PathLike[str],
    *,
    sessions: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> ControlOutputs:
    """Write Table 1 (CSV), the figures (PNG and SVG) and one MCAP session per run.

    Every file is written to a temporary name and renamed, so an interrupted run leaves no
    half-written file. Layout of ``out_dir`` (created)::

        table1.csv   table1.txt (what its columns are worth: TABLE1_NOTE)
        fig11-12_tip_steps.{png,svg}   fig13_cross.{png,svg}   table1.{png,svg}
        sessions/lab-cross-<estimator>.mcap

    Parameters
    ----------
    study
        The result of :func:`~fulcrum_analysis.sim.control.run_control_study`.
    out_dir
        Output directory: absent, empty, or the output of an earlier run (its files are
        replaced); any other directory is refused (:func:`check_control_dir`).
    sessions
        Also write the runs' sessions (:func:`~fulcrum_analysis.io.write_session`).
    progress
        Called as ``progress(done, total)`` after each file.

    Returns
    -------
    ControlOutputs

    Raises
    ------
    InvalidInputError
        ``out_dir`` is a file, or a directory with content that is not a control study's.
    """
    from fulcrum_analysis.io import write_session

    check_control_dir(out_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = (
        ("fig11-12_tip_steps", tip_steps_figure),
        ("fig13_cross", cross_figure),
        ("table1", table1_figure),
    )
    total = 1 + 2 * len(figures) + (len(study.runs) if sessions else 0)
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    table = study.table()
    # the step directions (+x, -z) are the simulator's labels, not a file's text
    csv = write_csv(table, out / "table1.csv", float_format=None, verbatim=("direction",))
    write_text_atomic(out / "table1.txt", TABLE1_NOTE + "\n")  # the CSV's caption
    tick()
    written: list[Path] = []
    for stem, make in figures:
        fig = make(study)
        for ext, meta in (("png", {"Software": None}), ("svg", {"Date": None})):
            target = out / f"{stem}.{ext}"
            written.append(_replace_into(target, _saver(fig, ext, meta)))
            tick()
    mcaps: list[Path] = []
    if sessions:
        sdir = out / "sessions"
        sdir.mkdir(exist_ok=True)
        for run in study.runs:
            path = sdir / f"lab-cross-{run.estimator}.mcap"
            write_session(run.session, path)
            mcaps.append(path)
            tick()
    return ControlOutputs(table_csv=csv, figures=tuple(written), sessions=tuple(mcaps))
