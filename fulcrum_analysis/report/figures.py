"""The paper's figures, redrawn from an analysis: each function takes data and returns a Figure.

=====================================  =========================================================
function                               what it shows
=====================================  =========================================================
:func:`probe_axes_figure`              Fig. 6: probe axes of one session in 3D, the fitted
                                       fulcrum A and (synthetic data) the true fulcrum's path
:func:`site_errors_figure`             Fig. 7: eps = T - T_r at each biopsy site of one patient,
                                       components and norm, sites in scheme order
:func:`cohort_boxplot_figure`          Fig. 8: per-patient box plots of the error norm at the
                                       biopsy sites, with the cohort mean
:func:`fulcrum_trajectory_figure`      the moving fulcrum over a session, with its uncertainty band
=====================================  =========================================================

Every function builds a :class:`matplotlib.figure.Figure` directly (never through ``pyplot``), so
nothing is registered with a GUI backend, nothing leaks between calls, and the functions are safe
to call from worker processes. None of them calls ``show()``; save with ``fig.savefig``.

Artists carry a ``gid`` (``"probe-axis"``, ``"fulcrum"``, ``"true-fulcrum"``, ...) so that tests
and downstream code can find them without relying on drawing order.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import IO, cast

import matplotlib
import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.textpath import text_to_path
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d import Axes3D
from mpl_toolkits.mplot3d.art3d import Line3DCollection

from fulcrum_analysis._docs import fill_doc
from fulcrum_analysis._text import printable
from fulcrum_analysis.core.checks import AT_LEAST_ONE, check_option
from fulcrum_analysis.core.moving import mean_axis
from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report._png import encode_png
from fulcrum_analysis.report._sessions import session_labels
from fulcrum_analysis.sites import site_sort_key

#: Resolution of every PNG the package writes, dots per inch.
PNG_DPI = 150


def save_png(fig: Figure, file: str | os.PathLike[str] | IO[bytes]) -> None:
    """Write ``fig`` as every PNG of the package: :data:`PNG_DPI`, drawn by matplotlib's Agg
    exactly as ``fig.savefig(format="png", dpi=PNG_DPI)`` draws it, encoded by
    :func:`fulcrum_analysis.report._png.encode_png` (no software stamp: the same figure gives
    the same bytes; less than half of Pillow's encoding time)."""
    canvas = FigureCanvasAgg(fig)
    dpi = fig.dpi
    fig.dpi = PNG_DPI
    try:
        canvas.draw()
        data = encode_png(np.asarray(canvas.buffer_rgba()), PNG_DPI)
    finally:
        fig.dpi = dpi
    if isinstance(file, (str, os.PathLike)):
        Path(file).write_bytes(data)
    else:
        file.write(data)


__all__ = [
    "COMPONENT_COLOURS",
    "PNG_DPI",
    "cohort_boxplot_figure",
    "figure_text",
    "fulcrum_trajectory_figure",
    "line_distance_figure",
    "probe_axes_figure",
    "save_png",
    "sensitivity_figure",
    "site_errors_figure",
    "subsample_indices",
]

#: Colours of the x, y, z components (and of the norm) in every figure.
COMPONENT_COLOURS: dict[str, str] = {
    "ex_mm": "#1f77b4",
    "ey_mm": "#2ca02c",
    "ez_mm": "#d62728",
    "error_norm_mm": "#444444",
}

_SITE_COLUMNS = ("site", "kind", "ex_mm", "ey_mm", "ez_mm", "error_norm_mm")


# The report's figures have a fixed layout, with margins in inches: constrained layout measures
# every text of a figure before each render, which was a quarter of the report's drawing time.
# Their margins hold what the figures put there (tick labels of a few digits, axis labels,
# titles); what has no bound, the site names under Fig. 7 and the patients' under Fig. 8, is
# measured (:func:`_text_size_in`), as are the titles, which set the figures' widths. Tests
# check that every text lies inside its figure and that none lies on another.


def figure_text(text: object) -> str:
    """``text`` from a file (a patient id, a label) as a figure shows it: escaped as the terminal
    shows it (:func:`fulcrum_analysis._text.printable`), and every ``$`` literal, so that matplotlib
    never reads it as mathtext (``a$\\foo$`` failed the whole figure)."""
    return printable(text).replace("$", r"\$")


def _inches_to_figure(
    fig: Figure, left: float, bottom: float, width: float, height: float
) -> tuple[float, float, float, float]:
    """A rectangle given in inches from the figure's lower-left corner, in figure fractions."""
    w, h = fig.get_size_inches()
    return (left / w, bottom / h, width / w, height / h)


def _set_margins(
    fig: Figure, rows: int, *, left: float, right: float, bottom: float, top: float, gap: float
) -> None:
    """Place the figure's column of ``rows`` subplots with margins and gaps in inches."""
    w, h = fig.get_size_inches()
    height = (h - bottom - top - (rows - 1) * gap) / rows
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h,
                        top=1.0 - top / h, hspace=gap / height)  # fmt: skip


def _bars(
    ax: Axes,
    x: npt.NDArray[np.float64],
    height: npt.NDArray[np.float64],
    width: float,
    **kwargs: object,
) -> PolyCollection:
    """Bars from 0 to ``height`` centred on ``x``, as one collection (``ax.bar`` makes a patch
    per bar and updates the limits for each: most of the time of building Fig. 7)."""
    x0, x1, zero = x - width / 2, x + width / 2, np.zeros_like(height)
    corners = np.stack([np.c_[x0, zero], np.c_[x0, height], np.c_[x1, height], np.c_[x1, zero]], 1)
    bars = PolyCollection(list(corners), linewidths=0, **kwargs)  # type: ignore[arg-type]
    bars.sticky_edges.y.append(0.0)  # as ax.bar: the value axis starts at 0 when all are >= 0
    ax.add_collection(bars)
    return bars


def _legend_above_data(ax: Axes, values: npt.NDArray[np.float64], height_in: float) -> None:
    """Y limits that hold 0 and the finite ``values`` with a margin and leave the top 0.4 in of
    the panel (``height_in`` tall) to a one-row legend at its upper left: a legend placed by
    ``loc="best"`` looks for room among lines and markers, not among bars drawn as a
    collection, and trying every place cost a tenth of drawing Fig. 7."""
    finite = values[np.isfinite(values)]
    low = min(0.0, float(finite.min())) if finite.size else 0.0
    high = max(0.0, float(finite.max())) if finite.size else 1.0
    pad = 0.05 * ((high - low) or 1.0)
    lo, hi = (low - pad if low < 0 else low), high + pad
    free = min(0.4 / height_in, 0.5)
    ax.set_ylim(lo, hi + (hi - lo) * free / (1.0 - free))


def _text_size_in(text: str, size: float | str, rotation_deg: float = 0.0) -> tuple[float, float]:
    """Width and height, inches, of ``text`` at the font size ``size`` (points or a name such
    as ``"large"``), turned by ``rotation_deg``."""
    prop = FontProperties(size=size)
    w, h, _ = text_to_path.get_text_width_height_descent(text, prop, ismath=False)
    c, s = abs(np.cos(np.radians(rotation_deg))), abs(np.sin(np.radians(rotation_deg)))
    return (w * c + h * s) / 72.0, (w * s + h * c) / 72.0


def subsample_indices(n: int, k: int) -> npt.NDArray[np.intp]:
    """At most ``k`` indices spread evenly over ``range(n)``, first and last included.

    Parameters
    ----------
    n
        Number of samples.
    k
        How many to keep (``k >= 1``).

    Returns
    -------
    (min(n, k),) intp
        Strictly increasing indices.
    """
    check_option("k", k, AT_LEAST_ONE)
    if n <= k:
        return np.arange(n, dtype=np.intp)
    return np.unique(np.linspace(0, n - 1, k).round().astype(np.intp))


def _as_points(name: str, a: npt.ArrayLike) -> npt.NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InvalidInputError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InvalidInputError(f"{name} contains NaN or Inf")
    return arr


@fill_doc
def probe_axes_figure(
    wrist_mm: npt.ArrayLike,
    axis: npt.ArrayLike,
    length_mm: npt.ArrayLike,
    fulcrum_mm: npt.ArrayLike,
    *,
    true_fulcrum_mm: npt.ArrayLike | None = None,
    max_lines: int = 150,
    n_samples: int | None = None,
    title: str | None = None,
) -> Figure:
    """Fig. 6: the probe axes of one session in 3D, with the least-squares fulcrum A.

    Each drawn axis is the segment from the wrist centre W_i along u_i over the probe length
    L_i, i.e. the probe itself; if all of them passed through one point, the fixed-fulcrum
    model would hold.

    Parameters
    ----------
    %(wrist_mm)s
    %(unit_axis)s
    %(length_mm)s
    %(fulcrum_mm)s
    true_fulcrum_mm : (m, 3), optional
        The true fulcrum's path (synthetic sessions), mm; drawn as a line when given.
    max_lines
        At most this many axes are drawn, spread evenly over the samples (a 3D plot of a
        million lines is unreadable and slow).
    n_samples
        How many samples the session has, when ``wrist_mm`` is already a subsample of them
        (only for the legend; default: ``len(wrist_mm)``).
    title
        Figure title.

    Returns
    -------
    Figure
        A 3D axes (the first; a cube centred on A with equal aspect): a
        :class:`~mpl_toolkits.mplot3d.art3d.Line3DCollection` with gid ``"probe-axis"`` (one
        segment per drawn axis, ``(W_i, tip_i)``), artists ``"fulcrum"`` and, if given,
        ``"true-fulcrum"``; beside it the 2D view along the mean probe axis: where each drawn
        axis crosses the plane through A perpendicular to it (``"crossings"``, mm from A), A
        (``"fulcrum-2d"``) and the true fulcrum's sideways path (``"true-fulcrum-2d"``).
    """
    w = _as_points("wrist_mm", wrist_mm)
    u = _as_points("axis", axis)
    if u.shape != w.shape:
        raise InvalidInputError(f"axis has shape {u.shape}, expected {w.shape} like wrist_mm")
    length = np.broadcast_to(np.asarray(length_mm, dtype=np.float64), (w.shape[0],))
    a = np.asarray(fulcrum_mm, dtype=np.float64).reshape(3)

    idx = subsample_indices(w.shape[0], max_lines)
    n_total = w.shape[0] if n_samples is None else int(n_samples)
    tips = w[idx] + length[idx, None] * u[idx]

    fig = Figure(figsize=(12.0, 5.8))
    ax = cast(Axes3D, fig.add_axes(_inches_to_figure(fig, 0.1, 0.4, 5.9, 5.0), projection="3d"))
    # one collection for every axis: drawing 150 Line3D artists costs ten times more
    segments = np.stack([w[idx], tips], axis=1)
    ax.add_collection3d(
        Line3DCollection(
            segments,
            colors="#7f7f7f",
            linewidths=0.6,
            alpha=0.5,
            gid="probe-axis",
            label=f"probe axis ({idx.size} of {n_total} samples)",
        )
    )
    # a cube centred on A that holds every drawn axis: equal aspect, A in the middle
    half = float(np.abs(segments.reshape(-1, 3) - a).max()) if segments.size else 1.0
    half = max(half, 1.0) * 1.02
    ax.set_xlim3d(a[0] - half, a[0] + half)
    ax.set_ylim3d(a[1] - half, a[1] + half)
    ax.set_zlim3d(a[2] - half, a[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    for axis_ in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis_.set_major_locator(MaxNLocator(4))  # a few ticks: their labels never overlap
    ax.tick_params(labelsize=8, pad=1)
    ax.plot(
        [a[0]],
        [a[1]],
        [a[2]],
        marker="o",
        markersize=9,
        linestyle="none",
        color="#d62728",
        gid="fulcrum",
        label=f"A = ({a[0]:.1f}, {a[1]:.1f}, {a[2]:.1f}) mm",
    )
    path = None if true_fulcrum_mm is None else _as_points("true_fulcrum_mm", true_fulcrum_mm)
    if path is not None:
        ax.plot(
            path[:, 0],
            path[:, 1],
            path[:, 2],
            color="#1f77b4",
            linewidth=1.8,
            gid="true-fulcrum",
            label="true fulcrum (simulation)",
        )
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.set_title(title or "Probe axes and least-squares fulcrum A", fontsize="medium")
    ax.legend(loc="upper left", fontsize="small")
    _crossings_panel(
        fig.add_axes(_inches_to_figure(fig, 6.85, 0.6, 4.8, 4.8)), w[idx], u[idx], a, path
    )
    return fig


def _crossings_panel(
    ax: Axes,
    wrist: npt.NDArray[np.float64],
    axis: npt.NDArray[np.float64],
    a: npt.NDArray[np.float64],
    truth: npt.NDArray[np.float64] | None,
) -> None:
    """Where each drawn axis crosses the plane through A perpendicular to the mean axis."""
    m = mean_axis(axis)
    e1 = np.cross(m, [1.0, 0.0, 0.0] if abs(m[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(m, e1)
    along = axis @ m
    ok = np.abs(along) > 1e-9
    t = ((a - wrist[ok]) @ m) / along[ok]
    cross = wrist[ok] + t[:, None] * axis[ok] - a
    ax.scatter(cross @ e1, cross @ e2, s=10, color="#7f7f7f", alpha=0.7, gid="crossings",
               label="probe axis crossing the plane")  # fmt: skip
    ax.plot([0.0], [0.0], marker="o", markersize=9, linestyle="none", color="#d62728",
            gid="fulcrum-2d", label="A")  # fmt: skip
    if truth is not None:
        d = truth - a
        ax.plot(d @ e1, d @ e2, color="#1f77b4", linewidth=1.8, gid="true-fulcrum-2d",
                label="true fulcrum, sideways (simulation)")  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("e1 (mm), perpendicular to the mean probe axis")
    ax.set_ylabel("e2 (mm)")
    ax.set_title("Seen along the mean probe axis: the sideways spread about A",
                 fontsize="medium")  # fmt: skip
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.legend(loc="upper right", fontsize="small")


def _check_sites(sites: pd.DataFrame, columns: Sequence[str]) -> None:
    missing = [c for c in columns if c not in sites.columns]
    if missing:
        raise InvalidInputError(
            f"site table lacks column(s) {', '.join(missing)}; expected the columns of "
            f"SessionAnalysis.sites_frame(): patient, site, kind, t_s, ex_mm, ey_mm, ez_mm, "
            "error_norm_mm"
        )


def _in_scheme_order(sites: pd.DataFrame) -> pd.DataFrame:
    order = sorted(range(len(sites)), key=lambda i: site_sort_key(str(sites["site"].iloc[i])))
    return sites.iloc[order].reset_index(drop=True)


def site_errors_figure(sites: pd.DataFrame, *, title: str | None = None) -> Figure:
    """Fig. 7: the tip error eps at each biopsy site of one patient.

    Parameters
    ----------
    sites : DataFrame
        One row per biopsy core with columns ``site``, ``kind``, ``ex_mm``, ``ey_mm``,
        ``ez_mm`` and ``error_norm_mm``, e.g. ``SessionAnalysis.sites_frame()``. Rows may come
        in any order; they are drawn in scheme order
        (:func:`fulcrum_analysis.sites.site_sort_key`): the 12 systematic sites, then the
        targeted cores. An optional column ``error_norm_sd_serial_mm``: the sd of ``|eps|``
        that the uncertainty of A explains (serially correlated residuals,
        ``SiteResult.error_norm_sd_serial_mm``), drawn as an error bar on each norm.
    title
        Figure title.

    Returns
    -------
    Figure
        Two axes sharing the site axis: the top one has a
        :class:`~matplotlib.collections.PolyCollection` of bars per component (gids
        ``"ex_mm"``, ``"ey_mm"``, ``"ez_mm"``, a bar per site, from 0 to the value), the bottom
        one a collection of a bar per site for the norm (gid ``"error_norm_mm"``), with
        ``error_norm_sd_serial_mm`` error bars (gid ``"sd-from-A"``)
        if given, and a horizontal line at the mean norm (gid ``"mean-norm"``). A dotted
        vertical line (gid ``"targeted-divider"``) separates the targeted cores, if any.
    """
    _check_sites(sites, _SITE_COLUMNS)
    if len(sites) == 0:
        raise InvalidInputError("site table is empty: the session has no biopsy events to plot")
    rows = _in_scheme_order(sites)
    labels = [str(s) for s in rows["site"]]
    x = np.arange(len(rows), dtype=np.float64)

    patient = figure_text(rows["patient"].iloc[0]) if "patient" in rows.columns else ""
    title = title or f"Fixed-fulcrum tip error at the biopsy sites {patient}".strip()
    width = max(
        6.0,
        0.5 * len(rows) + 2.0,
        _text_size_in(title, matplotlib.rcParams["figure.titlesize"])[0] + 0.5,
    )
    fig = Figure(figsize=(width, 6.0))
    ax_c, ax_n = cast(tuple[Axes, Axes], fig.subplots(2, 1, sharex=True))
    # under the lower panel: ticks, the turned site names, the axis label
    labels_in = max(
        _text_size_in(s, matplotlib.rcParams["xtick.labelsize"], 45.0)[1] for s in labels
    )
    bottom = 0.2 + labels_in + 0.3
    _set_margins(fig, 2, left=0.85, right=0.15, bottom=bottom, top=0.45, gap=0.25)
    panel_in = (6.0 - bottom - 0.45 - 0.25) / 2
    width = 0.26
    for k, comp in enumerate(("ex_mm", "ey_mm", "ez_mm")):
        _bars(
            ax_c,
            x + (k - 1) * width,
            rows[comp].to_numpy(dtype=np.float64),
            width,
            facecolors=COMPONENT_COLOURS[comp],
            label=f"$\\varepsilon_{comp[1]}$",
            gid=comp,
        )
    ax_c.axhline(0.0, color="black", linewidth=0.6)
    ax_c.set_ylabel("component of eps (mm)")
    _legend_above_data(ax_c, rows[["ex_mm", "ey_mm", "ez_mm"]].to_numpy(np.float64), panel_in)
    ax_c.legend(loc="upper left", fontsize="small", ncols=3)

    norm = rows["error_norm_mm"].to_numpy(dtype=np.float64)
    colours = ["#444444" if k == "systematic" else "#9467bd" for k in rows["kind"]]
    _bars(ax_n, x, norm, 0.6, facecolors=colours, gid="error_norm_mm")
    if "error_norm_sd_serial_mm" in rows.columns:
        sd = rows["error_norm_sd_serial_mm"].to_numpy(dtype=np.float64)
        bars = ax_n.errorbar(  # a norm is never below 0: the lower bar stops there
            x, norm, yerr=np.vstack([np.minimum(sd, norm), sd]), fmt="none",
            ecolor="#d62728", capsize=3, linewidth=1.0, label="±1 sd of |eps| from A (serial)",
        )  # fmt: skip
        for artist in bars.lines[2]:
            artist.set_gid("sd-from-A")
        tops = np.concatenate([norm, norm + sd])
    else:
        tops = norm
    mean = float(norm.mean())
    ax_n.axhline(
        mean, color="#ff7f0e", linestyle="--", gid="mean-norm", label=f"mean {mean:.2f} mm"
    )
    ax_n.set_ylabel("|eps| (mm)")
    _legend_above_data(ax_n, tops, panel_in)
    ax_n.legend(loc="upper left", fontsize="small", ncols=2)

    n_targeted = int((rows["kind"] == "targeted").sum())
    if 0 < n_targeted < len(rows):
        for ax in (ax_c, ax_n):
            ax.axvline(
                len(rows) - n_targeted - 0.5,
                color="black",
                linestyle=":",
                linewidth=0.8,
                gid="targeted-divider",
            )
    ax_n.set_xticks(x, labels, rotation=45)
    ax_n.set_xlabel("biopsy site")
    fig.suptitle(title)
    return fig


def cohort_boxplot_figure(
    sites: pd.DataFrame,
    *,
    title: str | None = None,
    mean_ci_mm: tuple[float, float] | None = None,
) -> Figure:
    """Fig. 8: per-session distribution of the error norm at the biopsy sites.

    Parameters
    ----------
    sites : DataFrame
        The cohort's site table: one row per core with columns ``patient`` and ``error_norm_mm``,
        and ``session`` (:func:`fulcrum_analysis.report.tables.site_table`): with it, each
        session is a box of its own, two sessions of a patient being labelled
        ``"a (session 1 of 2)"``, ``"a (session 2 of 2)"``; without it, a box per patient.
    title
        Figure title.
    mean_ci_mm : (float, float), optional
        The cohort mean's 95 % interval (patients as clusters), mm, drawn as a band about
        the mean line (gid ``"cohort-mean-ci"``).

    Returns
    -------
    Figure
        One axes: one box per session (in order of first appearance), the cores as points
        over it (gid ``"cores"``, one collection per box) and a horizontal line at the
        cohort mean of the norm over all cores (gid ``"cohort-mean"``).
    """
    _check_sites(sites, ("patient", "error_norm_mm"))
    if len(sites) == 0:
        raise InvalidInputError("site table is empty: no biopsy site in the cohort to plot")
    by = "session" if "session" in sites.columns else "patient"
    keys = list(dict.fromkeys(str(p) for p in sites[by]))
    groups = [
        sites.loc[sites[by].astype(str) == p, "error_norm_mm"].to_numpy(dtype=np.float64)
        for p in keys
    ]
    if by == "session":
        first = sites.groupby(sites[by].astype(str), sort=False)["patient"].first()
        labels = [figure_text(x) for x in session_labels([str(first[k]) for k in keys])]
    else:
        labels = [figure_text(x) for x in keys]
    title = title or "Fixed-fulcrum tip error per patient"
    rotation = 45.0 if len(keys) > 6 else 0.0
    extents = [_text_size_in(x, matplotlib.rcParams["xtick.labelsize"], rotation) for x in labels]
    # a label centred on the first (last) box, 0.25 in or more from the edge, may reach past it
    left, right = (max(margin, extents[k][0] / 2 - 0.15) for k, margin in ((0, 0.85), (-1, 0.15)))
    bottom = 0.2 + max(h for _, h in extents) + 0.3  # the labels and the axis label under them
    width = max(6.0, 0.7 * len(keys) + 2.0, _text_size_in(title, "large")[0] + 1.2)
    fig = Figure(figsize=(width, 3.5 + bottom + 0.4))  # the box plots 3.5 in high
    ax = fig.add_subplot()
    _set_margins(fig, 1, left=left, right=right, bottom=bottom, top=0.4, gap=0.0)
    positions = np.arange(1, len(keys) + 1, dtype=np.float64)
    ax.boxplot(
        groups, positions=positions, widths=0.55, showfliers=False, medianprops={"color": "#1f77b4"}
    )
    rng = np.random.default_rng(0)  # fixed jitter: the same figure for the same data
    for pos, g in zip(positions, groups, strict=True):
        jitter = rng.uniform(-0.12, 0.12, size=g.size)
        ax.scatter(pos + jitter, g, s=10, color="#444444", alpha=0.7, zorder=3, gid="cores")
    mean = float(sites["error_norm_mm"].to_numpy(dtype=np.float64).mean())
    ax.axhline(
        mean, color="#d62728", linestyle="--", gid="cohort-mean", label=f"cohort mean {mean:.2f} mm"
    )
    if mean_ci_mm is not None:
        lo, hi = mean_ci_mm
        ax.axhspan(lo, hi, color="#d62728", alpha=0.15, linewidth=0, gid="cohort-mean-ci",
                   label=f"95 % interval {lo:.2f} to {hi:.2f} mm")  # fmt: skip
    ax.set_xticks(positions, labels, rotation=rotation)
    ax.set_xlabel("patient")
    ax.set_ylabel("|eps| at the biopsy sites (mm)")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="upper right", fontsize="small")
    ax.set_title(title)
    return fig


def fulcrum_trajectory_figure(
    t_s: npt.ArrayLike,
    fulcrum_mm: npt.ArrayLike,
    sd_mm: npt.ArrayLike,
    *,
    fixed_fulcrum_mm: npt.ArrayLike | None = None,
    true_t_s: npt.ArrayLike | None = None,
    true_fulcrum_mm: npt.ArrayLike | None = None,
    event_t_s: npt.ArrayLike | None = None,
    n_sigma: float = 2.0,
    band_label: str | None = None,
    title: str | None = None,
) -> Figure:
    """The moving fulcrum over a session, one panel per coordinate, with its uncertainty band.

    Parameters
    ----------
    t_s : (m,)
        Times of the tracked estimates, s.
    fulcrum_mm : (m, 3)
        Tracked fulcrum (sliding-window fit), mm.
    sd_mm : (m, 3)
        Standard deviation of each coordinate (square root of the covariance diagonal), mm.
        For a recording, pass the one that allows for serially correlated residuals
        (``FulcrumTrajectory.sd_serial_mm``): the iid ``cov_mm2`` is far too small.
    fixed_fulcrum_mm : (3,), optional
        The whole-session fit A, drawn as a horizontal line in each panel.
    true_t_s, true_fulcrum_mm : (k,) and (k, 3), optional
        The true fulcrum (synthetic sessions).
    event_t_s : (e,), optional
        Biopsy event times, s, marked as ticks on the bottom panel.
    n_sigma
        Half-width of the band in standard deviations.
    band_label
        Legend entry of the band (default ``"±2 sd"`` for ``n_sigma=2``).
    title
        Figure title.

    Returns
    -------
    Figure
        Three axes (x, y, z); in each, a line with gid ``"tracked"``, a band with gid
        ``"band"``, and if given lines with gids ``"fixed"`` and ``"true"``; the events are
        one :class:`~matplotlib.collections.LineCollection` (gid ``"event"``, a segment each)
        on the bottom panel.
    """
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    a = _as_points("fulcrum_mm", fulcrum_mm)
    sd = np.asarray(sd_mm, dtype=np.float64)
    if a.shape[0] != t.shape[0] or sd.shape != a.shape:
        raise InvalidInputError(
            f"trajectory: t_s {t.shape}, fulcrum_mm {a.shape} and sd_mm {sd.shape} must have "
            f"shapes (m,), (m, 3), (m, 3)"
        )
    truth = None
    if true_fulcrum_mm is not None and true_t_s is not None:
        truth = (
            np.asarray(true_t_s, dtype=np.float64).reshape(-1),
            _as_points("true_fulcrum_mm", true_fulcrum_mm),
        )

    fig = Figure(figsize=(8.0, 6.5))
    axes = cast(Sequence[Axes], fig.subplots(3, 1, sharex=True))
    _set_margins(fig, 3, left=0.85, right=0.15, bottom=0.85, top=0.45, gap=0.2)
    fixed = None if fixed_fulcrum_mm is None else np.asarray(fixed_fulcrum_mm, float).reshape(3)
    for k, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        ax.fill_between(
            t,
            a[:, k] - n_sigma * sd[:, k],
            a[:, k] + n_sigma * sd[:, k],
            color="#1f77b4",
            alpha=0.25,
            linewidth=0,
            gid="band",
            label=band_label or f"±{n_sigma:g} sd",
        )
        ax.plot(
            t,
            a[:, k],
            color="#1f77b4",
            linewidth=1.2,
            gid="tracked",
            label="tracked (sliding window)",
        )
        if truth is not None:
            ax.plot(
                truth[0],
                truth[1][:, k],
                color="black",
                linestyle="--",
                linewidth=1.0,
                gid="true",
                label="true (simulation)",
            )
        if fixed is not None:
            ax.axhline(
                fixed[k],
                color="#d62728",
                linestyle=":",
                linewidth=1.2,
                gid="fixed",
                label="whole-session A",
            )
        ax.set_ylabel(f"A_{name} (mm)")
    if event_t_s is not None:
        ev = np.asarray(event_t_s, dtype=np.float64).reshape(-1)
        if ev.size:  # one collection of vertical lines, not an artist per event
            ticks = LineCollection(
                list(np.stack([np.c_[ev, np.zeros_like(ev)], np.c_[ev, np.ones_like(ev)]], 1)),
                transform=axes[-1].get_xaxis_transform(),  # x in s, y over the whole panel
                colors="#9467bd", linewidths=0.5, alpha=0.6, gid="event",
            )  # fmt: skip
            axes[-1].add_collection(ticks, autolim=False)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 0.0), fontsize="small",
               ncols=len(labels))  # fmt: skip
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title or "Fulcrum over the session")
    return fig


def sensitivity_figure(
    intervals: pd.DataFrame, *, paper_mm: float | None = 7.5, title: str | None = None
) -> Figure:
    """The cohort mean tip error under each fulcrum definition, with its 95 % interval.

    Parameters
    ----------
    intervals : DataFrame
        :func:`fulcrum_analysis.report.statistics.interval_table` (its ``group == "all"`` rows
        are drawn, in table order): columns ``definition``, ``group``, ``mean_error_mm``,
        ``ci95_low_mm``, ``ci95_high_mm``.
    paper_mm : float, optional
        The paper's cohort mean, drawn as a horizontal line (gid ``"paper"``).
    title
        Figure title.

    Returns
    -------
    Figure
        One axes: a point per definition (gid ``"means"``) with its interval as an error bar
        (gid ``"ci95"``); a definition no session could compute is labelled "not computed".
    """
    rows = intervals[intervals["group"] == "all"]
    if rows.empty:
        raise InvalidInputError("interval table has no 'all' row: nothing to plot")
    names = [str(d) for d in rows["definition"]]
    mean = rows["mean_error_mm"].to_numpy(dtype=np.float64)
    lo = rows["ci95_low_mm"].to_numpy(dtype=np.float64)
    hi = rows["ci95_high_mm"].to_numpy(dtype=np.float64)
    x = np.arange(len(names), dtype=np.float64)
    title = title or "Cohort mean tip error under each fulcrum definition"
    fig = Figure(figsize=(max(6.5, _text_size_in(title, "large")[0] + 1.2), 4.4))
    ax = fig.add_subplot()
    # the legend goes below the axis label, out of the data: inside the axes it covered the
    # first interval (issue 25 §5)
    _set_margins(fig, 1, left=0.85, right=0.15, bottom=1.05, top=0.4, gap=0.0)
    ok = np.isfinite(mean)
    has_ci = ok & np.isfinite(lo) & np.isfinite(hi)
    ax.errorbar(
        x[has_ci], mean[has_ci], yerr=np.vstack([mean - lo, hi - mean])[:, has_ci], fmt="none",
        ecolor="#1f77b4", capsize=5, gid="ci95", label="95 % interval (patients as clusters)",
    )  # fmt: skip
    ax.scatter(x[ok], mean[ok], color="#1f77b4", zorder=3, gid="means", label="cohort mean")
    for k in np.flatnonzero(~ok):
        ax.annotate("not computed", (x[k], 0.0), ha="center", va="bottom", fontsize="small")
    if paper_mm is not None:
        ax.axhline(paper_mm, color="#d62728", linestyle="--", gid="paper",
                   label=f"paper {paper_mm:g} mm")  # fmt: skip
    ax.set_xticks(x, names)
    ax.set_xlabel("samples A is fitted on")
    ax.set_ylabel("mean |eps| at the biopsy sites (mm)")
    ax.set_ylim(bottom=0.0)
    fig.legend(loc="lower center", bbox_to_anchor=(0.5, 0.0), ncols=3, fontsize="small",
               frameon=False)  # fmt: skip
    ax.set_title(title)
    return fig


def line_distance_figure(
    t_s: npt.ArrayLike, distance_mm: npt.ArrayLike, *, title: str | None = None
) -> Figure:
    """The distance of the probe axis from the fixed fulcrum A over time, and its distribution.

    For a lab recording (no biopsy sites): the line residuals of the fit, sample by sample
    (top) and as a histogram (bottom), with their rms. A frame that is not the shaft's, or a
    fulcrum that moves, shows here as distances far above the noise.
    """
    t = np.asarray(t_s, dtype=np.float64)
    d = np.asarray(distance_mm, dtype=np.float64)
    if t.shape != d.shape or t.ndim != 1 or t.size == 0:
        raise InvalidInputError(
            f"t_s and distance_mm must be one value per line, got shapes {t.shape} and {d.shape}"
        )
    fig = Figure(figsize=(7.0, 5.2))
    top_ax, hist_ax = fig.subplots(2, 1)
    _set_margins(fig, 2, left=0.8, right=0.2, bottom=0.55, top=0.45, gap=0.75)
    rms = float(np.sqrt(np.mean(d * d)))
    top_ax.plot(t, d, ".", ms=2, color=COMPONENT_COLOURS["error_norm_mm"])
    top_ax.axhline(rms, color=COMPONENT_COLOURS["ez_mm"], lw=1, label=f"rms {rms:.3f} mm")
    top_ax.set_xlabel("t (s)")
    top_ax.set_ylabel("distance from A (mm)")
    top_ax.legend(loc="upper right", fontsize="small")
    hist_ax.hist(d, bins=40, color=COMPONENT_COLOURS["ex_mm"])
    hist_ax.set_xlabel("distance of the probe axis from A (mm)")
    hist_ax.set_ylabel("lines")
    if title:
        fig.suptitle(title, fontsize="medium")
    return fig
