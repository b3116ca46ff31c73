"""MCAP, the container of our sessions (and of most ROS 2 recordings): our own reader and writer.

MCAP (https://mcap.dev/spec) is a sequence of records ``opcode u8 | length u64 | content``
between two magic strings. Messages usually live in compressed *chunks*; after each chunk a
writer may put one *message index* per channel (``(log_time u64, offset u64)`` pairs pointing
into the uncompressed chunk), and at the end a *summary* (schemas, channels, statistics, chunk
and metadata indexes) that a reader finds through the *footer*.

One module per part, lowest first:

- :mod:`._records`: the opcodes, the message head's layout and the records kept as objects;
- :mod:`._parse`: the field cursor and record parsers, chunk framing, the capped decompression;
- :mod:`._walk`: one pass over the data section, handed a frozen record of the opened file;
- :mod:`._salvage_walk`: the same pass over a damaged file, keeping what reads;
- :mod:`._reader`: :class:`McapReader`, which opens a file, reads its summary and runs the walk;
- :mod:`._writer`: :func:`write_mcap`.

The reader never builds a Python object per message when it can avoid it: messages reach the
caller as :class:`MessageBatch` objects, ``(k, P)`` byte arrays of equal-length payloads, and
peak memory is a few chunks plus the batches the caller keeps.
"""

from __future__ import annotations

from fulcrum_analysis.io.mcap._parse import (
    DECOMPRESSION_ALLOWANCE,
    MAX_COMPRESSION_RATIO,
    decompress,
    rows_at,
)
from fulcrum_analysis.io.mcap._reader import McapReader
from fulcrum_analysis.io.mcap._records import (
    MAGIC,
    Compression,
    LostChunk,
    McapAttachmentInfo,
    McapChannel,
    McapSalvage,
    McapScan,
    McapSchema,
    McapStatistics,
    MessageBatch,
    Op,
    ProgressCallback,
    WantedFn,
)
from fulcrum_analysis.io.mcap._walk import DECOMPRESSION_THREADS
from fulcrum_analysis.io.mcap._writer import ChannelData, write_mcap

__all__ = [
    "DECOMPRESSION_ALLOWANCE",
    "DECOMPRESSION_THREADS",
    "MAGIC",
    "MAX_COMPRESSION_RATIO",
    "ChannelData",
    "Compression",
    "LostChunk",
    "McapAttachmentInfo",
    "McapChannel",
    "McapReader",
    "McapSalvage",
    "McapScan",
    "McapSchema",
    "McapStatistics",
    "MessageBatch",
    "Op",
    "ProgressCallback",
    "WantedFn",
    "decompress",
    "rows_at",
    "write_mcap",
]
