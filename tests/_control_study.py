"""The default control study (seed 0, every estimator), computed once per test run.

``tests/conftest.py`` registers :func:`control_study_seed0` for every module; a module that needs
only some estimators takes their runs with :func:`control_study_of` instead of simulating again
(the study takes about a minute on 2 cores, and three modules use it).
"""

from __future__ import annotations

import dataclasses
import fcntl
import os
import pickle
from collections.abc import Sequence

import pytest

from fulcrum_analysis.sim.control import ControlStudy, run_control_study


@pytest.fixture(scope="session")
def control_study_seed0(tmp_path_factory: pytest.TempPathFactory) -> ControlStudy:
    """``run_control_study(seed=0)``, shared by every module: treat it as read-only.

    The workers of ``pytest -n`` share it too: the first computes it and leaves it pickled in the
    run's base folder (under a lock), the others load that.
    """
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return run_control_study(seed=0)
    base = tmp_path_factory.getbasetemp().parent  # the run's, above each worker's own
    saved = base / "control-study-seed0.pickle"
    with open(base / ".control-study-seed0.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if saved.is_file():
            study: ControlStudy = pickle.loads(saved.read_bytes())
            return study
        study = run_control_study(seed=0)
        tmp = saved.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(pickle.dumps(study))
        os.replace(tmp, saved)
        return study


def control_study_of(study: ControlStudy, estimators: Sequence[str]) -> ControlStudy:
    """``study`` with only the runs of ``estimators``, in that order.

    That is what ``run_control_study(study.seed, estimators)`` gives: the runs go in lockstep
    without sharing anything, so a run alone is the run among others (tests/test_control.py checks
    it bit for bit).
    """
    return dataclasses.replace(study, runs=tuple(study.run(name) for name in estimators))
