"""The seeded default cohort (9 patients, seed 0), simulated once per test session.

Use it from any test module with::

    from tests.regression.cohort_fixture import default_cohort_dir  # noqa: F401  (the fixture)

The files are written once into the session's pytest base temporary directory and reused by every
fixture that asks for them (even from two conftest/test modules), so the cohort is simulated at
most once per test run.
"""

from __future__ import annotations

import concurrent.futures
import os
from pathlib import Path

import pytest

from fulcrum_analysis.sim.cohort import patient_file_name, simulate_cohort

DEFAULT_PATIENTS = 9
DEFAULT_SEED = 0


def default_cohort_files(base: Path) -> list[Path]:
    """Write (or reuse) the default cohort under ``base``; return its files in patient order."""
    final = base / f"default-cohort-seed{DEFAULT_SEED}-n{DEFAULT_PATIENTS}"
    if not final.is_dir():
        tmp = base / f".{final.name}.{os.getpid()}.tmp"
        with concurrent.futures.ProcessPoolExecutor(max_workers=2) as pool:
            simulate_cohort(tmp, DEFAULT_PATIENTS, DEFAULT_SEED, executor=pool)
        os.replace(tmp, final)  # a half-written cohort is never reused
    return [final / patient_file_name(i) for i in range(DEFAULT_PATIENTS)]


@pytest.fixture(scope="session")
def default_cohort_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Directory holding ``patient-01.mcap`` ... ``patient-09.mcap`` of seed 0."""
    files = default_cohort_files(tmp_path_factory.getbasetemp())
    return files[0].parent
