"""The linters configured in pyproject.toml pass on the whole tree (what a reviewer would run)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests import _background

REPO = Path(__file__).resolve().parents[1]
TREES = ["fulcrum_analysis", "tests", "benchmarks", "examples", "notebooks", "docs"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=REPO, capture_output=True, text=True, check=False)


def test_ruff_lint_and_format() -> None:
    lint = _run(sys.executable, "-m", "ruff", "check", *TREES)
    assert lint.returncode == 0, lint.stdout + lint.stderr
    fmt = _run(sys.executable, "-m", "ruff", "format", "--check", *TREES, "README.md")
    assert fmt.returncode == 0, fmt.stdout + fmt.stderr


def _mypy(folder: Path) -> _background.Command:
    return _background.Command([sys.executable, "-m", "mypy", "fulcrum_analysis"], cwd=REPO)


@pytest.mark.slow
@_background.command(_mypy)
def test_mypy_on_the_package(request: pytest.FixtureRequest, tmp_path: Path) -> None:
    result, _ = _background.result(request.node.nodeid, _mypy, tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr


def _lint_imports(cwd: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).parent / "lint-imports"
    return subprocess.run(
        [str(exe), "--config", str(cwd / "pyproject.toml"), "--no-cache"],
        cwd=cwd, capture_output=True, text=True, check=False,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(cwd)},
    )  # fmt: skip


def test_the_layers_of_docs_design_hold() -> None:
    result = _lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Contracts: 2 kept, 0 broken." in result.stdout


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        # upwards: core below the records (report.tables would also bring pandas into core)
        ("core/__init__.py", "import fulcrum_analysis.session",
         "fulcrum_analysis.core -> fulcrum_analysis.session"),
        # sideways between independent siblings: io and analysis
        ("io/__init__.py", "import fulcrum_analysis.analysis",
         "fulcrum_analysis.io -> fulcrum_analysis.analysis"),
        # the maths import neither pandas nor matplotlib
        ("core/fulcrum.py", "import pandas", "fulcrum_analysis.core.fulcrum -> pandas"),
    ],
)  # fmt: skip
def test_the_contracts_catch_an_import_they_forbid(
    tmp_path: Path, module: str, line: str, broken: str
) -> None:
    shutil.copytree(REPO / "fulcrum_analysis", tmp_path / "fulcrum_analysis")
    shutil.copyfile(REPO / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / "fulcrum_analysis" / module
    target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    result = _lint_imports(tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Contracts: 1 kept, 1 broken." in result.stdout
    assert broken in result.stdout


def _private_imports_across_packages(root: Path = REPO) -> list[str]:
    """``from a.b import _c`` or ``from a._b import c`` in a module outside the package ``a``."""
    import ast

    found = []
    for f in sorted((root / "fulcrum_analysis").rglob("*.py")):
        module = ".".join(f.relative_to(root).with_suffix("").parts)
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if not (isinstance(node, ast.ImportFrom) and (node.module or "").startswith("fulcrum")):
                continue
            for alias in node.names:
                parts = f"{node.module}.{alias.name}".split(".")
                for i, part in enumerate(parts[1:], start=1):
                    owner = ".".join(parts[:i])  # the package that holds the private name
                    if part.startswith("_") and not part.startswith("__"):
                        if owner != "fulcrum_analysis" and not f"{module}.".startswith(f"{owner}."):
                            found.append(f"{module}:{node.lineno} imports {'.'.join(parts)}")
                        break
    return found


def test_no_module_imports_another_packages_private_module() -> None:
    # the base modules at the top (_atomic, _pool, _text) are shared by every layer by design
    assert _private_imports_across_packages() == []


def test_the_private_import_check_catches_one(tmp_path: Path) -> None:
    shutil.copytree(REPO / "fulcrum_analysis", tmp_path / "fulcrum_analysis")
    sim = tmp_path / "fulcrum_analysis" / "sim" / "__init__.py"
    sim.write_text(sim.read_text() + "\nfrom fulcrum_analysis.io import _format  # noqa\n")
    lineno = sim.read_text().count("\n")
    assert _private_imports_across_packages(tmp_path) == [
        f"fulcrum_analysis.sim.__init__:{lineno} imports fulcrum_analysis.io._format"
    ]


#: The most lines a module of the package may have (issue 24): a bigger one is two rooms.
MAX_MODULE_LINES = 1000


def _long_modules(root: Path = REPO) -> list[str]:
    return sorted(
        f"{p.relative_to(root).as_posix()}: {n} lines"
        for p in (root / "fulcrum_analysis").rglob("*.py")
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_MODULE_LINES
    )


def test_no_module_of_the_package_is_over_a_thousand_lines(tmp_path: Path) -> None:
    assert _long_modules() == []
    big = tmp_path / "fulcrum_analysis" / "big.py"  # the check sees one
    big.parent.mkdir()
    big.write_text("x = 1\n" * (MAX_MODULE_LINES + 1))
    assert _long_modules(tmp_path) == [f"fulcrum_analysis/big.py: {MAX_MODULE_LINES + 1} lines"]
