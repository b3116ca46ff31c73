"""Sphinx configuration of the documentation (``python -m sphinx -W docs docs/_build/html``)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # document this tree, not another installed copy
sys.path.insert(0, str(Path(__file__).parent))  # _gallery_scraper

from fulcrum_analysis import __version__  # noqa: E402

project = "fulcrum-analysis"
author = "fulcrum-analysis developers"
copyright = "fulcrum-analysis developers, MIT licence"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = [
    "README.md",
    "_build",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "**.codeobj.json",
]

# the reproduction page is reports/README.md with its figures and tables, copied at build time so
# that its relative links resolve (python -m fulcrum_analysis.report.reproduce writes reports/)
_repro = Path(__file__).parent / "reproduction"
shutil.rmtree(_repro, ignore_errors=True)
shutil.copytree(ROOT / "reports", _repro, ignore=shutil.ignore_patterns("*.svg", "summary.json"))
(_repro / "index.md").write_text((_repro / "README.md").read_text())
(_repro / "README.md").unlink()

# the README and reports/README.md link to files of the repository (data_schema/, CITATION.cff),
# which are not pages of this site
suppress_warnings = ["myst.xref_missing", "myst.header"]
myst_heading_anchors = 3
# docstrings write the tip error's norm as |eps|, which reStructuredText reads as a substitution
rst_prolog = ".. |eps| replace:: \\|eps\\|\n"
myst_enable_extensions = ["dollarmath"]

templates_path = ["_templates"]
autosummary_generate = True
# stubs of modules no longer listed would be orphan pages
shutil.rmtree(Path(__file__).parent / "api" / "generated", ignore_errors=True)
autodoc_default_options = {"members": True, "inherited-members": False}
autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types, shapes and units
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False


sphinx_gallery_conf = {
    "image_scrapers": ("_gallery_scraper",),  # docs/_gallery_scraper.py
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"__init__\.py",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
}

html_theme = "pydata_sphinx_theme"
html_title = f"fulcrum-analysis {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_static_path: list[str] = []
