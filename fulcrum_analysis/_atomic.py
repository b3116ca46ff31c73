"""Atomic outputs: everything the toolkit writes goes to a temporary name beside its target and is
renamed into place only when complete, so an interrupted run never leaves a half-written file
(DESIGN.md §7).

Like :mod:`fulcrum_analysis.errors` this module is below every layer and imports nothing of the
package. Temporary files made by :mod:`tempfile` are private (mode 0600); the finished file gets
the mode a plain ``open(path, "w")`` would have given it (0666 less the umask), so reports and
sessions stay readable by colleagues as any other file.
"""

from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "replace_directory", "write_bytes_atomic", "write_text_atomic"]


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success rename it to ``path``.

    The caller writes the whole output to the yielded path (by name: pandas, matplotlib and
    ``open`` all take one). If the block raises, the temporary file is removed and ``path`` is
    left as it was.
    """
    target = Path(path)
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file", str(target))
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as err:  # name the file the user asked for, not our temporary
        raise type(err)(err.errno, f"cannot write: {err.strerror}", str(target)) from err
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically; return the path."""
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
    return Path(path)


def replace_directory(stage: str | os.PathLike[str], target: str | os.PathLike[str]) -> Path:
    """Move the finished directory ``stage`` to ``target``, replacing an earlier ``target``.

    ``stage`` must be on the same file system as ``target`` (make it beside ``target``). The
    earlier ``target`` is moved aside first and put back if the rename fails, so at every moment
    ``target`` is either the old or the new directory, never a mixture. The directory gets the mode
    ``mkdir`` would have given it (``tempfile.mkdtemp`` makes it private).
    """
    stage, target = Path(stage), Path(target)
    os.chmod(stage, 0o777 & ~_umask())
    if not target.exists():
        os.replace(stage, target)
        return target
    aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
    try:
        os.replace(target, aside / "previous")
        try:
            os.replace(stage, target)
        except BaseException:
            os.replace(aside / "previous", target)
            raise
    finally:
        shutil.rmtree(aside, ignore_errors=True)
    return target
