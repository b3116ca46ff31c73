"""The SHA-256 of a recording from the bytes its reader reads (one pass over the file).

``with hashing(path) as h: ...read the file...; h.hexdigest()``: the reader that opens ``path``
inside the block (the MCAP reader, the ROS 1 bag reader, the CSV and PLUS readers, through
:func:`hashing_file_for` / :func:`open_hashed`) reads it through a :class:`HashingFile`, which
feeds every byte read in file order to the digest (what is read ahead, such as an MCAP footer
and summary or a bag's index, is held until the digest reaches it). :meth:`Hashing.hexdigest`
then reads only what the reader did not (the rest of a file refused half way, the image data of
a PLUS file); a recording no reader of ours opened (a rosbag2 folder: SQLite and rosbags read
its files) is hashed on its own, by :func:`file_sha256`.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import heapq
import mmap
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

__all__ = [
    "Hashing",
    "HashingFile",
    "file_sha256",
    "hashing",
    "hashing_file_for",
    "open_hashed",
    "read_hashed",
]

_BLOCK = 1 << 20


class HashingFile:
    """A binary file read through: every byte read is hashed once, in file order."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self._digest = hashlib.sha256()
        self._pos = 0
        self._done = 0  # bytes [0, _done) are in the digest
        # bytes read ahead of _done: a heap of (offset, -length, bytes)
        self._held: list[tuple[int, int, bytes]] = []
        self.finished: str | None = None

    def fileno(self) -> int:
        return self._f.fileno()

    def seek(self, pos: int, whence: int = 0) -> int:
        self._pos = self._f.seek(pos, whence)
        return self._pos

    def tell(self) -> int:
        return self._pos

    def read(self, n: int = -1) -> bytes:
        pos = self._pos
        b = self._f.read(n)
        self._pos = pos + len(b)
        if b:
            self._feed(pos, b)
        return b

    def feed_mapped(self, mapped: mmap.mmap) -> None:
        """Hash the file from a read-only mapping of all of it (what a walk over the mapping
        reads: nothing is read twice, nothing is copied into memory)."""
        self._feed(0, mapped)

    def readline(self, limit: int = -1) -> bytes:
        pos = self._pos
        b = self._f.readline(limit)
        self._pos = pos + len(b)
        if b:
            self._feed(pos, b)
        return b

    def __enter__(self) -> HashingFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _feed(self, pos: int, b: bytes | mmap.mmap) -> None:
        end = pos + len(b)
        if end <= self._done:
            return
        if pos > self._done:  # read ahead of the digest: held until the digest reaches it
            assert isinstance(b, bytes)  # a mapping starts at 0: never ahead
            heapq.heappush(self._held, (pos, -len(b), b))
            return
        self._digest.update(memoryview(b)[self._done - pos :])
        self._done = end
        while self._held and self._held[0][0] <= self._done:
            at, _, held = heapq.heappop(self._held)
            if at + len(held) > self._done:
                self._digest.update(memoryview(held)[self._done - at :])
                self._done = at + len(held)

    def hexdigest(self) -> str:
        """The digest of the whole file: what was not read yet is read now (once)."""
        if self.finished is None:
            size = os.fstat(self._f.fileno()).st_size
            while self._done < size:
                gap_end = self._held[0][0] if self._held else size
                while self._done < gap_end:
                    b = os.pread(self._f.fileno(), min(_BLOCK, gap_end - self._done), self._done)
                    if not b:
                        break
                    self._feed(self._done, b)
                if self._done < gap_end:
                    break  # the file shrank under us: the digest of what is there
            self.finished = self._digest.hexdigest()
            self._held.clear()
        return self.finished

    def close(self) -> None:
        """Close the file, the digest completed first (what the reader did not read, read now)."""
        if not self._f.closed:
            with contextlib.suppress(OSError):
                self.hexdigest()
        self._f.close()

    @property
    def closed(self) -> bool:
        return self._f.closed


class Hashing:
    """The digest of one recording, collected while it is read (see :func:`hashing`)."""

    def __init__(self, path: str) -> None:
        self.path = os.path.realpath(path)
        self.file: HashingFile | None = None
        self._value: str | None = None

    def hexdigest(self) -> str:
        """SHA-256 of the file's bytes, 64 hex digits; raises OSError if it cannot be read."""
        if self._value is None:
            if self.file is not None:
                self._value = self.file.hexdigest()
            else:  # not read by a reader of ours (a rosbag2 folder): hashed on its own
                self._value = file_sha256(self.path)
        return self._value


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes, as 64 hex digits (read in 1 MiB blocks).

    A folder (a rosbag2 recording) hashes the names and bytes of its files, in name order.
    """
    digest = hashlib.sha256()
    p = Path(path)
    files = sorted(f for f in p.iterdir() if f.is_file()) if p.is_dir() else [p]
    for name in files:
        if p.is_dir():
            digest.update(name.name.encode("utf-8") + b"\x00")
        with open(name, "rb") as f:
            for block in iter(lambda: f.read(_BLOCK), b""):
                digest.update(block)
    return digest.hexdigest()


_current: contextvars.ContextVar[Hashing | None] = contextvars.ContextVar(
    "fulcrum_hashing", default=None
)


@contextmanager
def hashing(path: str | os.PathLike[str]) -> Iterator[Hashing]:
    """Collect the digest of ``path`` from the reads of the MCAP reader that opens it."""
    h = Hashing(os.fspath(path))
    token = _current.set(h)
    try:
        yield h
    finally:
        _current.reset(token)


def hashing_file_for(path: str, f: BinaryIO) -> BinaryIO | HashingFile:
    """``f``, read through a :class:`HashingFile` if a :func:`hashing` block wants ``path``'s
    digest and no reader has opened it yet in that block."""
    h = _current.get()
    if h is None or h.file is not None or os.path.realpath(path) != h.path:
        return f
    h.file = HashingFile(f)
    return h.file


def open_hashed(path: str | os.PathLike[str]) -> BinaryIO | HashingFile:
    """``open(path, "rb")``, read through the digest of a :func:`hashing` block that wants it."""
    spath = os.fspath(path)
    return hashing_file_for(spath, open(spath, "rb"))


def read_hashed(path: str | os.PathLike[str]) -> bytes:
    """The whole file in one read, hashed on the way if a :func:`hashing` block wants it."""
    with open_hashed(path) as f:
        return f.read()
