"""Every notebook of notebooks/ runs top to bottom (nbclient, kernel python3) on synthetic data."""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import nbformat
import pytest

from tests import _background

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((REPO / "notebooks").glob("*.ipynb"))


def _repo_files() -> set[str]:
    out = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all", "--", "notebooks", "reports"],
        cwd=REPO, capture_output=True, text=True, check=True,
    )  # fmt: skip
    return set(out.stdout.splitlines())


def _outputs(nb: nbformat.NotebookNode) -> list[dict]:
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]


def test_there_are_the_two_notebooks() -> None:
    assert [p.name for p in NOTEBOOKS] == [
        "01-explore-one-session.ipynb",
        "02-cohort-analysis.ipynb",
    ]
    for path in NOTEBOOKS:  # committed without outputs, so diffs show code only
        nb = nbformat.read(path, as_version=4)
        assert _outputs(nb) == [], f"{path.name} has outputs committed: clear them"


#: Runs notebook argv[1] top to bottom (nbclient, kernel python3) in directory argv[2], the
#: kernel's temporary directories under argv[3], and writes the notebook with its outputs to
#: argv[4]; a failing cell raises CellExecutionError (the exit status, the traceback on stderr).
_EXECUTE = """
import os, sys
import nbformat
from nbclient import NotebookClient
src, cwd, tmp, out = sys.argv[1:5]
nb = nbformat.read(src, as_version=4)
resources = {"metadata": {"path": cwd}}
client = NotebookClient(nb, kernel_name="python3", timeout=300, resources=resources)
client.execute(env={**os.environ, "TMPDIR": tmp})
nbformat.write(nb, out)
"""


def _execute(folder: Path, path: Path) -> _background.Command:
    """The notebook ``path`` run in a child Python, in ``folder``; the repository's status before,
    in ``folder / "before.json"``."""
    (folder / "before.json").write_text(json.dumps(sorted(_repo_files())))
    cwd, tmp = folder / "cwd", folder / "tmp"
    cwd.mkdir()
    tmp.mkdir()
    # the kernel's TMPDIR by a short name: the forkserver's Unix socket is made in it, and its
    # path is limited to about 100 bytes, which a test's folder under pytest's can exceed
    short = _short_name(folder)
    short.symlink_to(tmp, target_is_directory=True)
    args = [sys.executable, "-c", _EXECUTE, *map(str, (path, cwd, short, folder / "run.ipynb"))]
    return _background.Command(args, cwd=folder, timeout=900)


def _short_name(folder: Path) -> Path:
    """A short path in the system's temporary folder for ``folder / "tmp"`` (a symbolic link)."""
    digest = hashlib.sha256(str(folder).encode()).hexdigest()[:12]
    return Path(tempfile.gettempdir()) / f"fa-nb-{digest}"


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
@_background.command(_execute, params=("path",))
def test_notebook_runs_top_to_bottom(
    path: Path, tmp_path: Path, request: pytest.FixtureRequest
) -> None:
    done, folder = _background.result(
        request.node.nodeid, functools.partial(_execute, path=path), tmp_path
    )
    _short_name(folder).unlink(missing_ok=True)
    assert done.returncode == 0, done.stderr[-6000:]  # CellExecutionError: the failing cell
    before = set(json.loads((folder / "before.json").read_text()))
    cwd, tmp = folder / "cwd", folder / "tmp"
    nb = nbformat.read(folder / "run.ipynb", as_version=4)
    outputs = _outputs(nb)
    assert not [o for o in outputs if o.get("output_type") == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    if path.stem.startswith("01"):
        assert len(images) == 3  # Fig. 6, Fig. 7, the moving fulcrum
        assert "15 biopsy cores" in text and "mean |eps| at the sites:" in text
    else:
        assert len(images) == 1  # Fig. 8
        assert "3 patients analysed, 0 failed" in text
    assert _repo_files() == before  # the notebook wrote nothing into the repository
    assert list(cwd.iterdir()) == []  # nor into its working directory
    # its data went to the temporary directory (beside multiprocessing's own "pymp-*" folder of
    # the forkserver, which lives as long as the kernel)
    made = [p.name for p in tmp.iterdir() if not p.name.startswith("pymp-")]
    assert [name.split("-")[1] for name in made] == [
        "notebook" if path.stem.startswith("01") else "cohort"
    ]
