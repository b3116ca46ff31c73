"""The documentation site builds with warnings as errors, its gallery pages hold their figures, and
CITATION.cff is valid Citation File Format.

The site is built into a temporary folder from a copy of the tracked docs sources, so a test run
never writes into the work tree (``docs/_build``, ``auto_examples`` ... stay a user's).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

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


@pytest.mark.slow
def test_the_docs_build_with_warnings_as_errors_and_the_gallery_has_its_figures(
    repo_dir: Path, tmp_path: Path
) -> None:
    if not (repo_dir / ".git").exists():
        pytest.skip("not a git checkout: the tracked files cannot be listed")
    tree = _tracked(repo_dir, tmp_path / "repo")
    out = tmp_path / "html"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "sphinx",
            "-W",
            "--keep-going",
            "-q",
            "-b",
            "html",
            "docs",
            str(out),
        ],
        cwd=tree,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"},
    )
    assert res.returncode == 0, res.stdout[-4000:] + res.stderr[-4000:]
    pages = sorted((out / "auto_examples").glob("plot_*.html"))
    assert len(pages) >= 6, [p.name for p in pages]
    assert [p.name for p in pages if "<img" not in p.read_text()] == []
    assert (out / "api" / "index.html").is_file()


@pytest.mark.slow
def test_citation_cff_is_valid(repo_dir: Path, tmp_path: Path) -> None:
    # cffconvert pins jsonschema<4, which the test extra's jsonschema>=4.20 cannot share: it gets
    # a virtual environment of its own
    env_dir = tmp_path / "cff"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    install = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "cffconvert>=2.0"], capture_output=True, text=True
    )
    assert install.returncode == 0, install.stderr[-2000:]
    res = subprocess.run(
        [str(env_dir / "bin" / "cffconvert"), "--validate", "-i", str(repo_dir / "CITATION.cff")],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    assert "valid" in (res.stdout + res.stderr).lower()
