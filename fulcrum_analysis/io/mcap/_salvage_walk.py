"""The chunk walk of a damaged MCAP file (``McapReader(..., salvage=True)``).

:class:`_SalvageWalk` is :class:`~._walk._Walk` with another :meth:`~_SalvageWalk.run`: every
complete, CRC-valid chunk and record is read, and what is not (a chunk cut off or damaged, bytes
no record could be framed in, chunks the summary lists and the data section never reached) is
described in a :class:`~fulcrum_analysis.io.mcap.McapSalvage` instead of refused. The chunks are
read one after the other in the reading thread.
"""

from __future__ import annotations

import contextlib
import mmap
import struct

import numpy as np

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io._digest import HashingFile
from fulcrum_analysis.io.mcap._parse import _next_chunk
from fulcrum_analysis.io.mcap._records import LostChunk, McapSalvage, McapScan, Op
from fulcrum_analysis.io.mcap._walk import _TOP_LEVEL_OPS, _Walk

__all__: list[str] = []


class _SalvageWalk(_Walk):
    """One pass over a damaged file's data section: what reads is kept, the rest described."""

    def run(self) -> McapScan:
        """:meth:`_Walk.run` for a damaged file: every complete, CRC-valid chunk and record is read,
        the rest is skipped and described (:class:`McapSalvage`); never raises for damage.

        The data section is mapped (not read into memory). Where the framing breaks (a cut, a
        byte missing or added), the walk resumes at the next offset that holds a plausible
        Chunk record; a DataEnd before the end of a data section bounded by a CRC-checked
        summary is stepped over.
        """
        r = self.opened
        for cid in list(self.out.channels):
            self.wanted(cid)
        damage = list(r.damage)
        lost: list[LostChunk] = []
        skipped = 0
        limit = r.data_end
        if limit <= 8:
            m: bytes | mmap.mmap = b""
        else:
            m = mmap.mmap(r.file.fileno(), 0, access=mmap.ACCESS_READ)
            if isinstance(r.file, HashingFile):  # the digest from the same mapping: read once
                r.file.feed_mapped(m)
        buf = np.frombuffer(m, dtype=np.uint8) if limit > 8 else np.zeros(0, np.uint8)
        try:
            pos = 8
            while pos < limit:
                if pos + 9 > limit:
                    damage.append(f"the data section ends inside a record header at offset {pos}")
                    skipped += limit - pos
                    break
                op = m[pos]
                (n,) = struct.unpack_from("<Q", m, pos + 1)
                if n > limit - pos - 9:
                    what = "is cut off" if op == Op.CHUNK else "runs past the data section"
                    damage.append(
                        f"the record at offset {pos} (opcode {op:#04x}) claims {n:,} bytes, "
                        f"{limit - pos - 9:,} remain: it {what}"
                    )
                    if op == Op.CHUNK:
                        lost.append(self._lost_chunk(m, pos, limit, "cut off"))
                    nxt = _next_chunk(buf, pos + 1, limit)
                    skipped += (nxt if nxt is not None else limit) - pos
                    if nxt is None:
                        break
                    pos = nxt
                    continue
                end = pos + 9 + n
                if op == Op.DATA_END:
                    if end < limit and r.summary_verified:
                        damage.append(
                            f"a DataEnd record at offset {pos} ends the data section "
                            f"{limit - end:,} bytes early; read on past it"
                        )
                        pos = end
                        continue
                    break
                body = bytes(m[pos + 9 : end])
                if op == Op.CHUNK:
                    try:
                        self.chunk(pos, body, {})
                    except CorruptFileError as err:
                        damage.append(err.message)
                        lost.append(self._lost_chunk(m, pos, limit, err.message))
                elif op in _TOP_LEVEL_OPS:
                    try:
                        self.record(op, body, pos)
                    except CorruptFileError as err:
                        damage.append(err.message)
                        skipped += 9 + n
                pos = end
            self.emit_staged()
            self.flush()
        finally:
            buf = np.zeros(0, np.uint8)  # drop the view before closing the map
            if not isinstance(m, bytes):
                with contextlib.suppress(BufferError):  # a view kept by a traceback: GC closes
                    m.close()
        if r.summary_verified or r.chunk_indexes:
            read = self.chunk_starts | {c.offset for c in lost}
            for ci in r.chunk_indexes:
                if ci.chunk_start_offset not in read:
                    lost.append(
                        LostChunk(
                            ci.chunk_start_offset, "not reached", ci.message_start_time,
                            ci.message_end_time,
                        )
                    )  # fmt: skip
        stats = r.statistics
        self.out.salvage = McapSalvage(
            damage=tuple(damage),
            chunks_read=self.out.chunk_count,
            lost_chunks=tuple(sorted(lost, key=lambda c: c.offset)),
            chunks_listed=len(r.chunk_indexes) if r.chunk_indexes else None,
            listed_counts=dict(stats.channel_message_counts) if stats is not None else None,
            bytes_skipped=skipped,
        )
        for cid in list(self.out.channels):
            self.wanted(cid)
        return self.out

    def _lost_chunk(self, m: bytes | mmap.mmap, pos: int, limit: int, reason: str) -> LostChunk:
        """A lost chunk, with the time range of its header if the header is there."""
        if pos + 9 + 16 <= limit:
            start, end = struct.unpack_from("<QQ", m, pos + 9)
            return LostChunk(pos, reason, int(start), int(end))
        return LostChunk(pos, reason)
