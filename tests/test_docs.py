"""The documentation site builds with warnings as errors, its gallery pages hold their figures, and
CITATION.cff is valid Citation File Format (checked against that format's JSON Schema, vendored in
tests/data/citation-file-format with its licence).

The site is built into a temporary folder from a copy of the tracked docs sources, so a test run
never writes into the work tree (``docs/_build``, ``auto_examples`` ... stay a user's).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import yaml

from tests import _background

pytest.importorskip("sphinx", reason="the docs extra is part of the test extra")


def _tracked(repo: Path, dest: Path) -> Path:
    """A copy of the repository's tracked files (the docs include README, reports/ and the code)."""
    names = subprocess.run(
        ["git", "ls-files", "-z"], cwd=repo, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, names):
        src = repo / name.decode()
        if src.is_file():
            (dest / name.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name.decode())
    return dest


REPO = Path(__file__).resolve().parents[1]


def _docs_build(folder: Path) -> _background.Command:
    """Sphinx with warnings as errors, on a copy of the tracked tree in ``folder`` (its output in
    ``folder / "html"``)."""
    if not (REPO / ".git").exists():
        pytest.skip("not a git checkout: the tracked files cannot be listed")
    tree = _tracked(REPO, folder / "repo")
    args = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "docs"]
    return _background.Command(
        [*args, str(folder / "html")],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"},
    )


@pytest.mark.slow
@_background.command(_docs_build)
def test_the_docs_build_with_warnings_as_errors_and_the_gallery_has_its_figures(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    res, folder = _background.result(request.node.nodeid, _docs_build, tmp_path)
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    out = folder / "html"
    pages = sorted((out / "auto_examples").glob("plot_*.html"))
    assert len(pages) >= 6, [p.name for p in pages]
    assert [p.name for p in pages if "<img" not in p.read_text()] == []
    assert (out / "api" / "index.html").is_file()
    assert (out / "design" / "layers.html").is_file()


class _CffLoader(yaml.SafeLoader):
    """YAML as the Citation File Format reads it: a date stays the string the schema checks."""


_CffLoader.yaml_implicit_resolvers = {
    key: [(tag, rx) for tag, rx in resolvers if tag != "tag:yaml.org,2002:timestamp"]
    for key, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


def _cff_errors(doc: object, fixtures_dir: Path) -> list[str]:
    """What the Citation File Format 1.2.0's own JSON Schema (vendored) finds wrong in ``doc``."""
    schema = json.loads((fixtures_dir / "citation-file-format" / "schema-1.2.0.json").read_text())
    validator = jsonschema.Draft7Validator(
        schema, format_checker=jsonschema.Draft7Validator.FORMAT_CHECKER
    )
    return sorted(e.message for e in validator.iter_errors(doc))


def _citation(repo_dir: Path) -> dict:
    return yaml.load((repo_dir / "CITATION.cff").read_text(encoding="utf-8"), Loader=_CffLoader)


def test_citation_cff_is_valid(repo_dir: Path, fixtures_dir: Path) -> None:
    doc = _citation(repo_dir)
    assert doc["cff-version"] == "1.2.0"  # the version of the vendored schema
    assert _cff_errors(doc, fixtures_dir) == []


def test_the_citation_check_finds_a_broken_file(repo_dir: Path, fixtures_dir: Path) -> None:
    doc = _citation(repo_dir)
    del doc["authors"]
    doc["date-released"] = "22 March 2018"
    errors = _cff_errors(doc, fixtures_dir)
    assert "'authors' is a required property" in errors
    assert any(e.startswith("'22 March 2018' does not match") for e in errors), errors
