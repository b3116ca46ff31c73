"""The chunk walk: one pass over an MCAP file's data section, in file order.

:class:`_Walk` is handed an :class:`~._records.OpenedFile`, never the reader: the open file and
what its footer and summary said (where the data section ends, the channels and schemas known
up front, the chunk index, the statistics, whether the summary's CRC matched). It reads the
top-level records one after the other (summing the data section's CRC on the way), queues each
chunk to be inflated and CRC-checked on worker threads a few chunks ahead, finds the wanted
messages through the message indexes (or by framing the chunk's records), and hands them to the
sink as :class:`~fulcrum_analysis.io.mcap.MessageBatch` objects, views of the chunk where the
layout allows. The pass over a damaged file is its subclass in :mod:`._salvage_walk`.
"""

from __future__ import annotations

import concurrent.futures
import os
import struct
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io.mcap._parse import (
    DECOMPRESSION_ALLOWANCE,
    MAX_COMPRESSION_RATIO,
    _Cursor,
    _parse_channel,
    _parse_schema,
    _record_starts,
    _stride_runs,
    _u16_at,
    _u64_at,
    decompress,
    rows_at,
)
from fulcrum_analysis.io.mcap._records import (
    _MSG_FIXED,
    _MSG_HEAD,
    _MSG_HEAD_SIZE,
    MAGIC,
    McapAttachmentInfo,
    McapScan,
    MessageBatch,
    Op,
    OpenedFile,
    ProgressCallback,
    WantedFn,
)

__all__ = ["DECOMPRESSION_THREADS"]

#: Opcodes a chunk scan parses in Python (the others are messages, or skipped).
_PARSED_OPS = np.array([Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.METADATA, Op.ATTACHMENT], np.uint8)
#: Records record() parses outside chunks (the others are skipped or handled by the walk).
_TOP_LEVEL_OPS = frozenset({Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.MESSAGE, Op.METADATA,
                            Op.ATTACHMENT})  # fmt: skip
#: Chunks smaller than this (bytes) are scanned by a Python loop, larger ones by numpy.
_SMALL_CHUNK = 2048
#: Messages of chunks read that are handed to the sink together, at most.
_STAGED = 1 << 16
#: Batches of fewer messages are merged with others before the sink sees them.
_STAGED_BELOW = 4096
#: The fields of a MessageBatch that are views of its chunk.
_BATCH_VIEWS = ("sequence", "log_time", "publish_time", "data")
#: A channel's messages in a chunk are handed on as views of it in runs at a constant stride
#: (poses and tips between biopsy events) if the runs hold this many messages on average.
_RUN_LEAST = 256
#: At most this many of them in one chunk (schema and channel ids are u16: twice 65,536 is
#: already every id defined twice); more is a corrupt or hostile chunk, not a recording.
_MAX_PARSED_RECORDS = 1 << 17
#: Worker threads that decompress (and CRC-check) chunks ahead of the one being decoded
#: (zstandard, lz4 and zlib.crc32 release the GIL); 0: decompress in the reading thread.
DECOMPRESSION_THREADS = min(4, os.cpu_count() or 1)
#: At most this many chunks, and this many uncompressed bytes, are read ahead of the chunk
#: being decoded (peak memory); and at most half the file's data section in bytes, so that a
#: short session's read-ahead stays in proportion to it (a 100 k-sample file is five 4 MiB
#: chunks: one ahead, not all of them).
_AHEAD = DECOMPRESSION_THREADS + 1
_AHEAD_BYTES = 64 << 20
#: Smaller chunks are decompressed in the reading thread (a hand-over costs ~20 us).
_THREAD_MIN_BYTES = 64 << 10


class _RunningCrc:
    """The CRC of the data section, record after record, on a thread of its own when the walk
    has workers (zlib.crc32 releases the GIL): handed a megabyte or more at a time, in order."""

    def __init__(self, crc: int, threaded: bool) -> None:
        self.crc = crc
        self.parts: list[bytes] = []  # records waiting behind the thread's work, in order
        self.size = 0
        self.pool = concurrent.futures.ThreadPoolExecutor(1) if threaded else None
        self.last: concurrent.futures.Future[None] | None = None

    def add(self, head: bytes, body: bytes) -> None:
        big = self.pool is not None and len(body) >= _THREAD_MIN_BYTES
        if not big and not self.parts and (self.last is None or self.last.done()):
            self.crc = zlib.crc32(body, zlib.crc32(head, self.crc))  # here: nothing before it
            return
        self.parts += (head, body)
        self.size += len(head) + len(body)
        if self.pool is not None and (big or self.size >= 1 << 20):
            # one thread: the parts are summed in the order they were handed on
            self.last = self.pool.submit(self._update, self.parts)
            self.parts, self.size = [], 0

    def _update(self, parts: list[bytes]) -> None:
        crc = self.crc
        for part in parts:
            crc = zlib.crc32(part, crc)
        self.crc = crc

    def value(self) -> int:
        """The CRC of every record added (waits for the thread)."""
        self.close()
        self._update(self.parts)
        self.parts, self.size = [], 0
        return self.crc

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None


@dataclass(eq=False, slots=True)
class _ChunkJob:
    """One chunk of a walk between :meth:`_Walk.prepare` and :meth:`_Walk.finish`."""

    pos: int
    where: str
    compression: str
    usize: int
    ucrc: int
    packed: memoryview | None  # the compressed records; None: nothing (more) to decompress
    fast: bool
    offsets: dict[int, npt.NDArray[np.uint64]]
    counts: list[tuple[int, int, int, int]]
    future: concurrent.futures.Future[bytes | memoryview] | None = None
    batches: list[MessageBatch] = field(default_factory=list)  # gathered with the inflating

    @property
    def needs_data(self) -> bool:
        return self.packed is not None


class _Walk:
    """One pass over an opened file's data section (what ``McapReader.scan`` runs)."""

    def __init__(
        self,
        opened: OpenedFile,
        wanted: WantedFn | None,
        sink: Callable[[MessageBatch], None] | None,
        progress: ProgressCallback | None,
        *,
        check_chunks: bool = False,
    ) -> None:
        self.opened = opened
        self.path = opened.path
        self.wanted_fn = wanted if sink is not None else None
        self.sink = sink
        self.progress = progress
        self.out = McapScan(has_summary=opened.has_summary, statistics=opened.statistics)
        # Channels defined in the summary are known before the first message: with them and
        # message indexes we can skip chunks and gather without scanning records.
        self.out.channels.update(opened.channels)
        self.out.schemas.update(opened.schemas)
        self.known_upfront = bool(opened.channels)
        self.check_chunks = check_chunks
        self.pending_counts: list[tuple[int, int, int, int]] = []  # of the chunk being read
        self.budget = opened.decompression_budget
        self.declared = 0  # uncompressed bytes of the chunks decompressed so far
        self.chunk_starts: set[int] = set()  # offsets of the chunks read
        self.chunk_pos = 0
        self.staged: list[MessageBatch] = []  # batches of chunks read, not yet handed on
        self.n_staged = 0
        self._wanted: dict[int, bool] = {}
        self.channel_index: dict[int, int] = {}
        self.total = 0
        self.pending: list[tuple[int, int, int, int, bytes]] = []  # top-level messages
        self.jobs: deque[_ChunkJob] = deque()  # chunks read, not yet finished (file order)
        self.ahead = 0  # their uncompressed bytes
        self.ahead_bytes = min(_AHEAD_BYTES, max(0, opened.data_end - 8) // 2)
        self.pool: concurrent.futures.ThreadPoolExecutor | None = None
        self.crc: _RunningCrc | None = None  # of the data section (the walk of run())

    def wanted(self, cid: int) -> bool:
        got = self._wanted.get(cid)
        if got is None:
            ch = self.out.channels.get(cid)
            got = bool(
                ch is not None
                and self.wanted_fn is not None
                and self.wanted_fn(ch, self.out.schemas.get(ch.schema_id))
            )
            self._wanted[cid] = got
        return got

    def fail(self, message: str) -> CorruptFileError:
        return CorruptFileError(message, path=self.path)

    def count(self, cid: int, n: int, start: int, end: int) -> None:
        if n == 0:
            return
        o = self.out
        o.message_counts[cid] = o.message_counts.get(cid, 0) + n
        span = o.channel_times.get(cid)
        o.channel_times[cid] = (
            (start, end) if span is None else (min(span[0], start), max(span[1], end))
        )
        o.message_start_time = (
            start if o.message_start_time is None else min(o.message_start_time, start)
        )
        o.message_end_time = end if o.message_end_time is None else max(o.message_end_time, end)

    def run(self) -> McapScan:
        try:
            return self._run()
        except Exception:
            # a failure found reading ahead: the chunks queued before it speak first (as
            # read one after the other); a queued chunk that failed has emptied the queue
            self.drain()
            raise
        finally:
            self.stop_workers()

    def _run(self) -> McapScan:
        # channels known up front are classified before any data is read (fail fast), and
        # every channel is classified at the end, even one without messages
        for cid in list(self.out.channels):
            self.wanted(cid)
        f = self.opened.file
        limit = self.opened.data_end
        crc = _RunningCrc(
            zlib.crc32(MAGIC), DECOMPRESSION_THREADS > 0 and self.opened.validate_crcs
        )
        self.crc = crc
        f.seek(8)
        pos = 8
        reported = 0
        chunk: list[tuple[int, bytes]] = []  # the chunk read, until its message indexes are
        indexes: dict[int, bytes] = {}
        saw_data_end = False
        while pos < limit:
            head = f.read(9)
            if len(head) < 9 or pos + 9 > limit:
                raise self.fail(f"file is truncated: the record at offset {pos} is cut off")
            op = head[0]
            (n,) = struct.unpack_from("<Q", head, 1)
            if pos + 9 + n > limit:
                raise self.fail(
                    f"file is truncated: the record at offset {pos} (opcode {op:#04x}) claims "
                    f"{n} bytes but only {limit - pos - 9} remain before the summary/footer"
                )
            if op == Op.DATA_END:
                if chunk:  # the chunk's own CRC speaks first
                    self.submit(chunk, indexes)
                    indexes = {}
                self.drain()
                body = f.read(n)
                stored = struct.unpack_from("<I", body, 0)[0] if n >= 4 else 0
                if self.opened.validate_crcs and stored:
                    computed = crc.value()
                    if stored != computed:
                        raise self.fail(
                            f"data section CRC mismatch (stored {stored:#010x}, computed "
                            f"{computed:#010x}); the file is corrupt"
                        )
                    self.out.data_crc_checked = True
                saw_data_end = True
                end = pos + 9 + n
                if end < limit:
                    raise self.fail(
                        f"a DataEnd record at offset {pos} ends the data section "
                        f"{limit - end:,} bytes before its end (offset {limit}): what follows it "
                        "would be lost; the file is corrupt"
                    )
                break
            body = f.read(n)
            if len(body) < n:
                raise self.fail(f"file is truncated inside the record at offset {pos}")
            crc.add(head, body)
            if op == Op.MESSAGE_INDEX and chunk:
                if n >= 2:
                    (cid,) = struct.unpack_from("<H", body, 0)
                    indexes[cid] = body
            else:
                if chunk:
                    self.submit(chunk, indexes)
                    indexes = {}
                if op == Op.CHUNK:
                    chunk.append((pos, body))
                    body = b""  # the walk's only reference to a chunk is the queued job's
                elif op in _TOP_LEVEL_OPS:
                    self.drain()  # records between chunks take effect in file order
                    self.record(op, body, pos)
            pos += 9 + n
            if self.progress is not None and pos - reported >= 1 << 20:
                reported = pos  # at most one call per MiB read
                self.progress(pos, limit)
        if chunk:
            self.submit(chunk, indexes)
        self.drain()
        self.emit_staged()
        if self.progress is not None:
            self.progress(limit, limit)
        if not saw_data_end and pos < limit:
            raise self.fail(f"file is truncated at offset {pos}")
        self.flush()
        short = self.short_of_summary()
        if short:
            raise self.fail(short)
        for cid in list(self.out.channels):
            self.wanted(cid)
        return self.out

    def short_of_summary(self) -> str:
        """What the data section lacks of what its CRC-checked summary lists ("" if nothing).

        A summary without a CRC is only a hint (a writer may get its counts wrong); one whose
        CRC matched was written with the file, and a data section holding fewer chunks or
        messages than it lists lost them (an early DataEnd, a spliced file).
        """
        r = self.opened
        if not r.summary_verified:
            return ""
        missing = [c for c in r.chunk_indexes if c.chunk_start_offset not in self.chunk_starts]
        stats = r.statistics
        short: list[str] = []
        if stats is not None:
            for cid in sorted(stats.channel_message_counts):
                want = stats.channel_message_counts[cid]
                got = self.out.message_counts.get(cid, 0)
                if got < want:
                    ch = self.out.channels.get(cid)
                    topic = ch.topic if ch is not None else f"channel {cid}"
                    short.append(f"{got:,} of {want:,} messages on {topic}")
        if not missing and not short:
            return ""
        listed = len(r.chunk_indexes)
        found = listed - len(missing)
        return (
            "the data section holds less than the file's CRC-checked summary lists: "
            + ", ".join([f"{found:,} of {listed:,} chunks", *short])
            + "; the file is corrupt or was cut short"
        )

    # -- records ---------------------------------------------------------------------------

    def record(self, op: int, body: bytes, pos: int, in_chunk: str = "") -> None:
        where = f"record at offset {pos}{in_chunk}"
        c = _Cursor(body, self.path, where)
        o = self.out
        if op == Op.HEADER:
            o.profile, o.library = c.string(), c.string()
        elif op == Op.SCHEMA:
            s = _parse_schema(c)
            o.schemas.setdefault(s.id, s)
        elif op == Op.CHANNEL:
            ch = _parse_channel(c)
            if ch.id not in o.channels:
                o.channels[ch.id] = ch
        elif op == Op.MESSAGE:
            cid, seq, log, pub = c.u16(), c.u32(), c.u64(), c.u64()
            if cid not in o.channels:
                raise self.fail(
                    f"{where}: message on channel {cid}, which has no Channel record before it"
                )
            self.count(cid, 1, log, log)
            if self.wanted(cid):
                self.pending.append((cid, seq, log, pub, body[_MSG_FIXED:]))
                if len(self.pending) >= 65536:
                    self.flush()
        elif op == Op.METADATA:
            name = c.string()
            o.metadata.append((name, c.str_map()))
        elif op == Op.ATTACHMENT:
            log, create = c.u64(), c.u64()
            name, media = c.string(), c.string()
            size = c.u64()
            o.attachments.append(McapAttachmentInfo(name, media, log, create, size))

    def flush(self) -> None:
        """Hand top-level (unchunked) messages to the sink, one batch per channel and length."""
        if not self.pending or self.sink is None:
            self.pending = []
            return
        pend, self.pending = self.pending, []
        cids = np.array([p[0] for p in pend], dtype=np.int64)
        lens = np.array([len(p[4]) for p in pend], dtype=np.int64)
        order0 = self.total
        self.total += len(pend)
        for cid in np.unique(cids).tolist():
            sel = np.flatnonzero(cids == cid)
            base = self.channel_index.get(cid, 0)
            self.channel_index[cid] = base + sel.size
            for length in np.unique(lens[sel]).tolist():
                s2 = sel[lens[sel] == length]
                data = np.frombuffer(b"".join(pend[i][4] for i in s2.tolist()), dtype=np.uint8)
                self.sink(
                    MessageBatch(
                        channel_id=cid,
                        index=base + np.searchsorted(sel, s2).astype(np.int64),
                        order=order0 + s2.astype(np.int64),
                        sequence=np.array([pend[i][1] for i in s2], dtype=np.uint32),
                        log_time=np.array([pend[i][2] for i in s2], dtype=np.uint64),
                        publish_time=np.array([pend[i][3] for i in s2], dtype=np.uint64),
                        data=data.reshape(s2.size, length),
                    )
                )

    # -- chunks ----------------------------------------------------------------------------

    def chunk(self, pos: int, body: bytes, indexes: dict[int, bytes]) -> None:
        """Read one chunk whole, here and now (the salvaging walk)."""
        job = self.prepare(pos, body, indexes)
        self.finish(job, self.inflate(job) if job.needs_data else None)

    def submit(self, held: list[tuple[int, bytes]], indexes: dict[int, bytes]) -> None:
        """Queue one chunk: decompressed on a worker thread (zstd, lz4 and the CRC release the
        GIL), finished (scanned, gathered, handed on) here in file order, at most
        :data:`_AHEAD` chunks or :data:`_AHEAD_BYTES` uncompressed bytes ahead, and no more
        uncompressed bytes than half the data section. The chunk is taken out of ``held``:
        once inflated, its compressed bytes are let go of."""
        pos, body = held.pop()
        try:
            job = self.prepare(pos, body, indexes)
        except Exception:
            if not self.jobs:
                raise
            self.drain()  # the chunks before it speak first, and may define what it names
            job = self.prepare(pos, body, indexes)
        del body
        threaded = job.needs_data and DECOMPRESSION_THREADS > 0 and job.usize >= _THREAD_MIN_BYTES
        if not threaded and not self.jobs:  # nothing ahead of it (a flood of tiny chunks)
            self.finish(job, self.inflate(job) if job.needs_data else None)
            return
        if threaded:
            if self.pool is None:
                self.pool = concurrent.futures.ThreadPoolExecutor(
                    DECOMPRESSION_THREADS, thread_name_prefix="mcap-inflate"
                )
            job.future = self.pool.submit(self.inflate, job)
        self.jobs.append(job)
        self.ahead += job.usize
        while self.jobs and (len(self.jobs) > _AHEAD or self.ahead > self.ahead_bytes):
            self.finish_next()

    def finish_next(self) -> None:
        job = self.jobs.popleft()
        self.ahead -= job.usize
        try:
            data: bytes | memoryview | None = None
            if job.future is not None:
                data = job.future.result()
            elif job.needs_data:
                data = self.inflate(job)
            self.finish(job, data)
        except BaseException:
            self.stop_workers()  # the chunks after a failed one are not read
            raise

    def drain(self) -> None:
        """Finish every queued chunk, in file order (the first to fail raises)."""
        while self.jobs:
            self.finish_next()

    def stop_workers(self) -> None:
        """Forget the queued chunks (after an error) and stop the worker threads."""
        if self.crc is not None:
            self.crc.close()
        for job in self.jobs:
            if job.future is not None:
                job.future.cancel()
        self.jobs.clear()
        self.ahead = 0
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None

    def prepare(self, pos: int, body: bytes, indexes: dict[int, bytes]) -> _ChunkJob:
        """What reading a chunk needs, checked in file order: its header, its message indexes
        (the fast path: what is wanted, where), and the decompression budget."""
        where = f"chunk at offset {pos}"
        c = _Cursor(body, self.path, where)
        _start, _end, usize, ucrc = c.u64(), c.u64(), c.u64(), c.u32()
        compression = c.string()
        clen = c.u64()
        c._take(clen)
        # what the chunk holds is counted once it has been read whole (salvage drops a chunk
        # that fails half-way, and nothing of it may reach the counts or the sink)
        counts: list[tuple[int, int, int, int]] = []
        fast = bool(indexes) and self.known_upfront
        offsets: dict[int, npt.NDArray[np.uint64]] = {}
        if fast:
            for cid, rec in indexes.items():
                ic = _Cursor(rec, self.path, f"message index after the {where}")
                ic.u16()
                nbytes = ic.u32()
                at = ic._take(nbytes)
                if nbytes % 16:
                    raise self.fail(
                        f"message index after the {where}: {nbytes} bytes is not "
                        "a whole number of (log_time, offset) pairs"
                    )
                pairs = np.frombuffer(rec, dtype="<u8", count=nbytes // 8, offset=at)
                pairs = pairs.reshape(-1, 2)
                if cid not in self.out.channels:
                    raise self.fail(
                        f"message index after the {where} names channel {cid}, "
                        "which the file does not define"
                    )
                if pairs.shape[0]:
                    t = pairs[:, 0]
                    counts.append((cid, pairs.shape[0], int(t.min()), int(t.max())))
                if self.wanted(cid) and pairs.shape[0]:
                    offs = pairs[:, 1]  # sorted already, as writers write them
                    offsets[cid] = offs if (offs[1:] >= offs[:-1]).all() else np.sort(offs)
            if not offsets and not self.check_chunks:
                return _ChunkJob(pos, where, compression, 0, 0, None, fast, offsets, counts)
        if compression:
            if usize > self.budget - self.declared:
                data_bytes = self.opened.data_end - 8
                raise self.fail(
                    f"{where}: declares {usize:,} bytes uncompressed from {clen:,} bytes of "
                    f"{compression}; with the chunks before it the file would inflate to more "
                    f"than {MAX_COMPRESSION_RATIO} times its {data_bytes:,}-byte data section "
                    f"(+{DECOMPRESSION_ALLOWANCE >> 20} MiB): refused unread as a likely "
                    "decompression bomb"
                )
            self.declared += usize
        # a memoryview: the compressed bytes are not copied out of the record
        packed = memoryview(body)[c.pos - clen : c.pos]
        return _ChunkJob(pos, where, compression, usize, ucrc, packed, fast, offsets, counts)

    def inflate(self, job: _ChunkJob) -> bytes | memoryview:
        """Decompress a chunk and check its CRC, and gather what its message indexes point at
        (on a worker thread: touches only ``job``)."""
        packed, job.packed = job.packed, None  # the compressed bytes go once inflated
        assert packed is not None
        data = decompress(job.compression, packed, job.usize, self.path, job.where)
        del packed
        if self.opened.validate_crcs and job.ucrc:
            got = zlib.crc32(data)
            if got != job.ucrc:
                raise self.fail(
                    f"{job.where}: CRC mismatch (stored {job.ucrc:#010x}, computed "
                    f"{got:#010x}); the chunk is corrupt"
                )
        if job.fast and job.offsets and self.sink is not None:
            job.batches = self.gather(np.frombuffer(data, dtype=np.uint8), job.offsets, job.where)
        return data

    def finish(self, job: _ChunkJob, data: bytes | memoryview | None) -> None:
        """Scan or gather a chunk read whole, and count it and hand its batches on."""
        pos, offsets = job.pos, job.offsets
        self.pending_counts = job.counts
        self.chunk_pos = pos
        if data is None:
            self.commit_chunk(job.compression, [])
            return
        if not job.fast and len(data) < _SMALL_CHUNK:
            small = self.scan_small_chunk(data, pos)
            self.commit_chunk(job.compression, [])
            self.pending.extend(small)
            if len(self.pending) >= _STAGED:
                self.flush()
            return
        batches = job.batches
        if not job.fast:
            offsets = self.scan_chunk(data, pos)
            if offsets and self.sink is not None:
                batches = self.gather(np.frombuffer(data, dtype=np.uint8), offsets, job.where)
        self.commit_chunk(job.compression, batches, detach=job.usize >= _THREAD_MIN_BYTES)

    def commit_chunk(
        self, compression: str, batches: list[MessageBatch], detach: bool = False
    ) -> None:
        """Count a chunk read whole and hand its batches on (numbered in file order).

        ``detach``: the batches that wait to be merged with others are copied out of the chunk
        (a few biopsy events would otherwise keep a whole decompressed chunk alive).
        """
        self.chunk_starts.add(self.chunk_pos)
        self.out.chunk_count += 1
        name = compression or "none"
        self.out.compressions[name] = self.out.compressions.get(name, 0) + 1
        for cid, n, start, end in self.pending_counts:
            self.count(cid, n, start, end)
        self.pending_counts = []
        if not batches:
            return
        self.flush()  # messages before these in the file are numbered first
        base_order = self.total
        per_channel: dict[int, int] = {}
        widths: dict[int, set[int]] = {}
        for b in batches:
            per_channel[b.channel_id] = per_channel.get(b.channel_id, 0) + b.index.size
            widths.setdefault(b.channel_id, set()).add(b.data.shape[1])
        # a channel of one payload length, with enough messages in the chunk, goes to the sink
        # in the runs gather cut it into (views of the chunk), without merging
        direct = {c for c, k in per_channel.items() if k >= _STAGED_BELOW and len(widths[c]) == 1}
        for b in batches:
            base = self.channel_index.get(b.channel_id, 0)
            placed = MessageBatch(
                channel_id=b.channel_id,
                index=base + b.index,
                order=base_order + b.order,
                sequence=b.sequence,
                log_time=b.log_time,
                publish_time=b.publish_time,
                data=b.data,
            )
            if self.sink is not None and (b.index.size >= _STAGED_BELOW or b.channel_id in direct):
                self.sink(placed)  # big enough for the decoders: no merging copy
            elif detach:
                copies = {f: getattr(b, f).copy() for f in _BATCH_VIEWS}
                self.staged.append(replace(placed, **copies))
            else:
                self.staged.append(placed)
        for cid, k in per_channel.items():
            self.channel_index[cid] = self.channel_index.get(cid, 0) + k
        self.total += sum(per_channel.values())
        self.n_staged += sum(per_channel.values())
        if self.n_staged >= _STAGED or len(self.staged) >= 256:
            self.emit_staged()

    def emit_staged(self) -> None:
        """Hand the staged batches to the sink, merged by channel and payload length (many
        small chunks make a few batches: the decoders' cost is per batch, not per chunk)."""
        staged, self.staged, self.n_staged = self.staged, [], 0
        if not staged or self.sink is None:
            return
        groups: dict[tuple[int, int], list[MessageBatch]] = {}
        for b in staged:
            groups.setdefault((b.channel_id, b.data.shape[1]), []).append(b)
        for (cid, _), bs in groups.items():
            if len(bs) == 1:
                self.sink(bs[0])
                continue
            self.sink(
                MessageBatch(
                    channel_id=cid,
                    index=np.concatenate([b.index for b in bs]),
                    order=np.concatenate([b.order for b in bs]),
                    sequence=np.concatenate([b.sequence for b in bs]),
                    log_time=np.concatenate([b.log_time for b in bs]),
                    publish_time=np.concatenate([b.publish_time for b in bs]),
                    data=np.concatenate([b.data for b in bs]),
                )
            )

    def scan_chunk(self, data: bytes | memoryview, pos: int) -> dict[int, npt.NDArray[np.uint64]]:
        """Scan a chunk's records (vectorised): returns the wanted messages' offsets."""
        where = f"chunk at offset {pos}"
        buf = np.frombuffer(data, dtype=np.uint8)
        starts = _record_starts(data, self.path, where)
        if starts.size == 0:
            return {}
        ops = buf[starts]
        is_msg = ops == Op.MESSAGE
        msg_at = starts[is_msg]
        short = _u64_at(buf, msg_at + 1) < _MSG_FIXED
        if short.any():
            at = int(msg_at[np.argmax(short)])
            raise self.fail(f"{where}: message record at {at} is too short")
        # the few other records a chunk holds (schemas, channels), in order, in Python; other
        # opcodes are skipped (MCAP readers ignore the records they do not know)
        other = starts[np.isin(ops, _PARSED_OPS)]
        if other.size > _MAX_PARSED_RECORDS:
            raise self.fail(
                f"{where}: {other.size:,} schema, channel or other non-message records, more "
                f"than {_MAX_PARSED_RECORDS:,}; the chunk is corrupt"
            )
        known = set(self.out.channels)
        defined: dict[int, int] = {}
        for at in other.tolist():
            op = int(buf[at])
            (n,) = struct.unpack_from("<Q", data, at + 1)
            self.record(op, bytes(data[at + 9 : at + 9 + n]), at, f" in the {where}")
            if op == Op.CHANNEL:
                for cid in self.out.channels.keys() - known - defined.keys():
                    defined[cid] = at
        if msg_at.size == 0:
            return {}
        cids = _u16_at(buf, msg_at + 9)
        logs = _u64_at(buf, msg_at + 15)
        found: dict[int, npt.NDArray[np.uint64]] = {}
        first_bad: int | None = None
        for cid in np.unique(cids).tolist():
            sel = np.flatnonzero(cids == cid)
            if cid not in known:
                since = defined.get(cid)
                early = sel if since is None else sel[msg_at[sel] < since]
                if early.size:
                    at0 = int(msg_at[early[0]])
                    first_bad = at0 if first_bad is None else min(first_bad, at0)
                    continue
            found[cid] = msg_at[sel].astype(np.uint64)
            t = logs[sel]
            self.pending_counts.append((cid, sel.size, int(t.min()), int(t.max())))
        if first_bad is not None:
            cid = int(cids[np.searchsorted(msg_at, first_bad)])
            raise self.fail(
                f"{where}: message on channel {cid}, which has no Channel record before it"
            )
        return {cid: off for cid, off in found.items() if self.wanted(cid)}

    def scan_small_chunk(
        self, data: bytes | memoryview, pos: int
    ) -> list[tuple[int, int, int, int, bytes]]:
        """:meth:`scan_chunk` of a chunk of a few records, in a Python loop (numpy's per-call
        overhead would dominate: a file of many tiny chunks); returns the wanted messages as
        top-level messages are kept, ``(channel, sequence, log, publish, payload)``."""
        found: list[tuple[int, int, int, int, bytes]] = []
        times: dict[int, list[int]] = {}
        at = 0
        size = len(data)
        unpack = struct.unpack_from
        while at < size:
            if at + 9 > size:
                raise self.fail(
                    f"chunk at offset {pos}: a record header is cut off at "
                    f"{at}; the chunk is corrupt"
                )
            op = data[at]
            (n,) = unpack("<Q", data, at + 1)
            if n > size - at - 9:
                raise self.fail(
                    f"chunk at offset {pos}: the record at {at} claims {n} bytes, "
                    f"{size - at - 9} remain; the chunk is corrupt"
                )
            if op == Op.MESSAGE:
                if n < _MSG_FIXED:
                    raise self.fail(f"chunk at offset {pos}: message record at {at} is too short")
                cid, log = unpack("<H", data, at + 9)[0], unpack("<Q", data, at + 15)[0]
                if cid not in self.out.channels:
                    raise self.fail(
                        f"chunk at offset {pos}: message on channel {cid}, which "
                        "has no Channel record before it"
                    )
                times.setdefault(cid, []).append(log)
                if self.wanted(cid):
                    seq, pub = unpack("<I", data, at + 11)[0], unpack("<Q", data, at + 23)[0]
                    found.append((cid, seq, log, pub, bytes(data[at + 31 : at + 9 + n])))
            elif op in _TOP_LEVEL_OPS:
                self.record(
                    op, bytes(data[at + 9 : at + 9 + n]), at, f" in the chunk at offset {pos}"
                )
            at += 9 + n
        for cid, t in times.items():
            self.pending_counts.append((cid, len(t), min(t), max(t)))
        return found

    def gather(
        self, buf: npt.NDArray[np.uint8], offsets: dict[int, npt.NDArray[np.uint64]], where: str
    ) -> list[MessageBatch]:
        """The wanted messages of one chunk as batches (index and order counted in the chunk)."""
        size = buf.shape[0]
        all_off = np.concatenate(list(offsets.values()))
        rank = np.arange(all_off.size, dtype=np.int64)
        if len(offsets) > 1:  # file order across channels
            rank[np.argsort(all_off, kind="stable")] = rank.copy()
        k0 = 0
        out: list[MessageBatch] = []
        for cid, off_all in offsets.items():
            k = off_all.size
            ranks_all = rank[k0 : k0 + k]
            k0 += k
            if int(off_all[-1]) + _MSG_HEAD_SIZE > size:
                raise self.fail(f"{where}: a message index points past the end of the chunk")
            # runs at a constant stride are views of the chunk; one gathered copy otherwise
            runs = _stride_runs(off_all.astype(np.int64), _RUN_LEAST) or [slice(None)]
            hdrs = [
                rows_at(buf, off_all[r].astype(np.intp), _MSG_HEAD_SIZE).view(_MSG_HEAD)[:, 0]
                for r in runs
            ]
            if any((h["op"] != Op.MESSAGE).any() or (h["ch"] != cid).any() for h in hdrs):
                raise self.fail(
                    f"{where}: the message index of channel {cid} points at a "
                    "record that is not one of its messages; the file is corrupt"
                )
            plens = [h["len"].astype(np.int64) - _MSG_FIXED for h in hdrs]
            for r, plen in zip(runs, plens, strict=True):
                if (plen < 0).any() or (
                    off_all[r].astype(np.int64) + 9 + plen + _MSG_FIXED > size
                ).any():
                    raise self.fail(f"{where}: a message record runs past the end of the chunk")
            index_all = np.arange(k, dtype=np.int64)
            for r, hdr, plen in zip(runs, hdrs, plens, strict=True):
                off, index, ranks = off_all[r], index_all[r], ranks_all[r]
                uniform = bool((plen == plen[0]).all())
                lengths = [int(plen[0])] if uniform else np.unique(plen).tolist()
                for length in lengths:
                    sel = slice(None) if uniform else np.flatnonzero(plen == length)
                    starts = off[sel].astype(np.intp) + _MSG_HEAD_SIZE
                    data = rows_at(buf, starts, length)
                    h = hdr[sel]
                    out.append(
                        MessageBatch(
                            channel_id=cid,
                            index=index[sel],
                            order=ranks[sel],
                            sequence=h["seq"],  # views of the chunk, like the payloads
                            log_time=h["log"],
                            publish_time=h["pub"],
                            data=data,
                        )
                    )
        return out
