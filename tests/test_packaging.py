"""The release: the wheel and sdist that ``python -m build`` makes, checked and installed.

One slow test builds both from this tree, checks them with ``twine check`` and
``check-wheel-contents``, lists what they hold, installs the wheel into a fresh virtual environment
(numpy and the rest seen from the running environment's site packages, the package itself from the
wheel) and runs ``fulcrum-analysis demo`` on a one-patient cohort from there (issue 15).
"""

from __future__ import annotations

import json
import shutil
import site
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from fulcrum_analysis._resources import DATA_FILES
from tests import _background

ROOT = Path(__file__).resolve().parents[1]


def _run(*cmd: str | Path, cwd: Path | None = None) -> str:
    done = subprocess.run(
        [str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, f"{cmd} failed:\n{done.stdout}\n{done.stderr}"
    return done.stdout


def _build(folder: Path) -> _background.Command:
    """``python -m build`` of a copy of the tracked files (so that a build never sees, or leaves,
    anything untracked) in ``folder / "src"``, into ``folder / "dist"``."""
    src = folder / "src"
    files = _run("git", "ls-files", "-z", cwd=ROOT).split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    args = [sys.executable, "-m", "build", "--outdir", str(folder / "dist"), str(src)]
    return _background.Command(args, cwd=folder, timeout=300)


@pytest.mark.slow
@_background.command(_build)
def test_wheel_and_sdist_build_check_and_run_demo_from_a_fresh_venv(
    request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    built, folder = _background.result(request.node.nodeid, _build, tmp_path)
    assert built.returncode == 0, f"{built.args} failed:\n{built.stdout}\n{built.stderr}"
    dist = folder / "dist"
    (wheel,) = dist.glob("*.whl")
    (sdist,) = dist.glob("*.tar.gz")

    assert "PASSED" in _run(sys.executable, "-m", "twine", "check", "--strict", wheel, sdist)
    assert "OK" in _run(sys.executable, "-m", "check_wheel_contents", wheel)

    # the wheel: the package's modules, py.typed, the robot and the JSON schemas; no tests, no
    # reports
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    info = {n for n in names if ".dist-info/" in n}
    package = names - info
    expected_py = {
        p.relative_to(ROOT).as_posix() for p in (ROOT / "fulcrum_analysis").rglob("*.py")
    }
    assert package == expected_py | {
        "fulcrum_analysis/py.typed",
        "fulcrum_analysis/_data/free-wrist.urdf",
        "fulcrum_analysis/_data/analyze-output.schema.json",
        "fulcrum_analysis/_data/session-metadata.schema.json",
        "fulcrum_analysis/_data/result-record.schema.json",
        "fulcrum_analysis/_data/foxglove-layout.json",
    }
    licences = {n.split(".dist-info/licenses/", 1)[1] for n in info if "/licenses/" in n}
    assert licences == {
        "LICENSE",
        "tests/data/citation-file-format/LICENSE-CC-BY-4.0",
        "tests/data/mcap-conformance/LICENSE-mcap",
        "tests/data/pivot/LICENSE-LSQRRecipes",
        "tests/data/pivot/LICENSE-scikit-surgerycore",
        "tests/data/robots/LICENSE-example-robot-data",
        "tests/data/robots/LICENSE-franka-description",
    }

    # the sdist: the licences of the vendored fixtures next to them, the citation, the changelog
    with tarfile.open(sdist) as t:
        top = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    for name in (
        "LICENSE",
        "CITATION.cff",
        "CHANGELOG.md",
        "tests/data/citation-file-format/LICENSE-CC-BY-4.0",
        "tests/data/mcap-conformance/LICENSE-mcap",
        "tests/data/pivot/LICENSE-LSQRRecipes",
        "tests/data/pivot/LICENSE-scikit-surgerycore",
        "tests/data/robots/LICENSE-example-robot-data",
        "tests/data/robots/LICENSE-franka-description",
        "data_schema/robots/free-wrist.urdf",
    ):
        assert name in top, name
    assert not any(n.startswith("reports/") for n in top)

    # installed in a fresh venv, the package is the wheel's and its demo runs
    # the dependencies are those of the environment running the suite, a virtual environment or
    # not: its site directories listed in a .pth of the new venv (``--system-site-packages`` would
    # give the base interpreter's instead, without typer when the suite runs in a venv). Plain
    # paths: their own .pth files (an editable install of this package) are not run
    venv = tmp_path / "venv"
    _run(sys.executable, "-m", "venv", venv)
    py = venv / "bin" / "python"
    (venv_site,) = _run(py, "-c", "import site; print(*site.getsitepackages())").split()
    user = [site.getusersitepackages()] if site.ENABLE_USER_SITE else []
    running = [p for p in [*site.getsitepackages(), *user] if Path(p).is_dir()]
    (Path(venv_site) / "running-environment.pth").write_text("".join(f"{p}\n" for p in running))
    _run(py, "-m", "pip", "install", "--no-deps", "--no-index", "--quiet", wheel)
    where = _run(py, "-I", "-c", "import fulcrum_analysis; print(fulcrum_analysis.__file__)")
    assert Path(where.strip()).resolve().is_relative_to(venv.resolve()), where
    # the packaged files are read from the installed package, equal to the source tree's
    for name, source in DATA_FILES.items():
        got = _run(py, "-I", "-c", f"from fulcrum_analysis._resources import data_file; "
                   f"print(data_file({name!r}))", cwd=tmp_path).strip()  # fmt: skip
        assert Path(got).resolve().is_relative_to(venv.resolve()), got
        assert Path(got).read_bytes() == (ROOT / source).read_bytes(), name
    title = _run(py, "-I", "-c", "from fulcrum_analysis._resources import json_schema; "
                 "print(json_schema('analyze-output')['title'])", cwd=tmp_path)  # fmt: skip
    assert title.strip() == json.loads((ROOT / DATA_FILES["analyze-output.schema.json"])
                                       .read_text())["title"]  # fmt: skip
    out = tmp_path / "demo"
    run = subprocess.run(
        [venv / "bin" / "fulcrum-analysis", "demo", "-o", out, "--patients", "1", "--no-control"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={"PATH": f"{venv / 'bin'}:/usr/bin:/bin", "HOME": str(tmp_path)},
    )
    assert run.returncode == 0, run.stderr
    assert "1 session(s) analysed, 0 failed" in run.stdout
    assert (out / "index.html").is_file() and (out / "summary.json").is_file()
