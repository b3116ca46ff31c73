"""Shared test fixtures: paths to the repository and to ../shared/fixtures, Agg backend."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")  # figures are built, never shown

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FULCRUM_SHARED", REPO.parent / "shared"))
FIXTURES = SHARED / "fixtures"


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    if not FIXTURES.is_dir():
        pytest.fail(f"shared fixtures not found at {FIXTURES} (set FULCRUM_SHARED)")
    return FIXTURES


@pytest.fixture(scope="session")
def repo_dir() -> Path:
    return REPO
