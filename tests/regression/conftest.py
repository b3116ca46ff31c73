"""Fixtures of the regression tests: the seeded default cohort, simulated once per session."""

from tests.regression.cohort_fixture import default_cohort_dir  # noqa: F401
