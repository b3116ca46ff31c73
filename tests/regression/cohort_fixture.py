"""The seeded default cohort (9 patients, seed 0), simulated once per test session.

Use it from any test module with::

    from tests.regression.cohort_fixture import default_cohort_dir  # noqa: F401  (the fixture)

The files are written once into the session's pytest base temporary directory and reused by every
fixture that asks for them (even from two conftest/test modules), so the cohort is simulated at
most once per test run.
"""

from __future__ import annotations

import concurrent.futures
import fcntl
import os
from pathlib import Path

import pytest

from fulcrum_analysis.sim.cohort import patient_file_name, simulate_cohort

DEFAULT_PATIENTS = 9
DEFAULT_SEED = 0


def default_cohort_files(base: Path) -> list[Path]:
    """Write (or reuse) the default cohort under ``base``; return its files in patient order.

    Processes that share ``base`` (the workers of ``pytest -n``) take turns on a lock file: the
    first simulates, the others reuse its files.
    """
    final = base / f"default-cohort-seed{DEFAULT_SEED}-n{DEFAULT_PATIENTS}"
    with open(base / f".{final.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not final.is_dir():
            tmp = base / f".{final.name}.{os.getpid()}.tmp"
            with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
                simulate_cohort(tmp, DEFAULT_PATIENTS, DEFAULT_SEED, executor=pool)
            os.replace(tmp, final)  # a half-written cohort is never reused
    return [final / patient_file_name(i) for i in range(DEFAULT_PATIENTS)]


@pytest.fixture(scope="session")
def default_cohort_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory holding ``patient-01.mcap`` ... ``patient-09.mcap`` of seed 0."""
    base = tmp_path_factory.getbasetemp()
    if "PYTEST_XDIST_WORKER" in os.environ:
        base = base.parent  # each worker's base is a folder of the run's: the cohort is shared
    return default_cohort_files(base)[0].parent
