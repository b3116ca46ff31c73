"""The default control study (seed 0, every estimator), computed once per test run.

``tests/conftest.py`` registers :func:`control_study_seed0` for every module; a module that needs
only some estimators takes their runs with :func:`control_study_of` instead of simulating again
(the study takes about a minute on 2 cores, and three modules use it).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import pytest

from fulcrum_analysis.sim.control import ControlStudy, run_control_study


@pytest.fixture(scope="session")
def control_study_seed0() -> ControlStudy:
    """``run_control_study(seed=0)``, shared by every module: treat it as read-only."""
    return run_control_study(seed=0)


def control_study_of(study: ControlStudy, estimators: Sequence[str]) -> ControlStudy:
    """``study`` with only the runs of ``estimators``, in that order.

    That is what ``run_control_study(study.seed, estimators)`` gives: the runs go in lockstep
    without sharing anything, so a run alone is the run among others (tests/test_control.py checks
    it bit for bit).
    """
    return dataclasses.replace(study, runs=tuple(study.run(name) for name in estimators))
