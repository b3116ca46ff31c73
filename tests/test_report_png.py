"""The report's PNG encoder: every pixel as drawn, the resolution, the same bytes each time."""

from __future__ import annotations

import io

import numpy as np
import pytest
from matplotlib.figure import Figure
from PIL import Image

from fulcrum_analysis.report import figures as figs
from fulcrum_analysis.report._png import encode_png
from tests._report_sessions import make_session

#: PNG stores the resolution in whole pixels per metre: a step of 0.0254 dots per inch.
DPI_STEP = 0.0254


def _decoded(data: bytes) -> tuple[np.ndarray, tuple[float, float]]:
    image = Image.open(io.BytesIO(data))
    assert image.mode == "RGBA" and image.format == "PNG"
    return np.asarray(image), image.info["dpi"]


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (63, 5), (64, 3), (65, 9), (200, 301)])
def test_every_pixel_decodes_as_it_was(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    rgba = rng.integers(0, 256, (*shape, 4), dtype=np.uint8)
    rgba[: shape[0] // 2] = rgba[0]  # flat areas too, as in a figure
    pixels, dpi = _decoded(encode_png(rgba, 150))
    np.testing.assert_array_equal(pixels, rgba)
    assert dpi == pytest.approx((150.0, 150.0), abs=DPI_STEP / 2)


def test_refuses_what_is_not_an_rgba_image() -> None:
    with pytest.raises(ValueError, match=r"expected a \(height, width, 4\) uint8 image"):
        encode_png(np.zeros((4, 4, 3), dtype=np.uint8), 150)
    with pytest.raises(ValueError, match="float64"):
        encode_png(np.zeros((4, 4, 4)), 150)


def _figures() -> list[Figure]:
    s = make_session(n=600)
    fig6 = figs.probe_axes_figure(s.wrist_mm, s.axis, s.probe_length_mm, [0.0, 170.0, 0.0],
                                  true_fulcrum_mm=s.truth["fulcrum"].values)  # fmt: skip
    t = np.linspace(0.0, 100.0, 50)
    a = np.c_[t, 2 * t, np.sin(t)]
    trajectory = figs.fulcrum_trajectory_figure(t, a, np.ones_like(a), event_t_s=[10.0])
    return [fig6, trajectory]


def test_save_png_draws_what_savefig_draws() -> None:
    for fig in _figures():
        ours = io.BytesIO()
        figs.save_png(fig, ours)
        theirs = io.BytesIO()
        fig.savefig(theirs, format="png", dpi=figs.PNG_DPI)
        pixels, dpi = _decoded(ours.getvalue())
        np.testing.assert_array_equal(pixels, _decoded(theirs.getvalue())[0])
        assert pixels.shape[:2] == (
            round(fig.get_figheight() * figs.PNG_DPI),
            round(fig.get_figwidth() * figs.PNG_DPI),
        )
        assert dpi == pytest.approx((figs.PNG_DPI, figs.PNG_DPI), abs=DPI_STEP / 2)
        assert fig.dpi == 100.0  # the figure's own resolution is left as it was
        again = io.BytesIO()
        figs.save_png(fig, again)
        assert again.getvalue() == ours.getvalue()  # the same figure, the same bytes
