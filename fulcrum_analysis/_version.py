"""The installed distribution's version, at the ground floor so that every layer may import it."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fulcrum-analysis")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"
