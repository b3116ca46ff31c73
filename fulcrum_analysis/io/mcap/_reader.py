"""The MCAP reader: opens a file, reads its footer and summary, and walks it on demand.

:class:`McapReader` opens the file (through the digest of a ``hashing`` block, io/_digest.py),
checks the magic, reads the footer and the summary (CRC-checked) and keeps what they say:
schemas, channels, statistics, the chunk and metadata indexes, where the data section ends.
:meth:`McapReader.scan` hands a frozen record of that (:class:`~._records.OpenedFile`) to the chunk
walk (:mod:`._walk`), which reads the data section. A file refused for damage has its error
worded with what ``--salvage`` would recover, found by walking the file already open.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from typing import BinaryIO

from fulcrum_analysis.errors import CorruptFileError, FulcrumAnalysisError, MissingFileError
from fulcrum_analysis.io._digest import hashing_file_for
from fulcrum_analysis.io.mcap._parse import (
    DECOMPRESSION_ALLOWANCE,
    MAX_COMPRESSION_RATIO,
    _Cursor,
    _parse_channel,
    _parse_chunk_index,
    _parse_schema,
    _parse_statistics,
    _unexpected_as_corrupt,
)
from fulcrum_analysis.io.mcap._records import (
    _FOOTER_SIZE,
    _MSG_HEAD_SIZE,
    MAGIC,
    McapChannel,
    McapScan,
    McapSchema,
    McapStatistics,
    MessageBatch,
    Op,
    OpenedFile,
    ProgressCallback,
    WantedFn,
    _ChunkIndex,
)
from fulcrum_analysis.io.mcap._salvage_walk import _SalvageWalk
from fulcrum_analysis.io.mcap._walk import _Walk

__all__ = ["McapReader"]


def _with_salvage_hint(
    err: CorruptFileError, path: str, f: BinaryIO | None = None
) -> CorruptFileError:
    """``err``, saying what ``--salvage`` would recover from the file (when it would).

    ``f``: the refused reader's open file, walked again by the salvaging reader without
    opening the file a second time (a hashed file is mapped once, and the walk and the digest
    both read that mapping: ``HashingFile.feed_mapped``).
    """
    try:
        with McapReader(path, salvage=True, _file=f) as r:
            scan = r.scan()
    except FulcrumAnalysisError:
        return err
    sv = scan.salvage
    if sv is None or scan.message_count == 0:
        return err
    k = sv.chunks_read
    listed = f" of {k + len(sv.lost_chunks)}" if sv.lost_chunks else ""
    tops = sorted(scan.message_counts.items(), key=lambda kv: -kv[1])[:3]
    per = ", ".join(
        f"{n:,} on {scan.channels[cid].topic if cid in scan.channels else cid}" for cid, n in tops
    )
    span = ""
    if scan.message_start_time is not None and scan.message_end_time is not None:
        span = f" over {(scan.message_end_time - scan.message_start_time) * 1e-9:.3f} s"
    hinted = CorruptFileError(
        f"{err.message}; --salvage would recover {k} complete chunk{'s' * (k != 1)}{listed}: "
        f"{scan.message_count:,} messages ({per}){span} of log time",
        path=err.path or path,
    )
    hinted.__cause__ = err
    return hinted


class McapReader:
    """Reads one MCAP file: header, summary, and the messages of the channels asked for.

    Parameters
    ----------
    path : path-like
        The file.
    validate_crcs : bool
        Check chunk, data-section and summary CRCs (when the writer stored them).

    Raises
    ------
    MissingFileError
        The file does not exist.
    CorruptFileError
        Not an MCAP file, truncated, or a CRC does not match.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        validate_crcs: bool = True,
        salvage: bool = False,
        _file: BinaryIO | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.validate_crcs = validate_crcs
        self.salvage = salvage
        self.damage: list[str] = []  # what a salvaging open found wrong
        self._owns = _file is None  # a reader handed an open file leaves it open
        if _file is not None:
            self._f: BinaryIO = _file
            _file.seek(0)
        else:
            try:
                # read through the digest of a hashing(path) block, if any (io/_digest.py)
                self._f = hashing_file_for(self.path, open(self.path, "rb"))  # type: ignore[assignment]
            except FileNotFoundError as err:
                raise MissingFileError("does not exist", path=self.path) from err
            except IsADirectoryError as err:
                raise CorruptFileError(
                    "is a directory, expected an MCAP file", path=self.path
                ) from err
        try:
            with _unexpected_as_corrupt(self.path):
                self._open()
        except CorruptFileError as err:
            if salvage or not getattr(err, "salvageable", True):
                self.close()
                raise
            hinted = _with_salvage_hint(err, self.path, self._f)
            self.close()
            raise hinted from err.__cause__
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> McapReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file (a hashed one once its digest is complete: io/_digest.py)."""
        if not self._owns:
            return
        self._f.close()  # a HashingFile completes its digest first

    def _fail(self, message: str) -> CorruptFileError:
        return CorruptFileError(message, path=self.path)

    def _open(self) -> None:
        f = self._f
        self.size = os.fstat(f.fileno()).st_size
        head = f.read(8)
        if not head:
            err = self._fail("file is empty: expected an MCAP file")
            err.salvageable = False  # type: ignore[attr-defined]
            raise err
        if head != MAGIC:
            err = self._fail(
                f"not an MCAP file: it starts with {head[:8]!r}, expected the MCAP magic {MAGIC!r}"
            )
            err.salvageable = False  # type: ignore[attr-defined]
            raise err
        self.schemas: dict[int, McapSchema] = {}
        self.channels: dict[int, McapChannel] = {}
        self.statistics: McapStatistics | None = None
        self.chunk_indexes: list[_ChunkIndex] = []
        self.metadata_index: list[tuple[int, int, str]] = []
        self.summary_verified = False
        if not self.salvage:
            self._open_summary()
            return
        try:
            self._open_summary()
        except CorruptFileError as err:  # the data section may still hold complete chunks
            self.damage.append(err.message)
            self.schemas, self.channels, self.statistics = {}, {}, None
            self.chunk_indexes, self.metadata_index = [], []
            self.summary_verified = self.has_summary = False
            self.summary_start = 0
            footer = self.size - _FOOTER_SIZE - 8
            f.seek(max(footer, 0))
            intact = f.read(_FOOTER_SIZE + 8)
            closed = len(intact) == _FOOTER_SIZE + 8 and intact[-8:] == MAGIC
            self.footer_offset = footer if closed and intact[0] == Op.FOOTER else self.size
            self.data_end = self.footer_offset

    def _open_summary(self) -> None:
        f = self._f
        if self.size < 8 + _FOOTER_SIZE + 8:
            raise self._fail(
                f"file is truncated: {self.size} bytes, too short for an MCAP file with a footer"
            )
        f.seek(self.size - _FOOTER_SIZE - 8)
        tail = f.read(_FOOTER_SIZE + 8)
        if tail[-8:] != MAGIC or tail[0] != Op.FOOTER:
            raise self._fail(
                "file is truncated (or was not closed by its writer): no MCAP footer and "
                "closing magic at the end"
            )
        summary_start, summary_offset_start, summary_crc = struct.unpack_from("<QQI", tail, 9)
        self.footer_offset = self.size - _FOOTER_SIZE - 8
        self.summary_start = summary_start
        self.summary_offset_start = summary_offset_start
        self.has_summary = summary_start != 0
        if summary_start and not (8 <= summary_start <= self.footer_offset):
            raise self._fail(
                f"footer points to a summary at offset {summary_start}, outside "
                f"the file of {self.size} bytes; the file is corrupt"
            )
        end = self.footer_offset
        f.seek(summary_start if summary_start else end)
        summary = f.read(end - summary_start) if summary_start else b""
        if self.validate_crcs and summary_crc:
            crc = zlib.crc32(tail[: 1 + 8 + 16], zlib.crc32(summary))
            if crc != summary_crc:
                raise self._fail(
                    f"summary CRC mismatch (stored {summary_crc:#010x}, computed "
                    f"{crc:#010x}); the file is corrupt"
                )
        self.summary_verified = bool(self.validate_crcs and summary_crc and summary_start)
        self._parse_summary(summary)
        self.data_end = summary_start if summary_start else self.footer_offset

    def _parse_summary(self, buf: bytes) -> None:
        pos = 0
        while pos < len(buf):
            if pos + 9 > len(buf):
                raise self._fail("summary section ends inside a record header")
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            c = _Cursor(
                buf,
                self.path,
                f"summary record at offset {self.summary_start + pos}",
                pos + 9,
                pos + 9 + n,
            )
            if c.end > len(buf):
                raise self._fail("summary section ends inside a record; the file is corrupt")
            if op == Op.SCHEMA:
                s = _parse_schema(c)
                self.schemas[s.id] = s
            elif op == Op.CHANNEL:
                ch = _parse_channel(c)
                self.channels[ch.id] = ch
            elif op == Op.STATISTICS:
                self.statistics = _parse_statistics(c)
            elif op == Op.CHUNK_INDEX:
                self.chunk_indexes.append(_parse_chunk_index(c))
            elif op == Op.METADATA_INDEX:
                self.metadata_index.append((c.u64(), c.u64(), c.string()))
            pos = c.end

    @property
    def decompression_budget(self) -> int:
        """Most uncompressed bytes this file's chunks may inflate to, in all (see
        :data:`MAX_COMPRESSION_RATIO`)."""
        return MAX_COMPRESSION_RATIO * max(0, self.data_end - 8) + DECOMPRESSION_ALLOWANCE

    def message_count_hint(self, channel_id: int) -> int | None:
        """The summary's message count of a channel, if the file can hold that many messages.

        For pre-allocation only: a count no file within :attr:`decompression_budget` could
        hold (a forged Statistics record claiming 2**40 messages) gives None, not terabytes.
        """
        if self.statistics is None:
            return None
        n = self.statistics.channel_message_counts.get(channel_id, 0)
        return n if n <= (self.decompression_budget + self.size) // _MSG_HEAD_SIZE else None

    # -- the data section walk -------------------------------------------------------------

    def scan(
        self,
        wanted: WantedFn | None = None,
        sink: Callable[[MessageBatch], None] | None = None,
        *,
        check_chunks: bool = False,
        progress: ProgressCallback | None = None,
    ) -> McapScan:
        """Walk the data section in file order.

        Parameters
        ----------
        wanted
            Called once per channel with the channel and its schema (None if schemaless or
            undefined): whether to hand its messages to ``sink`` (none if omitted).
        sink
            Called with every :class:`MessageBatch` of a wanted channel.
        check_chunks
            Decompress and CRC-check every chunk, even those the message indexes show hold
            nothing wanted.
        progress
            Called with (bytes read, bytes in the data section).

        Returns
        -------
        McapScan
            Records found and counts; the summary's statistics if any.
        """
        walk_class = _SalvageWalk if self.salvage else _Walk
        walk = walk_class(self._opened(), wanted, sink, progress, check_chunks=check_chunks)
        try:
            with _unexpected_as_corrupt(self.path):
                return walk.run()
        except CorruptFileError as err:
            if self.salvage or not getattr(err, "salvageable", True):
                raise
            raise _with_salvage_hint(err, self.path, self._f) from err.__cause__

    def _opened(self) -> OpenedFile:
        """What the walk needs of this reader, as it stands once opened."""
        return OpenedFile(
            path=self.path,
            file=self._f,
            data_end=self.data_end,
            validate_crcs=self.validate_crcs,
            has_summary=self.has_summary,
            summary_verified=self.summary_verified,
            schemas=dict(self.schemas),
            channels=dict(self.channels),
            statistics=self.statistics,
            chunk_indexes=tuple(self.chunk_indexes),
            damage=tuple(self.damage),
            decompression_budget=self.decompression_budget,
        )
