"""Shared test fixtures: repository paths, the vendored fixtures in tests/data, Agg backend, the
default control study (tests/_control_study.py)."""

from __future__ import annotations

import os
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


def _xdist_worker() -> bool:
    """Whether this process is a worker of ``pytest -n`` (pytest-xdist)."""
    return "PYTEST_XDIST_WORKER" in os.environ


def _shares_a_module_fixture(item: pytest.Item) -> bool:
    """Whether ``item`` uses a fixture made once per module (or class)."""
    info = getattr(item, "_fixtureinfo", None)
    defs = info.name2fixturedefs.values() if info is not None else ()
    return any(d[-1].scope in ("module", "class", "package") for d in defs if d)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The tests of the long commands last, in their order: their commands run meanwhile.

    Under ``-n`` (pytest-xdist: each worker its own share of the tests, no lane) the long work is
    handed out first (the long commands, then the other slow tests, each group in collection
    order), and the tests of a module that share a module's fixture stay together on one worker
    (``--dist loadgroup``), so that the fixture is made once.
    """
    long = [i for i in items if _background.bound(i) is not None]
    rest = [i for i in items if _background.bound(i) is None]
    if not _xdist_worker():
        items[:] = [*rest, *long]
        return
    slow = [i for i in rest if i.get_closest_marker("slow") is not None]
    fast = [i for i in rest if i.get_closest_marker("slow") is None]
    items[:] = [*long, *slow, *fast]
    for item in items:
        if _shares_a_module_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))


def pytest_collection_finish(session: pytest.Session) -> None:
    """Queue the long commands of the selected tests now (tests/_background.py); not in a worker
    of ``-n``, where every worker collects every test and each runs its own commands."""
    if session.config.option.collectonly or _xdist_worker():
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
