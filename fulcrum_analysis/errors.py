"""The exceptions of fulcrum-analysis.

This module is below every layer (it imports nothing of the package) so that the maths in
:mod:`fulcrum_analysis.core` and the loaders share one hierarchy. Every error subclasses
:class:`FulcrumAnalysisError` and the builtin it refines, so ``except ValueError`` still works for
callers that do not know this package.

A message says what was expected, what was found, and what to do; when the problem is in a file,
``path`` names it and ``str(err)`` reads ``"<path>: <message>"``, which is what the CLI prints after
``error:``.
"""

from __future__ import annotations

import os

__all__ = [
    "CorruptFileError",
    "FulcrumAnalysisError",
    "IllConditionedError",
    "InvalidInputError",
    "MissingFileError",
    "RobotModelError",
    "SessionFormatError",
    "SimulationError",
    "UnknownSiteError",
]


class FulcrumAnalysisError(Exception):
    """Base class of every error this package raises on purpose.

    Parameters
    ----------
    message
        What is wrong, in one line.
    path
        The file the problem is in, if any.
    """

    def __init__(self, message: str, *, path: str | os.PathLike[str] | None = None) -> None:
        self.message = " ".join(str(message).split())  # always one line
        self.path = None if path is None else os.fspath(path)
        super().__init__(self.message)

    def __str__(self) -> str:
        return f"{self.path}: {self.message}" if self.path else self.message

    def with_path(self, path: str | os.PathLike[str]) -> FulcrumAnalysisError:
        """Return the same error, attributed to ``path`` (keeps the type and the cause)."""
        if self.path is None:
            self.path = os.fspath(path)
        return self


class SessionFormatError(FulcrumAnalysisError, ValueError):
    """A file or a record does not follow the session format (data_schema/)."""


class UnknownSiteError(SessionFormatError):
    """A biopsy site label is neither one of the 12 systematic labels nor ``T<k>``."""


class IllConditionedError(FulcrumAnalysisError, ValueError):
    """The data do not determine the quantity asked for (e.g. parallel probe axes)."""


class InvalidInputError(FulcrumAnalysisError, ValueError):
    """An argument has the wrong shape, a non-finite value (NaN/Inf) or is out of range."""


class SimulationError(FulcrumAnalysisError, ValueError):
    """Parameters of the simulator are invalid or describe an impossible set-up (e.g. a support
    behind the wrist or beyond the tip)."""


class CorruptFileError(SessionFormatError):
    """A file is not a readable MCAP container: bad magic, truncated, CRC mismatch."""


class MissingFileError(FulcrumAnalysisError, FileNotFoundError):
    """An input file does not exist."""


class RobotModelError(FulcrumAnalysisError, ValueError):
    """A robot model (URDF) does not parse, has no chain between the links asked for, holds a
    joint the kinematics cannot follow, or does not match a joint log."""
