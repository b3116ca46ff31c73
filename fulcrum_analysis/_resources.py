"""The files the package carries beside its code: the example robot, the JSON schemas and the
Foxglove layout of a session.

In an installed wheel they are package data (``fulcrum_analysis/_data/``, placed there by the
build: ``pyproject.toml``, ``force-include``), read through :mod:`importlib.resources`; in a
source tree they are read from ``data_schema/``, where they are written and kept.
"""

from __future__ import annotations

import json
from importlib.resources import files
from pathlib import Path
from typing import Any

__all__ = ["DATA_FILES", "FOXGLOVE_LAYOUT", "data_file", "json_schema"]

#: Each packaged file and where it lives in the source tree.
DATA_FILES = {
    "free-wrist.urdf": "data_schema/robots/free-wrist.urdf",
    "analyze-output.schema.json": "data_schema/analyze-output.schema.json",
    "session-metadata.schema.json": "data_schema/session-metadata.schema.json",
    "result-record.schema.json": "data_schema/result-record.schema.json",
    "foxglove-layout.json": "data_schema/foxglove-layout.json",
}

#: The Foxglove layout written beside simulated sessions (and their copies in a demo report).
FOXGLOVE_LAYOUT = "foxglove-layout.json"


def data_file(name: str) -> Path:
    """The path of the packaged file ``name`` (a key of :data:`DATA_FILES`)."""
    if name not in DATA_FILES:
        raise KeyError(f"no packaged file {name!r}; there are {', '.join(DATA_FILES)}")
    packaged = files("fulcrum_analysis") / "_data" / name
    if packaged.is_file():
        return Path(str(packaged))
    return Path(__file__).resolve().parents[1] / DATA_FILES[name]


def json_schema(name: str) -> dict[str, Any]:
    """A JSON schema of the toolkit's documents: ``"analyze-output"`` (``analyze --json``) or
    ``"session-metadata"`` (the metadata record of a session file) or ``"result-record"`` (a
    report's ``results/*.json``)."""
    schemas = [k.removesuffix(".schema.json") for k in DATA_FILES if k.endswith(".schema.json")]
    if name not in schemas:
        raise KeyError(f"no JSON schema {name!r}; there are {', '.join(schemas)}")
    doc: dict[str, Any] = json.loads(data_file(f"{name}.schema.json").read_text(encoding="utf-8"))
    return doc
