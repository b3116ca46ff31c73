"""Step 1 of reading, the **source**: which container a recording is, and its raw payloads.

Every container is one module with one class of the :class:`Source` protocol, and one entry of
:data:`SOURCES` (the model is rosbags' ``ReaderProtocol`` and ``STORAGE_PLUGINS``):

- :mod:`._protocol`: the :class:`Source` protocol and what a source hands on (:class:`Topic`,
  :class:`RawBatch`, :class:`SourceScan`);
- :mod:`._mcap`: :class:`McapSource`, any MCAP file, read by our own reader
  (:mod:`fulcrum_analysis.io.mcap`);
- :mod:`._rosbags`: what the two rosbags sources share;
- :mod:`._rosbag2`: :class:`Rosbag2Source`, a rosbag2 folder (sqlite3 or mcap storage);
- :mod:`._ros1`: :class:`Ros1Source`, a ROS 1 ``.bag`` file;
- :mod:`._table`: :data:`SOURCES`, :func:`open_source` (which reads the table) and
  :func:`is_recording`.

A CSV of poses and a PLUS sequence metafile are no sources: they have no payloads, and their
columns or header fields go straight to the mapping as streams (``io/_csv.py``,
``io/_plus.py``).
"""

from __future__ import annotations

from fulcrum_analysis.io.sources._mcap import McapSource
from fulcrum_analysis.io.sources._protocol import (
    ProgressCallback,
    RawBatch,
    SinkFn,
    Source,
    SourceScan,
    Topic,
    WantedFn,
)
from fulcrum_analysis.io.sources._ros1 import Ros1Source
from fulcrum_analysis.io.sources._rosbag2 import Rosbag2Source
from fulcrum_analysis.io.sources._table import SOURCES, is_recording, open_source

__all__ = [
    "SOURCES",
    "McapSource",
    "ProgressCallback",
    "RawBatch",
    "Ros1Source",
    "Rosbag2Source",
    "SinkFn",
    "Source",
    "SourceScan",
    "Topic",
    "WantedFn",
    "is_recording",
    "open_source",
]
