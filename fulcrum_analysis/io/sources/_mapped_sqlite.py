"""SQLite reading a rosbag2 database from a read-only mapping of it (one pass, issue 23).

rosbags opens a sqlite3 storage with apsw, and SQLite reads the file itself, page by page in
b-tree order, outside Python: a file opened and read again by our digest. Here the file is
opened once and mapped (:func:`map_database`), the report's digest is taken from that mapping
(``io/_digest.HashingFolder``), and SQLite reads its pages from the same mapping through a small
VFS of ours (:data:`VFS_NAME`): the file is read once, and nothing of it is copied into memory
(a page SQLite asks for is a slice of the mapping). A file that is not registered (opened by
rosbags' own code, or one that could not be mapped) is read by SQLite's default VFS, as before.
"""

from __future__ import annotations

import mmap
import os
import threading
from typing import Any

__all__ = ["VFS_NAME", "map_database", "unmap_database"]

#: The name of the VFS that serves the mapped databases.
VFS_NAME = "fulcrum-mapped"

_lock = threading.Lock()
_mapped: dict[str, mmap.mmap] = {}  # the name SQLite opens -> its mapping
_vfs: Any = None


def map_database(name: str) -> mmap.mmap | None:
    """Map the database file ``name`` (as SQLite will be asked to open it) and serve it
    from the mapping; None (SQLite reads the file itself) if it is empty, not a regular file,
    cannot be opened or is mapped already."""
    if not os.path.isfile(name):  # (a FIFO would block the open)
        return None
    try:
        with open(name, "rb") as f:
            if os.fstat(f.fileno()).st_size == 0:
                return None
            m = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):
        return None
    with _lock:
        if name in _mapped:  # the same file open twice at once: the second read by SQLite
            m.close()
            return None
        _register()
        _mapped[name] = m
    return m


def unmap_database(name: str, m: mmap.mmap) -> None:
    """Stop serving ``name`` and close its mapping (once SQLite has closed the file)."""
    with _lock:
        if _mapped.get(name) is m:
            del _mapped[name]
    m.close()


def _register() -> None:
    """Register the VFS with SQLite, once (under ``_lock``)."""
    global _vfs
    if _vfs is not None:
        return
    import apsw

    class MappedFile(apsw.VFSFile):
        """A read-only database file served from its mapping (SQLite never writes to an
        immutable database: no locks, no journal)."""

        def __init__(self, m: mmap.mmap) -> None:  # the base VFS opens nothing
            self.m = m

        def xRead(self, amount: int, offset: int) -> bytes:
            return self.m[offset : offset + amount]  # short at the end: SQLite zero-fills

        def xFileSize(self) -> int:
            return len(self.m)

        def xClose(self) -> None:
            pass

        def xLock(self, level: int) -> None:
            pass

        def xUnlock(self, level: int) -> None:
            pass

        def xCheckReservedLock(self) -> bool:
            return False

        def xFileControl(self, op: int, ptr: int) -> bool:
            return False  # no file control is known here: SQLITE_NOTFOUND

        def xSectorSize(self) -> int:
            return 0

        def xDeviceCharacteristics(self) -> int:
            return 0

        def xSync(self, flags: int) -> None:
            pass

    class MappedVFS(apsw.VFS):
        """The default VFS, but for the files registered by :func:`map_database`."""

        def __init__(self) -> None:
            super().__init__(VFS_NAME, "")

        def xFullPathname(self, name: str) -> str:
            return name  # the name the file was registered under

        def xOpen(self, name: Any, flags: list[int]) -> Any:
            key = name.filename() if isinstance(name, apsw.URIFilename) else name
            m = _mapped.get(key) if isinstance(key, str) else None
            if m is None:
                return super().xOpen(name, flags)
            return MappedFile(m)

    _vfs = MappedVFS()
