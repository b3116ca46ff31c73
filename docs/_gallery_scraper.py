"""A sphinx-gallery image scraper that also sees figures made without pyplot."""

from __future__ import annotations

import weakref
from typing import Any

#: The figures saved so far, held weakly: an id() would be reused by a later figure made where a
#: freed one was, and that figure skipped (a gallery page without its image, now and then).
_SEEN: weakref.WeakSet[Any] = weakref.WeakSet()


def figure_scraper(block: Any, block_vars: dict[str, Any], gallery_conf: dict[str, Any]) -> str:
    """The figures a code block made, pyplot's and the toolkit's.

    The report functions return a ``matplotlib.figure.Figure`` made without pyplot (so that a
    report never keeps figures alive in pyplot's registry), which sphinx-gallery's matplotlib
    scraper does not see; an example names the figure (``fig = ...``) and this scraper saves
    every figure in the example's globals not saved before, then pyplot's.
    """
    from matplotlib.figure import Figure
    from sphinx_gallery.scrapers import figure_rst, matplotlib_scraper

    seen = _SEEN
    names = []
    for value in list(block_vars["example_globals"].values()):
        if isinstance(value, Figure) and value not in seen and value.canvas.manager is None:
            seen.add(value)
            path = next(block_vars["image_path_iterator"])
            value.savefig(path, dpi=90)
            names.append(path)
    rst = figure_rst(names, gallery_conf["src_dir"]) if names else ""
    return rst + matplotlib_scraper(block, block_vars, gallery_conf)


def _get_sg_image_scraper() -> Any:
    """The scraper, as sphinx-gallery looks it up by module name."""
    return figure_scraper
