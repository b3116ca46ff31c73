"""The records of an MCAP file as the reader hands them on, and the layouts both sides share.

MCAP (https://mcap.dev/spec) is a run of records ``opcode u8 | length u64 | content`` between
two magic strings. This module holds the opcodes, the fixed layout of a message record's head,
the small records kept as Python objects (schemas, channels, statistics, attachments, the
summary's chunk index), the batches messages are handed on in, and what a pass over a file
reports (:class:`McapScan`, with :class:`McapSalvage` when the file was damaged); and
:class:`OpenedFile`, what the reader hands the chunk walk of the file it opened.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import BinaryIO, Literal

import numpy as np
import numpy.typing as npt

__all__ = [
    "MAGIC",
    "Compression",
    "LostChunk",
    "McapAttachmentInfo",
    "McapChannel",
    "McapSalvage",
    "McapScan",
    "McapSchema",
    "McapStatistics",
    "MessageBatch",
    "Op",
    "OpenedFile",
    "ProgressCallback",
    "WantedFn",
]

MAGIC = b"\x89MCAP0\r\n"
Compression = Literal["zstd", "lz4", "none"]
ProgressCallback = Callable[[int, int], None]


class Op:
    """Record opcodes of MCAP version 0."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


# Message record: opcode, length, channel_id, sequence, log_time, publish_time (then data).
_MSG_HEAD = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
_MSG_HEAD_SIZE = _MSG_HEAD.itemsize  # 31
_MSG_FIXED = _MSG_HEAD_SIZE - 9  # content bytes before the payload: 22
_FOOTER_SIZE = 1 + 8 + 20


# -- records as Python objects (small ones only) --------------------------------------------


@dataclass(frozen=True)
class McapSchema:
    """A Schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class McapChannel:
    """A Channel record."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Mapping[str, str]


@dataclass(frozen=True)
class McapStatistics:
    """A Statistics record (times in ns)."""

    message_count: int
    schema_count: int
    channel_count: int
    attachment_count: int
    metadata_count: int
    chunk_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: Mapping[int, int]


@dataclass(frozen=True)
class McapAttachmentInfo:
    """What ``info`` says about an Attachment record (its data is not kept)."""

    name: str
    media_type: str
    log_time: int
    create_time: int
    size: int


@dataclass(frozen=True, eq=False)
class MessageBatch:
    """Messages of one channel with payloads of one length, gathered from one chunk.

    Attributes
    ----------
    channel_id : int
        The channel.
    index : (k,) int64
        Position of each message among the channel's messages, in file order.
    order : (k,) int64
        Position of each message among all the wanted messages, in file order.
    sequence : (k,) uint32
        Sequence numbers.
    log_time : (k,) uint64
        Log times, ns.
    publish_time : (k,) uint64
        Publish times, ns.
    data : (k, P) uint8
        Payloads.
    """

    channel_id: int
    index: npt.NDArray[np.int64]
    order: npt.NDArray[np.int64]
    sequence: npt.NDArray[np.uint32]
    log_time: npt.NDArray[np.uint64]
    publish_time: npt.NDArray[np.uint64]
    data: npt.NDArray[np.uint8]


@dataclass(frozen=True)
class LostChunk:
    """A chunk a salvaging read could not use.

    Attributes
    ----------
    offset : int
        Where its record starts in the file.
    reason : str
        What is wrong with it (or "not reached": the data section ended before it).
    start_ns, end_ns : int or None
        The log-time range its header (or the summary's chunk index) gives, ns.
    """

    offset: int
    reason: str
    start_ns: int | None = None
    end_ns: int | None = None


@dataclass(frozen=True)
class McapSalvage:
    """What a salvaging read (``McapReader(..., salvage=True)``) found wrong and left out.

    Attributes
    ----------
    damage : tuple of str
        What was wrong, in file order (each a one-line message; the first few only).
    chunks_read : int
        Chunks read whole and CRC-valid.
    lost_chunks : tuple of LostChunk
        Chunks that were damaged, cut off, or listed by the summary and never reached.
    chunks_listed : int or None
        Chunks the file's summary lists (None without a usable summary).
    listed_counts : mapping of int to int, or None
        Messages per channel id the summary's statistics list (None without them).
    bytes_skipped : int
        Bytes of the data section that no complete record was read from.
    """

    damage: tuple[str, ...]
    chunks_read: int
    lost_chunks: tuple[LostChunk, ...]
    chunks_listed: int | None
    listed_counts: Mapping[int, int] | None
    bytes_skipped: int

    @property
    def complete(self) -> bool:
        """Whether nothing was found wrong."""
        return not self.damage and not self.lost_chunks and not self.bytes_skipped


@dataclass
class McapScan:
    """What a pass over the data section found (plus the summary, when there is one)."""

    profile: str = ""
    library: str = ""
    schemas: dict[int, McapSchema] = field(default_factory=dict)
    channels: dict[int, McapChannel] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[McapAttachmentInfo] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)
    channel_times: dict[int, tuple[int, int]] = field(default_factory=dict)
    message_start_time: int | None = None
    message_end_time: int | None = None
    chunk_count: int = 0
    compressions: dict[str, int] = field(default_factory=dict)
    statistics: McapStatistics | None = None
    has_summary: bool = False
    data_crc_checked: bool = False
    salvage: McapSalvage | None = None

    @property
    def message_count(self) -> int:
        """Messages on all channels."""
        return sum(self.message_counts.values())


#: Whether a walk wants a channel's messages (called with the channel and its schema, None if
#: schemaless or undefined).
WantedFn = Callable[[McapChannel, McapSchema | None], bool]


@dataclass(frozen=True)
class _ChunkIndex:
    """A Chunk Index record of the summary: where a chunk is, its log times and sizes."""

    message_start_time: int
    message_end_time: int
    chunk_start_offset: int
    chunk_length: int
    message_index_offsets: dict[int, int]
    message_index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int


@dataclass(frozen=True)
class OpenedFile:
    """What a walk needs of an opened MCAP file: the file and what its footer and summary say.

    Attributes
    ----------
    path : str
        The file's name, for the errors.
    file : binary file
        The open file (a :class:`~fulcrum_analysis.io._digest.HashingFile` inside a
        ``hashing`` block); the walk seeks and reads it, and never closes it.
    data_end : int
        Where the data section ends (the summary's or the footer's offset).
    validate_crcs : bool
        Check the data section's and the chunks' CRCs.
    has_summary, summary_verified : bool
        Whether the file has a summary, and whether its CRC was checked and matched.
    schemas, channels : mapping of int to McapSchema, McapChannel
        Those the summary defines (known before the first message).
    statistics : McapStatistics or None
        The summary's Statistics record.
    chunk_indexes : tuple of _ChunkIndex
        The summary's chunk index.
    damage : tuple of str
        What a salvaging open found wrong before the walk.
    decompression_budget : int
        Most uncompressed bytes the chunks may inflate to, in all.
    """

    path: str
    file: BinaryIO
    data_end: int
    validate_crcs: bool
    has_summary: bool
    summary_verified: bool
    schemas: Mapping[int, McapSchema]
    channels: Mapping[int, McapChannel]
    statistics: McapStatistics | None
    chunk_indexes: tuple[_ChunkIndex, ...]
    damage: tuple[str, ...]
    decompression_budget: int
