"""What a rosbag2 folder claims, checked before it is believed (issue 22).

``metadata.yaml`` says how many messages each topic holds, which layout each type has (its
``type_description_hash``) and how the data files are compressed; the storage repeats the
message definitions (the sqlite3 ``message_definitions`` table, the mcap storage's schemas).
A count no data file could hold, a layout other than the type name's, or compressed data that
would inflate past the budget of the MCAP path are one-line refusals, before anything is
allocated, decoded or inflated.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

from fulcrum_analysis.errors import CorruptFileError
from fulcrum_analysis.io._cdr import type_key
from fulcrum_analysis.io._schemas import ROS2_TYPE_HASHES
from fulcrum_analysis.io.mcap import DECOMPRESSION_ALLOWANCE, MAX_COMPRESSION_RATIO

__all__ = [
    "check_inflated_size",
    "check_type_hashes",
    "checked_count",
    "inflation_budget",
    "stored_definitions",
]

#: The fewest payload bytes of a message of a type the loaders decode (a CDR header and at
#: least a stamp or a sequence length): a count beyond ``bytes // this`` is not a count.
_MIN_MESSAGE_BYTES = 8
#: Decompressed bytes read (and dropped) at a time while a compressed file is measured.
_BLOCK = 1 << 20


def inflation_budget(files: list[Path], compressed: bool) -> int:
    """The most bytes the data ``files`` may hold once inflated (MCAP's budget if compressed)."""
    size = sum(f.stat().st_size for f in files if f.is_file())
    return MAX_COMPRESSION_RATIO * size + DECOMPRESSION_ALLOWANCE if compressed else size


def checked_count(value: object, topic: str, metadata: Path, budget: int) -> int:
    """The ``message_count`` of a topic, refused unless a whole number its data can hold."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise CorruptFileError(
            f"topic {topic}: message_count {value!r} is not a number of messages (a whole "
            "number >= 0); the metadata is damaged",
            path=metadata,
        )
    if value > budget // _MIN_MESSAGE_BYTES:
        raise CorruptFileError(
            f"topic {topic}: message_count {value} is more than the folder's data files "
            f"({budget:,} bytes) can hold; the metadata is damaged or forged",
            path=metadata,
        )
    return value


def _definition_hash(name: str, text: str) -> str:
    """The RIHS01 hash of the ``.msg`` definition ``text`` of the type ``name`` ('' if rosbags
    cannot parse it: the definition cannot be judged)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    try:
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(text, name))
        return str(store.hash_rihs01(name))
    except Exception:  # rosbags' parse errors
        return ""


def stored_definitions(db: Any) -> dict[str, tuple[str, str]]:
    """``type -> (type hash, .msg text)`` of a rosbag2 sqlite3 file's ``message_definitions``
    table (rosbag2 >= Iron; {} in an older file without it)."""
    try:
        rows = list(
            db.execute(
                "SELECT topic_type, encoding, encoded_message_definition, type_description_hash "
                "FROM message_definitions"
            )
        )
    except Exception:  # no such table
        return {}
    return {
        str(name): (str(digest or ""), str(text) if encoding == "ros2msg" and text else "")
        for name, encoding, text, digest in rows
    }


def check_type_hashes(
    connections: list[Any], path: str | Path, stored: dict[str, tuple[str, str]] | None = None
) -> None:
    """Refuse a connection of a known type whose type hash (``metadata.yaml``, or the storage's
    ``stored`` one) or message definition (the mcap storage's schema, or ``stored``) describes
    another layout than the type name's.

    Decoded by its name, a ``PoseStamped`` with ``w`` first would give wrong numbers, as the
    ROS 1 md5sum check (:func:`fulcrum_analysis.io._ros1.check_md5sums`) says for ROS 1 bags.
    A connection without either (bags of ROS 2 Humble and earlier) is decoded by its name.
    """
    from rosbags.interfaces import MessageDefinitionFormat

    for conn in connections:
        known = ROS2_TYPE_HASHES.get(type_key(conn.msgtype))
        if known is None:
            continue
        in_storage = (stored or {}).get(conn.msgtype, ("", ""))
        for digest in (str(conn.digest or ""), in_storage[0]):
            if digest and digest != known:
                raise CorruptFileError(
                    f"topic {conn.topic}: its type_description_hash {digest} is not that of "
                    f"{conn.msgtype} ({known}): its message definition describes another "
                    "layout than the type's name; refusing to decode it by the name",
                    path=path,
                )
        msgdef = getattr(conn, "msgdef", None)
        text = in_storage[1]
        if msgdef is not None and msgdef.format == MessageDefinitionFormat.MSG and msgdef.data:
            text = msgdef.data
        defined = _definition_hash(conn.msgtype, text) if text else ""
        if defined and defined != known:
            raise CorruptFileError(
                f"topic {conn.topic}: its message definition in the storage (hash {defined}) "
                f"is not that of {conn.msgtype} ({known}): it describes another layout than "
                "the type's name; refusing to decode it by the name",
                path=path,
            )


def check_inflated_size(data: bytes | BinaryIO, left: int, where: Path, what: str) -> int:
    """The size of zstd ``data`` (bytes or a file) inflated, measured a block at a time
    (nothing kept); refused past ``left`` bytes (the rest of the folder's budget)."""
    import zstandard

    total = 0
    try:
        reader = zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True)
        while block := reader.read(min(_BLOCK, left - total + 1)):
            total += len(block)
            if total > left:
                break
    except zstandard.ZstdError as err:
        raise CorruptFileError(
            f"{what}: zstd data does not decompress ({err}); the file is corrupt", path=where
        ) from err
    if total > left:
        raise CorruptFileError(
            f"{what}: zstd data inflates to more than {MAX_COMPRESSION_RATIO} times the "
            f"folder's data files (+{DECOMPRESSION_ALLOWANCE >> 20} MiB); refused unread (a "
            "decompression bomb)",
            path=where,
        )
    return total
