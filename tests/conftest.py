"""Shared test fixtures: repository paths, the vendored fixtures in tests/data, Agg backend, the
default control study (tests/_control_study.py)."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import pytest

from tests import _background
from tests._control_study import control_study_seed0  # noqa: F401  (the fixture, for every module)

matplotlib.use("Agg")  # figures are built, never shown

REPO = Path(__file__).resolve().parents[1]
# real files from other projects, copied with their licences (tests/data/README.md), so that a
# clone of the repository alone passes its tests
FIXTURES = REPO / "tests" / "data"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    if not FIXTURES.is_dir():
        pytest.fail(f"vendored fixtures not found at {FIXTURES}")
    return FIXTURES


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests of the long commands last, in their order: their commands run meanwhile."""
    items[:] = [i for i in items if _background.bound(i) is None] + [
        i for i in items if _background.bound(i) is not None
    ]


def pytest_collection_finish(session: pytest.Session) -> None:
    """Queue the long commands of the selected tests now (tests/_background.py)."""
    if session.config.option.collectonly:
        return
    for item in session.items:
        make = _background.bound(item)
        if make is not None:
            try:
                base = session.config._tmp_path_factory.getbasetemp()  # type: ignore[attr-defined]
                _background.start(item.nodeid, make, base)
            except (Exception, pytest.skip.Exception):
                pass  # the test runs its command itself, and reports what goes wrong


def pytest_sessionfinish(session: pytest.Session) -> None:
    _background.stop_all()
