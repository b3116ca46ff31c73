"""The SHA-256 of a recording from the bytes its reader reads (one pass over the file).

``with hashing(path) as h: ...read the file...; h.hexdigest()``: the MCAP reader that opens
``path`` inside the block reads it through a :class:`HashingFile`, which feeds every byte read in
file order to the digest (the footer and summary, read first, are held until the walk of the
data section reaches them). :meth:`Hashing.hexdigest` then reads only what the reader did not
(the rest of a file refused half way); a recording no MCAP reader opened (a bag, a folder, a
CSV file) is hashed on its own, as :func:`~fulcrum_analysis.report.patient.file_sha256` does.
"""

from __future__ import annotations

import contextvars
import hashlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import BinaryIO

__all__ = ["HashingFile", "Hashing", "hashing", "hashing_file_for"]

_BLOCK = 1 << 20


class HashingFile:
    """A binary file read through: every byte read is hashed once, in file order."""

    def __init__(self, f: BinaryIO) -> None:
        self._f = f
        self._digest = hashlib.sha256()
        self._pos = 0
        self._done = 0  # bytes [0, _done) are in the digest
        self._held: dict[int, bytes] = {}  # bytes read ahead of _done, by offset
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

    def read_all(self) -> bytes:
        """The whole file, hashed on the way (bytes already read are not read again)."""
        size = os.fstat(self._f.fileno()).st_size
        parts = []
        pos = 0
        held = dict(self._held)
        while pos < size:
            b = held.get(pos)
            if b is None:
                nxt = min([at for at in held if at > pos] or [size])
                b = os.pread(self._f.fileno(), nxt - pos, pos)
                if not b:
                    break
            parts.append(b)
            self._feed(pos, b)
            pos += len(b)
        return b"".join(parts)

    def _feed(self, pos: int, b: bytes) -> None:
        end = pos + len(b)
        if end <= self._done:
            return
        if pos > self._done:
            if len(self._held.get(pos, b"")) < len(b):
                self._held[pos] = b
            return
        self._digest.update(memoryview(b)[self._done - pos :])
        self._done = end
        while self._held:
            at = min(self._held)
            if at > self._done:
                break
            held = self._held.pop(at)
            if at + len(held) > self._done:
                self._digest.update(memoryview(held)[self._done - at :])
                self._done = at + len(held)

    def hexdigest(self) -> str:
        """The digest of the whole file: what was not read yet is read now (once)."""
        if self.finished is None:
            size = os.fstat(self._f.fileno()).st_size
            while self._done < size:
                gap_end = min([at for at in self._held if at > self._done] or [size])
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
            else:  # not read by an MCAP reader: hashed on its own
                from fulcrum_analysis.report.patient import file_sha256

                self._value = file_sha256(self.path)
        return self._value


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
