"""The table of sources, and the dispatcher that reads it.

:data:`SOURCES` maps each container to the class of its source, in the order they are tried;
:func:`open_source` opens a path with the first that recognises it. A new container is a module
with a class of the :class:`~._protocol.Source` protocol and one entry here.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io.sources._mcap import McapSource
from fulcrum_analysis.io.sources._protocol import Source
from fulcrum_analysis.io.sources._ros1 import Ros1Source
from fulcrum_analysis.io.sources._rosbag2 import Rosbag2Source

__all__ = ["SOURCES", "is_recording", "open_source"]

#: Each container and the source class that reads it, in the order :func:`open_source` tries
#: them. MCAP is last and takes any file that is not a directory: its reader says clearly when
#: a file is not MCAP.
SOURCES: Mapping[str, type[Source]] = MappingProxyType(
    {"rosbag2": Rosbag2Source, "ros1": Ros1Source, "mcap": McapSource}
)


def is_recording(path: Path) -> bool:
    """Whether ``path`` is a recording: ``*.mcap``, ``*.bag``, a rosbag2 folder, a PLUS
    sequence metafile (``*.mha``, ``*.mhd``: a tracked tool's poses) or ``*.csv`` (a CSV of
    poses, read by :mod:`fulcrum_analysis.io._csv`)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.is_file() and path.suffix.lower() in (".mcap", ".bag", ".mha", ".mhd", ".csv")


def open_source(path: str | os.PathLike[str], *, salvage: bool = False) -> Source:
    """Open a recording as the source its container needs (the first of :data:`SOURCES` that
    recognises it).

    A directory is a rosbag2 folder, a ``.bag`` file a ROS 1 bag, anything else MCAP (whose
    reader says clearly when it is not). ``salvage``: read the complete chunks of a damaged
    MCAP file (:class:`~fulcrum_analysis.io.mcap.McapSalvage`); bags are read as they are.

    Raises
    ------
    MissingFileError
        No such file or folder.
    CorruptFileError
        The container does not read.
    """
    spath = os.fspath(path)
    p = Path(spath)
    for source in SOURCES.values():
        if source.recognises(p):
            return source.open(spath, salvage=salvage)
    # only a directory is left over (MCAP takes every other path)
    raise CorruptFileError(
        "is a directory without metadata.yaml: expected a rosbag2 folder or a file", path=spath
    )
