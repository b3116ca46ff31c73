"""What a ROS 1 bag must hold before any of it is believed: its chunks, their sizes, its types.

rosbags' reader believes the bag header's ``chunk_count`` (and reads that many chunk infos),
inflates each chunk whatever it says about its size, and decodes a connection by its type's
name whatever its ``md5sum`` says. Here the records between the bag header and the index are
walked once (one seek a record: a chunk and its index records), so that

* every chunk in the file is one the index lists (a forged or damaged ``chunk_count`` hides
  the last chunks: fewer samples, another fulcrum, lost biopsy events, and not a word),
* the chunks' declared uncompressed sizes stay within the file-relative budget of the MCAP
  reader (:data:`~fulcrum_analysis.io.mcap.MAX_COMPRESSION_RATIO`), checked before anything
  is inflated, and each chunk inflates to its declared size and not one byte more,

and each connection the loaders decode has the md5sum of the layout its type name says.
"""

from __future__ import annotations

import bz2
import contextlib
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io._cdr import type_key
from fulcrum_analysis.io._schemas import ROS1_MD5SUMS
from fulcrum_analysis.io.mcap import DECOMPRESSION_ALLOWANCE, MAX_COMPRESSION_RATIO, decompress

__all__ = ["ChunkHead", "check_md5sums", "inflate", "walk_chunks"]

_MAGIC = b"#ROSBAG V2.0\n"
_OP_INDEX_DATA, _OP_CHUNK = 4, 5


@dataclass(frozen=True)
class ChunkHead:
    """One chunk record as the file holds it: where, its compression, its declared size."""

    pos: int
    compression: str
    size: int
    data_pos: int
    data_size: int


def _fields(raw: bytes, where: str, path: str) -> dict[str, bytes]:
    """The ``name=value`` fields of a record header."""
    out: dict[str, bytes] = {}
    at = 0
    while at < len(raw):
        if at + 4 > len(raw):
            raise CorruptFileError(f"{where}: its header ends inside a field length", path=path)
        (n,) = struct.unpack_from("<I", raw, at)
        field = raw[at + 4 : at + 4 + n]
        name, eq, value = field.partition(b"=")
        if len(field) != n or not eq:
            raise CorruptFileError(f"{where}: its header holds a malformed field", path=path)
        out[name.decode("latin-1")] = value
        at += 4 + n
    return out


def _record(f: BinaryIO, pos: int, end: int, path: str) -> tuple[dict[str, bytes], int, int]:
    """The header fields of the record at ``pos``, where its data starts and its size; the
    record must end by ``end``."""
    where = f"the record at byte {pos}"
    f.seek(pos)
    head = f.read(4)
    if len(head) < 4 or pos + 8 + struct.unpack("<I", head)[0] > end:
        raise CorruptFileError(f"{where} runs past byte {end}", path=path)
    (hlen,) = struct.unpack("<I", head)
    fields = _fields(f.read(hlen), where, path)
    (dlen,) = struct.unpack("<I", f.read(4))
    data_pos = pos + 8 + hlen
    if data_pos + dlen > end:
        raise CorruptFileError(f"{where} runs past byte {end}", path=path)
    return fields, data_pos, dlen


def _u(fields: dict[str, bytes], name: str, size: int, where: str, path: str) -> int:
    value = fields.get(name)
    if value is None or len(value) != size:
        raise CorruptFileError(f"{where}: no {size}-byte field {name!r}", path=path)
    return int.from_bytes(value, "little")


def walk_chunks(path: str, listed: list[int], file: BinaryIO | None = None) -> list[ChunkHead]:
    """Every chunk record between the bag header and the index, in file order.

    ``listed``: the chunk positions the index lists (rosbags' ``chunk_infos``). The records
    before the index must be chunks and their index records, end to end, and every chunk must
    be one the index lists; the chunks must declare in all no more uncompressed bytes than the
    MCAP reader allows a file of this size.
    """
    size = Path(path).stat().st_size
    # ``file``: the bag reader's open file (the bag is opened once: its digest comes from it)
    with open(path, "rb") if file is None else contextlib.nullcontext(file) as f:
        f.seek(0)
        if f.read(len(_MAGIC)) != _MAGIC:
            raise CorruptFileError("not a ROS 1 bag of version 2.0 (no #ROSBAG V2.0)", path=path)
        fields, data_pos, dlen = _record(f, len(_MAGIC), size, path)
        where = "the bag header"
        index_pos = _u(fields, "index_pos", 8, where, path)
        chunk_count = _u(fields, "chunk_count", 4, where, path)
        if not data_pos + dlen <= index_pos <= size:
            raise CorruptFileError(
                f"the bag header's index_pos {index_pos} is outside the file's {size} bytes",
                path=path,
            )
        chunks: list[ChunkHead] = []
        pos = data_pos + dlen
        while pos < index_pos:
            fields, data_pos, dlen = _record(f, pos, index_pos, path)
            op = fields.get("op", b"")
            if op == bytes([_OP_CHUNK]):
                compression = fields.get("compression", b"").decode("latin-1")
                usize = _u(fields, "size", 4, f"the chunk at byte {pos}", path)
                chunks.append(ChunkHead(pos, compression, usize, data_pos, dlen))
            elif op != bytes([_OP_INDEX_DATA]):
                raise CorruptFileError(
                    f"the record at byte {pos} (op {op.hex() or 'missing'}) is neither a chunk "
                    "nor a chunk's index: the records before the index do not tile the file",
                    path=path,
                )
            pos = data_pos + dlen
    found = [c.pos for c in chunks]
    if sorted(found) != sorted(listed):
        unread = sorted(set(found) - set(listed))
        missing = sorted(set(listed) - set(found))
        detail = (
            f"{len(unread)} of them ({', '.join(map(str, unread[:3]))}"
            f"{', ...' if len(unread) > 3 else ''}) would go unread"
            if unread
            else f"it lists a chunk at byte {missing[0]} that is not a chunk record"
        )
        raise CorruptFileError(
            f"holds {len(found)} chunks before its index at byte {index_pos}, but its header "
            f"(chunk_count {chunk_count}) and index list {len(listed)}: {detail}; the header or "
            "the index is damaged or forged, refused rather than read in part",
            path=path,
        )
    budget = MAX_COMPRESSION_RATIO * size + DECOMPRESSION_ALLOWANCE
    declared = 0
    for c in chunks:
        if c.compression in ("", "none"):
            if c.size != c.data_size:
                raise CorruptFileError(
                    f"the chunk at byte {c.pos}: uncompressed, declares {c.size} bytes and holds "
                    f"{c.data_size}; the file is corrupt",
                    path=path,
                )
            continue
        declared += c.size
        if declared > budget:
            raise CorruptFileError(
                f"the chunk at byte {c.pos}: declares {c.size:,} bytes uncompressed from "
                f"{c.data_size:,} bytes of {c.compression}; with the chunks before it the file "
                f"would inflate to more than {MAX_COMPRESSION_RATIO} times its {size:,} bytes "
                f"(+{DECOMPRESSION_ALLOWANCE >> 20} MiB): refused unread as a likely "
                "decompression bomb",
                path=path,
            )
    return chunks


def inflate(head: ChunkHead, data: bytes, path: str) -> bytes | memoryview:
    """The chunk's records: ``data`` decompressed into at most its declared size."""
    where = f"the chunk at byte {head.pos}"
    if head.compression in ("", "none"):
        return data
    if head.compression != "bz2":
        return decompress(head.compression, data, head.size, path, where)
    try:
        out = bz2.BZ2Decompressor().decompress(data, max_length=head.size + 1)
    except (OSError, ValueError, EOFError) as err:
        raise CorruptFileError(
            f"{where}: bz2 data does not decompress ({err}); the file is corrupt", path=path
        ) from err
    if len(out) > head.size:
        raise CorruptFileError(
            f"{where}: bz2 data decompresses to more than the {head.size:,} bytes the chunk "
            "header declares; refused unread (a decompression bomb or a corrupt file)",
            path=path,
        )
    if len(out) != head.size:
        raise CorruptFileError(
            f"{where}: decompressed to {len(out)} bytes, the chunk header says {head.size}; "
            "the file is corrupt",
            path=path,
        )
    return out


def check_md5sums(connections: list[Any], path: str) -> None:
    """Refuse a connection of a known type whose md5sum is not one of that type's layouts.

    The md5sum is the hash of the message definition the recorder had: another one under a
    known name (a ``PoseStamped`` with ``w`` first) would be decoded by the name, into wrong
    numbers. ``*`` (any type) is accepted, as ROS 1 does.
    """
    for conn in connections:
        known = ROS1_MD5SUMS.get(type_key(conn.msgtype))
        digest = str(conn.digest)
        if known is None or digest == "*" or digest in known:
            continue
        raise CorruptFileError(
            f"topic {conn.topic}: its connection's md5sum {digest} is not that of "
            f"{conn.msgtype} ({' or '.join(sorted(known))}): its message definition describes "
            "another layout than the type's name; refusing to decode it by the name",
            path=path,
        )
