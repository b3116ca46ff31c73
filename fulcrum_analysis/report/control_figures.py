"""Figures of the control study (paper Fig. 11-13, Table 1): functions of data, returning Figures.

=================================  =================================================================
function                           what it shows
=================================  =================================================================
:func:`tip_steps_figure`           Fig. 11-12: tip displacement along x (z) during the x (z) steps,
                                   asked and achieved per estimator, and the estimate of J_xx (J_zz)
                                   against the plant's true value
:func:`cross_figure`               Fig. 13: the tip's cross in the x-z plane, and the probe axes at
                                   the end of every step in the two side views (x-y, z-y), which do
                                   not meet at the measured fulcrum
:func:`table1_figure`              Table 1: the error of each step per estimator, and the means
=================================  =================================================================

Each builds a :class:`matplotlib.figure.Figure` directly (no ``pyplot``: nothing is registered with
a GUI backend) and never calls ``show()``. Artists carry a ``gid`` (``"tip-<estimator>"``,
``"jac-<estimator>"``, ``"jac-true"``, ``"desired"``, ``"probe-axis"``, ``"measured-fulcrum"``,
``"fitted-fulcrum"``, ``"bar-<estimator>"``) so tests and callers can find them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from matplotlib.figure import Figure

from fulcrum_analysis.core.jacobian import estimator_colour, estimator_label
from fulcrum_analysis.errors import InvalidInputError

if TYPE_CHECKING:
    from fulcrum_analysis.sim.control import ControlRun, ControlStudy

__all__ = ["cross_figure", "table1_figure", "tip_steps_figure"]


_AXIS_INDEX = {"x": 0, "z": 2}


#: One colour and one label per estimator, the same in every figure: the registry's.
_colour = estimator_colour
_label = estimator_label


def _pick(study: ControlStudy, estimators: Sequence[str] | None) -> list[ControlRun]:
    names = list(study.estimators if estimators is None else estimators)
    missing = [n for n in names if n not in study.estimators]
    if missing or not names:
        raise InvalidInputError(
            f"estimators: the study ran {', '.join(study.estimators)}; asked for {names}"
        )
    return [study.run(n) for n in names]


def tip_steps_figure(
    study: ControlStudy,
    axes: Sequence[str] = ("x", "z"),
    *,
    estimators: Sequence[str] | None = None,
) -> Figure:
    """Fig. 11 (x) and Fig. 12 (z): tip displacement and the J entry during the steps of an axis.

    Parameters
    ----------
    study
        The result of :func:`~fulcrum_analysis.sim.control.run_control_study`.
    axes
        ``"x"`` and/or ``"z"``: one column per axis.
    estimators
        Which runs to draw (default: all).

    Returns
    -------
    Figure
        Two rows per column: the tip displacement along the axis from the initial tip position
        (mm; asked, dashed black, and achieved, one line per estimator), then the estimate of
        ``J_aa`` (one line per estimator) with the plant's true value (dotted black).
    """
    runs = _pick(study, estimators)
    cols = list(axes)
    bad = [a for a in cols if a not in _AXIS_INDEX]
    if bad or not cols:
        raise InvalidInputError(f"axes: expected 'x' and/or 'z', got {cols}")
    fig = Figure(figsize=(5.5 * len(cols), 6.5), layout="constrained")
    grid = fig.subplots(2, len(cols), sharex="col", squeeze=False)
    ref = runs[0]
    # the plant's J depends on where the wrist went: show it along the Eq. 3 run if drawn
    truth = next((r for r in runs if r.estimator == "eq3"), ref)
    for c, name in enumerate(cols):
        a = _AXIS_INDEX[name]
        first = 0 if a == 0 else 4
        k0 = int(ref.step_start[first])
        k1 = int(ref.step_start[first + 4]) if first + 4 < len(ref.step_start) else ref.t_s.size
        sl = slice(max(k0 - 50, 0), k1)
        t = ref.t_s[sl]
        top, bottom = grid[0, c], grid[1, c]
        # the initial tip position, as the experiment takes it (mean over the end of the hold)
        s0 = int(ref.step_start[0])
        origin = float(ref.tip_mm[max(s0 - 50, 0) : s0, a].mean())
        desired = ref.tip_desired_mm[sl, a] - origin
        top.plot(t, desired, "k--", lw=1.2, label="asked", gid="desired")
        for run in runs:
            top.plot(
                t,
                run.tip_mm[sl, a] - origin,
                color=_colour(run.estimator),
                lw=0.9,
                label=f"{_label(run.estimator)} ({run.mean_error_mm:.2f} mm)",
                gid=f"tip-{run.estimator}",
            )
            bottom.plot(
                t,
                run.jacobian[sl, a, a],
                color=_colour(run.estimator),
                lw=1.2,
                label=_label(run.estimator),
                gid=f"jac-{run.estimator}",
            )
        bottom.plot(
            t,
            truth.jacobian_true[sl, a, a],
            "k:",
            lw=1.5,
            label=f"plant (along the {truth.estimator} run)",
            gid="jac-true",
        )
        top.set_title(f"Fig. {11 if a == 0 else 12}: steps along {name}")
        top.set_ylabel(f"tip displacement along {name} (mm)")
        bottom.set_ylabel(f"J_{name}{name}")
        bottom.set_xlabel("time (s)")
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
    grid[0, 0].legend(fontsize=9, loc="best")
    grid[1, 0].legend(fontsize=9, loc="best")
    return fig


def cross_figure(study: ControlStudy, estimator: str = "eq3", *, n_axes: int = 9) -> Figure:
    """Fig. 13: the cross of tip positions, and the probe axes, which share no fixed point.

    Parameters
    ----------
    study
        The result of :func:`~fulcrum_analysis.sim.control.run_control_study`.
    estimator
        Which run to draw (falls back to the first run if absent).
    n_axes : int
        Probe axes drawn in the side views: the initial steady state and the end of each step
        (9 for the 8-step cross; fewer takes the first ones).

    Returns
    -------
    Figure
        Left: tip (T) and wrist (W) trajectories in the x-z plane with the asked cross. Middle
        and right: side views x-y and z-y with the probe axes (W to T, black) at the steady
        states, the measured fulcrum and the fitted one; a fixed fulcrum would be the point all
        axes pass through.
    """
    run = study.run(estimator) if estimator in study.estimators else study.runs[0]
    fig = Figure(figsize=(12.0, 4.6), layout="constrained")
    plane, side_x, side_z = fig.subplots(1, 3)
    plane.plot(
        run.wrist_mm[:, 0],
        run.wrist_mm[:, 2],
        color="#999999",
        lw=0.6,
        label="wrist W",
        gid="wrist-path",
    )
    plane.plot(
        run.tip_mm[:, 0],
        run.tip_mm[:, 2],
        color=_colour(run.estimator),
        lw=0.8,
        label="tip T",
        gid="tip-path",
    )
    ends = np.append(run.step_start[1:], run.t_s.size) - 1
    desired_ends = run.tip_desired_mm[ends]
    plane.plot(
        desired_ends[:, 0],
        desired_ends[:, 2],
        "ko",
        mfc="none",
        ms=7,
        label="tip asked",
        gid="desired",
    )
    plane.set_aspect("equal", adjustable="datalim")
    plane.set_xlabel("x (mm)")
    plane.set_ylabel("z (mm)")
    plane.set_title(f"Fig. 13: the cross ({_label(run.estimator)})")
    plane.legend(fontsize=10)
    plane.grid(alpha=0.3)

    # steady states: the end of the hold, then the end of each step
    idx = np.concatenate([[run.step_start[0] - 1], ends])[: max(int(n_axes), 1)]
    for ax, (c, name) in zip((side_x, side_z), ((0, "x"), (2, "z")), strict=True):
        for j, k in enumerate(idx):
            w, t = run.wrist_true_mm[k], run.tip_true_mm[k]
            ax.plot(
                [w[c], t[c]],
                [w[1], t[1]],
                "k-",
                lw=0.8,
                label="probe axes" if j == 0 else None,
                gid="probe-axis",
            )
        m = study.measured_fulcrum_mm
        f = study.fitted_fulcrum_mm
        ax.plot(m[c], m[1], "rx", ms=9, mew=2, label="measured fulcrum", gid="measured-fulcrum")
        ax.plot(f[c], f[1], "b+", ms=10, mew=2, label="fitted fulcrum", gid="fitted-fulcrum")
        ax.set_xlabel(f"{name} (mm)")
        ax.set_ylabel("y, penetration (mm)")
        ax.set_title(f"side view {name}-y: probe axes at steady state")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=10, loc="lower left")
    return fig


def table1_figure(study: ControlStudy, estimators: Sequence[str] | None = None) -> Figure:
    """Table 1 as bars: the error of each of the 8 steps per estimator, and the mean.

    Parameters
    ----------
    study
        The result of :func:`~fulcrum_analysis.sim.control.run_control_study`.
    estimators
        Which runs to draw (default: all).

    Returns
    -------
    Figure
        Grouped bars (mm), one group per step plus ``mean``, one bar per estimator.
    """
    runs = _pick(study, estimators)
    labels = [s.label for s in runs[0].steps] + ["mean"]
    x = np.arange(len(labels), dtype=float)
    width = 0.8 / len(runs)
    fig = Figure(figsize=(9.0, 4.0), layout="constrained")
    ax = fig.subplots()
    for j, run in enumerate(runs):
        vals = [s.error_mm for s in run.steps] + [run.mean_error_mm]
        ax.bar(
            x + (j - (len(runs) - 1) / 2) * width,
            vals,
            width,
            color=_colour(run.estimator),
            label=f"{_label(run.estimator)}: {run.mean_error_mm:.2f} mm",
            gid=f"bar-{run.estimator}",
        )
    ax.set_xticks(x, labels)
    ax.set_ylabel("|10 mm - displacement norm| (mm)")
    ax.set_title("Table 1: step errors along the cross")
    ax.legend(fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    return fig
