"""The report's figures: the artists they hold (points, lines, labels), not how they look."""

from __future__ import annotations

import re
from unittest import mock

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text

from fulcrum_analysis.errors import InvalidInputError
from fulcrum_analysis.report import figures as figs
from fulcrum_analysis.sites import SYSTEMATIC_SITES
from tests._report_sessions import make_session


def _gid(fig: Figure, gid: str) -> list:
    return [a for a in fig.findobj() if getattr(a, "get_gid", lambda: None)() == gid]


def _bar_heights(ax, gid: str) -> list[float]:
    """Heights of the bars of the collection ``gid`` in ``ax``, checking each starts at 0."""
    (bars,) = [c for c in ax.collections if c.get_gid() == gid]
    corners = np.array([p.vertices[:4] for p in bars.get_paths()])
    np.testing.assert_array_equal(corners[:, [0, 3], 1], 0.0)
    return list(corners[:, 1, 1])


def _site_frame(labels: list[str], seed: int = 0, patient: str = "p") -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    e = rng.normal(scale=4.0, size=(len(labels), 3))
    return pd.DataFrame(
        {
            "patient": patient,
            "site": labels,
            "kind": ["targeted" if s.startswith("T") else "systematic" for s in labels],
            "t_s": np.arange(len(labels), dtype=float),
            "ex_mm": e[:, 0],
            "ey_mm": e[:, 1],
            "ez_mm": e[:, 2],
            "error_norm_mm": np.linalg.norm(e, axis=1),
        }
    )


def test_subsample_indices_spread_and_bounded() -> None:
    idx = figs.subsample_indices(1000, 10)
    assert idx.size == 10 and idx[0] == 0 and idx[-1] == 999
    assert np.all(np.diff(idx) > 0)
    assert figs.subsample_indices(5, 10).tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(InvalidInputError, match=r"^k: expected an integer >= 1, got 0$"):
        figs.subsample_indices(5, 0)


def test_probe_axes_figure_lines_fulcrum_and_truth() -> None:
    s = make_session(n=1000)
    a = np.array([1.0, 2.0, 3.0])
    fig = figs.probe_axes_figure(
        s.wrist_mm, s.axis, s.probe_length_mm, a,
        true_fulcrum_mm=s.truth["fulcrum"].values, max_lines=40,
    )  # fmt: skip
    (axes,) = _gid(fig, "probe-axis")  # one collection, not an artist per line
    segments = np.asarray(axes._segments3d)
    assert segments.shape == (40, 2, 3)
    # each drawn axis runs from W_i to the tip W_i + L u_i of a sample, the first and last included
    np.testing.assert_allclose(segments[0, 0], s.wrist_mm[0])
    np.testing.assert_allclose(segments[0, 1], s.tip_mm[0])
    np.testing.assert_allclose(segments[-1, 1], s.tip_mm[-1])
    # the view holds every drawn axis (a collection does not scale the axes by itself)
    lo = np.array([fig.axes[0].get_xlim3d()[0], fig.axes[0].get_ylim3d()[0],
                   fig.axes[0].get_zlim3d()[0]])  # fmt: skip
    assert np.all(segments.reshape(-1, 3).min(axis=0) >= lo - 1e-9)
    (fulcrum,) = _gid(fig, "fulcrum")
    np.testing.assert_allclose(np.array(fulcrum.get_data_3d()).ravel(), a)
    (truth,) = _gid(fig, "true-fulcrum")
    assert np.array(truth.get_data_3d()).shape == (3, 1000)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == [
        "probe axis (40 of 1000 samples)",
        "A = (1.0, 2.0, 3.0) mm",
        "true fulcrum (simulation)",
    ]


def test_probe_axes_figure_without_truth_and_bad_shape() -> None:
    s = make_session(n=50, truth=False)
    fig = figs.probe_axes_figure(s.wrist_mm, s.axis, 250.0, np.zeros(3))
    (axes,) = _gid(fig, "probe-axis")
    assert np.asarray(axes._segments3d).shape == (50, 2, 3)
    assert _gid(fig, "true-fulcrum") == []
    legend = fig.axes[0].get_legend().get_texts()[0].get_text()
    assert legend == "probe axis (50 of 50 samples)"
    # lines already subsampled from a longer session: the legend says from how many
    fig = figs.probe_axes_figure(s.wrist_mm, s.axis, 250.0, np.zeros(3), n_samples=123_456)
    legend = fig.axes[0].get_legend().get_texts()[0].get_text()
    assert legend == "probe axis (50 of 123456 samples)"
    with pytest.raises(
        InvalidInputError, match=re.escape("axis must have shape (n, 3), got (50, 2)")
    ):
        figs.probe_axes_figure(s.wrist_mm, s.axis[:, :2], 250.0, np.zeros(3))


def test_site_errors_figure_scheme_order_bars_and_divider() -> None:
    labels = ["T2", *reversed(SYSTEMATIC_SITES), "T1", "T3"]
    frame = _site_frame(labels, patient="patient-07")
    fig = figs.site_errors_figure(frame)
    ax_c, ax_n = fig.axes
    expected = [*SYSTEMATIC_SITES, "T1", "T2", "T3"]
    assert [t.get_text() for t in ax_n.get_xticklabels()] == expected
    by_site = frame.set_index("site")
    for comp in ("ex_mm", "ey_mm", "ez_mm"):
        np.testing.assert_array_equal(_bar_heights(ax_c, comp), by_site.loc[expected, comp])
    norms = _bar_heights(ax_n, "error_norm_mm")
    np.testing.assert_array_equal(norms, by_site.loc[expected, "error_norm_mm"])
    (mean,) = _gid(fig, "mean-norm")
    assert mean.get_ydata()[0] == pytest.approx(frame["error_norm_mm"].mean())
    dividers = _gid(fig, "targeted-divider")
    assert len(dividers) == 2 and dividers[0].get_xdata()[0] == pytest.approx(11.5)
    assert fig.get_suptitle() == "Fixed-fulcrum tip error at the biopsy sites patient-07"
    legend = [t.get_text() for t in ax_c.get_legend().get_texts()]
    assert legend == ["$\\varepsilon_x$", "$\\varepsilon_y$", "$\\varepsilon_z$"]


def test_site_errors_figure_draws_a_site_without_a_value() -> None:
    frame = _site_frame(list(SYSTEMATIC_SITES))
    frame.loc[3, ["ex_mm", "error_norm_mm"]] = np.nan  # a core the session has no tip for
    frame["error_norm_sd_serial_mm"] = np.where(np.arange(12) == 5, np.nan, 1.0)
    fig = figs.site_errors_figure(frame)
    assert _layout_problems(fig) == []  # drawn, its limits from the values it has
    assert fig.axes[1].get_ylim()[1] > np.nanmax(frame["error_norm_mm"] + 1.0)


def test_site_errors_figure_patient_without_targeted_cores() -> None:
    fig = figs.site_errors_figure(_site_frame(list(SYSTEMATIC_SITES)))
    ax_n = fig.axes[1]
    assert [t.get_text() for t in ax_n.get_xticklabels()] == list(SYSTEMATIC_SITES)
    assert len(_bar_heights(ax_n, "error_norm_mm")) == 12
    assert _gid(fig, "targeted-divider") == []


def test_site_errors_figure_rejects_empty_and_missing_columns() -> None:
    with pytest.raises(InvalidInputError, match="site table is empty"):
        figs.site_errors_figure(_site_frame([]))
    with pytest.raises(
        InvalidInputError, match=re.escape("site table lacks column(s) ez_mm, error_norm_mm")
    ):
        figs.site_errors_figure(_site_frame(["RBL"]).drop(columns=["ez_mm", "error_norm_mm"]))


def test_cohort_boxplot_one_box_per_patient_points_and_mean() -> None:
    frames = [
        _site_frame(list(SYSTEMATIC_SITES) + (["T1", "T2"] if k % 2 else []), k, f"patient-{k}")
        for k in range(4)
    ]
    sites = pd.concat(frames, ignore_index=True)
    fig = figs.cohort_boxplot_figure(sites)
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.get_xticklabels()] == [f"patient-{k}" for k in range(4)]
    points = _gid(fig, "cores")
    assert [len(p.get_offsets()) for p in points] == [12, 14, 12, 14]
    for p, f in zip(points, frames, strict=True):
        np.testing.assert_allclose(np.asarray(p.get_offsets())[:, 1], f["error_norm_mm"])
    medians = [ln for ln in ax.lines if ln.get_color() == "#1f77b4"]
    assert len(medians) == 4
    np.testing.assert_allclose([m.get_ydata()[0] for m in medians],
                               [np.median(f["error_norm_mm"]) for f in frames])  # fmt: skip
    (mean,) = _gid(fig, "cohort-mean")
    assert mean.get_ydata()[0] == pytest.approx(sites["error_norm_mm"].mean())
    assert (
        ax.get_legend().get_texts()[0].get_text()
        == f"cohort mean {sites['error_norm_mm'].mean():.2f} mm"
    )


def test_fulcrum_trajectory_figure_panels_band_truth() -> None:
    t = np.linspace(0.0, 100.0, 51)
    a = np.c_[t, 2 * t, 3 * t]
    sd = np.full_like(a, 0.5)
    fig = figs.fulcrum_trajectory_figure(
        t, a, sd, fixed_fulcrum_mm=[1.0, 2.0, 3.0], true_t_s=t[:10], true_fulcrum_mm=a[:10],
        event_t_s=[10.0, 20.0, 30.0],
    )  # fmt: skip
    assert len(fig.axes) == 3
    assert len(_gid(fig, "tracked")) == 3 and len(_gid(fig, "band")) == 3
    assert len(_gid(fig, "true")) == 3 and len(_gid(fig, "fixed")) == 3
    (events,) = _gid(fig, "event")  # one collection, a vertical segment per event
    np.testing.assert_allclose([seg[:, 0] for seg in events.get_segments()],
                               [[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]])  # fmt: skip
    assert fig.axes[2].get_xlim() == pytest.approx((-5.0, 105.0))  # events do not move the view
    (legend,) = fig.legends  # one legend for the three panels
    assert [t.get_text() for t in legend.get_texts()] == [
        "±2 sd", "tracked (sliding window)", "true (simulation)", "whole-session A"
    ]  # fmt: skip
    for k, ax in enumerate(fig.axes):
        (line,) = [ln for ln in ax.lines if ln.get_gid() == "tracked"]
        np.testing.assert_allclose(line.get_ydata(), a[:, k])
        (band,) = [c for c in ax.collections if c.get_gid() == "band"]
        ys = band.get_paths()[0].vertices[:, 1]
        assert ys.min() == pytest.approx(a[:, k].min() - 1.0)
        assert ys.max() == pytest.approx(a[:, k].max() + 1.0)
        assert ax.get_ylabel() == f"A_{'xyz'[k]} (mm)"


def test_fulcrum_trajectory_figure_shape_mismatch() -> None:
    with pytest.raises(InvalidInputError, match="trajectory: t_s"):
        figs.fulcrum_trajectory_figure(np.arange(3.0), np.zeros((4, 3)), np.zeros((4, 3)))


def test_probe_axes_figure_has_a_view_along_the_mean_axis() -> None:
    rng = np.random.default_rng(4)
    p = np.array([10.0, 20.0, 30.0])
    u = np.array([0.0, 0.0, 1.0]) + 0.2 * rng.standard_normal((60, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    wrist = p - 120.0 * u  # every axis passes through p, 120 mm from its wrist centre
    fig = figs.probe_axes_figure(wrist, u, 250.0, p)
    ax3d, ax2d = fig.axes[0], fig.axes[1]
    # the 3D view: a cube centred on A with equal aspect
    lims = np.array([ax3d.get_xlim3d(), ax3d.get_ylim3d(), ax3d.get_zlim3d()])
    np.testing.assert_allclose(lims.mean(axis=1), p)
    np.testing.assert_allclose(np.ptp(lims, axis=1), np.ptp(lims[0]))
    (crossings,) = _gid(fig, "crossings")
    np.testing.assert_allclose(crossings.get_offsets(), 0.0, atol=1e-9)  # all through A
    # A 3 mm off sideways: every crossing 3 mm from it
    off = p + np.array([3.0, 0.0, 0.0])
    fig = figs.probe_axes_figure(wrist, u, 250.0, off)
    (crossings,) = _gid(fig, "crossings")
    np.testing.assert_allclose(np.linalg.norm(crossings.get_offsets(), axis=1), 3.0, rtol=0.02)
    labels = [t.get_text() for t in ax2d.get_legend().get_texts()]
    assert labels == ["probe axis crossing the plane", "A"]


def test_every_png_of_a_session_is_at_least_150_dpi() -> None:
    import io

    from PIL import Image

    from fulcrum_analysis.report.cohort_figures import render_patient_figures
    from fulcrum_analysis.report.patient import PatientOptions, result_from_session

    opts = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)
    r = result_from_session(make_session("p", n=900, seed=2), opts, file_name="p.mcap")
    drawn = render_patient_figures(r)
    assert set(drawn) == {"sites", "axes", "trajectory"}
    for key, by_format in drawn.items():
        dpi = Image.open(io.BytesIO(by_format["png"])).info["dpi"]
        assert min(dpi) >= 149.9, (key, dpi)


def _layout_problems(fig: Figure) -> list[str]:
    """What a reader would miss once ``fig`` is drawn: a text cut by the figure's edge, or a
    title, axis label or figure legend on another of them or on a tick label."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    drawn: list[Text] = []
    draw = Text.draw

    def recording(self: Text, renderer: object) -> None:
        draw(self, renderer)
        if self.get_visible() and self.get_text().strip():
            drawn.append(self)

    canvas = FigureCanvasAgg(fig)
    with mock.patch.object(Text, "draw", recording):
        canvas.draw()
    renderer = canvas.get_renderer()
    box = fig.bbox
    problems = []
    for t in drawn:
        b = t.get_window_extent(renderer)
        if b.x0 < box.x0 - 0.5 or b.y0 < box.y0 - 0.5 or b.x1 > box.x1 + 0.5 or b.y1 > box.y1 + 0.5:
            problems.append(f"{t.get_text()!r} leaves the figure")
    placed = [fig._suptitle] if fig._suptitle is not None else []
    ticks = []
    for ax in fig.axes:
        placed.append(ax.title)
        if ax.name != "3d":
            placed += [ax.xaxis.label, ax.yaxis.label]
            ticks += [t for t in drawn if t in {*ax.get_xticklabels(), *ax.get_yticklabels()}]
    placed = [t for t in placed if t in drawn]
    boxes = [(repr(t.get_text()), t.get_window_extent(renderer)) for t in placed]
    boxes += [(f"legend {k}", lg.get_window_extent(renderer)) for k, lg in enumerate(fig.legends)]
    tick_boxes = [(repr(t.get_text()), t.get_window_extent(renderer)) for t in ticks]
    for i, (name, b) in enumerate(boxes):
        for other, c in [*boxes[i + 1 :], *tick_boxes]:
            if b.overlaps(c):
                problems.append(f"{name} overlaps {other}")
    return problems


@pytest.mark.parametrize(
    "labels",
    [
        [*SYSTEMATIC_SITES, "T1", "T2", "T3"],
        ["RBL", "T1", "T1234567890123"],  # a targeted core's label has no bound on its length
        [f"T{k}" for k in range(1, 41)],
    ],
)
def test_site_errors_figure_keeps_every_label_in_view(labels: list[str]) -> None:
    frame = _site_frame(labels, patient="a patient with a long identifier")
    frame.loc[0, "ex_mm"] = -1234.5  # wide tick labels
    frame["error_norm_sd_serial_mm"] = 1.0
    assert _layout_problems(figs.site_errors_figure(frame)) == []


def test_session_figures_keep_every_label_in_view() -> None:
    s = make_session(n=1000)
    fig6 = figs.probe_axes_figure(
        s.wrist_mm, s.axis, s.probe_length_mm, s.truth["fulcrum"].values.mean(axis=0),
        true_fulcrum_mm=s.truth["fulcrum"].values, title="Probe axes and fulcrum A: a patient",
    )  # fmt: skip
    assert _layout_problems(fig6) == []
    t = np.linspace(0.0, 1200.0, 600)
    a = np.c_[np.sin(t) * 1000.0, -2000.0 + t, 3 * t]  # tick labels of five characters
    fig = figs.fulcrum_trajectory_figure(
        t, a, np.full_like(a, 5.0), fixed_fulcrum_mm=a.mean(axis=0), true_t_s=t,
        true_fulcrum_mm=a, event_t_s=[100.0, 200.0], band_label="±2 sd (serially correlated)",
        title="Moving fulcrum: a patient",
    )  # fmt: skip
    assert _layout_problems(fig) == []


@pytest.mark.slow
def test_drawing_a_session_leaves_the_garbage_collector_as_it_was(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import gc

    from fulcrum_analysis.report.cohort_figures import render_patient_figures
    from fulcrum_analysis.report.patient import PatientOptions, result_from_session

    opts = PatientOptions(window_s=20.0, max_lines=30, max_trajectory_points=100)
    r = result_from_session(make_session("p", n=900, seed=2), opts, file_name="p.mcap")
    seen = []
    real = figs.probe_axes_figure
    monkeypatch.setattr(
        figs, "probe_axes_figure", lambda *a, **k: seen.append(gc.isenabled()) or real(*a, **k)
    )
    assert gc.isenabled()
    render_patient_figures(r)
    assert seen == [False] and gc.isenabled()  # off while drawing, then on again
    gc.disable()
    try:
        render_patient_figures(r)
        assert not gc.isenabled()  # a caller's choice is kept
    finally:
        gc.enable()

    def broken(*args: object, **kwargs: object) -> None:
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(figs, "probe_axes_figure", broken)
    with pytest.raises(RuntimeError, match="drawing failed"):
        render_patient_figures(r)
    assert gc.isenabled()


@pytest.mark.parametrize(
    "patients",
    [
        [f"patient-{k:02d}" for k in range(1, 10)],
        ["P1", "P2"],
        [f"a centre's long patient identifier {k}" for k in range(25)],
    ],
)
def test_cohort_figures_keep_every_label_in_view(patients: list[str]) -> None:
    sites = pd.concat(
        [_site_frame(list(SYSTEMATIC_SITES), k, p) for k, p in enumerate(patients)],
        ignore_index=True,
    )
    assert _layout_problems(figs.cohort_boxplot_figure(sites, mean_ci_mm=(4.0, 9.0))) == []
    rows = ["all", "sites", "holds", "leave-one-out", "moving"]
    intervals = pd.DataFrame(
        {
            "definition": rows,
            "group": "all",
            "mean_error_mm": [6.7, 6.5, np.nan, 7.5, 3.1],
            "ci95_low_mm": [4.9, 4.8, np.nan, 5.0, 2.0],
            "ci95_high_mm": [9.3, 9.0, np.nan, 10.1, 4.4],
        }
    )
    assert _layout_problems(figs.sensitivity_figure(intervals)) == []


@pytest.mark.parametrize("tallest", [0, 14, None])
def test_site_errors_figure_legends_hide_no_bar(tallest: int | None) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection, PolyCollection

    frame = _site_frame([*SYSTEMATIC_SITES, "T1", "T2", "T3"], seed=3)
    if tallest is None:  # every site about as bad: no corner of the panels is free
        frame[["ex_mm", "ey_mm", "ez_mm"]] = [20.0, -15.0, 18.0]
        frame["error_norm_mm"] = 30.0 + np.arange(len(frame)) % 3
    else:
        frame.loc[tallest, ["ex_mm", "ey_mm", "ez_mm", "error_norm_mm"]] = [30.0, -25.0, 28.0, 48.0]
    frame["error_norm_sd_serial_mm"] = np.linspace(1.0, 9.0, len(frame))
    fig = figs.site_errors_figure(frame)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    for ax in fig.axes:
        legend = ax.get_legend().get_window_extent(renderer)
        drawn = [c for c in ax.collections if isinstance(c, (PolyCollection, LineCollection))]
        assert drawn, "the panel has bars"
        for artist in drawn:
            for path in artist.get_paths():
                box = path.get_extents(ax.transData)
                assert not legend.overlaps(box), (artist.get_gid(), box)


def test_sensitivity_figure_legend_hides_no_interval() -> None:
    """The legend of "Cohort mean under each definition" sits out of the data: its box meets no
    interval and no mean (inside the axes it covered the top of the first one; issue 25 §5)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    intervals = pd.DataFrame(
        {
            "definition": ["all", "survey", "holds", "sites", "cross"],
            "group": "all",
            "mean_error_mm": [6.7, 9.5, 6.0, 7.5, 3.1],
            "ci95_low_mm": [4.9, 7.8, 4.0, 5.0, 2.0],
            "ci95_high_mm": [9.3, 11.9, 8.0, 10.1, 4.4],
        }
    )
    fig = figs.sensitivity_figure(intervals)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    (ax,) = fig.axes
    legends = [lg for lg in (ax.get_legend(), *fig.legends) if lg is not None]
    assert len(legends) == 1
    legend = legends[0].get_window_extent(renderer)
    assert not legend.overlaps(ax.get_window_extent(renderer))  # out of the data altogether
    boxes = [
        (c.get_gid(), path.get_extents(ax.transData))
        for c in ax.collections
        for path in c.get_paths()
        if c.get_gid() == "ci95"
    ]  # each interval's bar
    from matplotlib.transforms import Bbox

    (means,) = [c for c in ax.collections if c.get_gid() == "means"]
    boxes += [
        ("means", Bbox.from_extents(x - 5, y - 5, x + 5, y + 5))
        for x, y in ax.transData.transform(means.get_offsets())
    ]
    assert len(boxes) >= 5
    for gid, box in boxes:
        assert np.isfinite(box.bounds).all() and not legend.overlaps(box), (gid, box)
