"""Atomic outputs: everything the toolkit writes goes to a temporary name beside its target and is
renamed into place only when complete, so an interrupted run never leaves a half-written file
(docs/design/conventions.md, Reliability).

Like :mod:`fulcrum_analysis.errors` this module is below every layer and imports nothing of the
package. Temporary files made by :mod:`tempfile` are private (mode 0600); the finished file gets
the mode a plain ``open(path, "w")`` would have given it (0666 less the umask), so reports and
sessions stay readable by colleagues as any other file.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks, runs into one directory are not serialised
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "MANIFEST_NAME",
    "atomic_path",
    "locked_beside",
    "read_manifest",
    "remove_leftovers",
    "remove_partial_files",
    "replace_directory",
    "staged_directory",
    "work_directory",
    "write_bytes_atomic",
    "write_text_atomic",
]

#: The file of a staged directory that lists every file the toolkit wrote there, one a line.
MANIFEST_NAME = ".fulcrum-analysis-files"
#: How long a run waits for another run that writes the same directory before it gives up, s.
LOCK_WAIT_S = 60.0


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


@contextmanager
def staged_directory(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty directory beside ``target``; when the block succeeds it replaces ``target``.

    While the block runs, a lock beside ``target`` (``.NAME.lock``) makes another run that
    writes ``target`` wait (two runs into one directory are serialised, the later one wins).
    Holding it, the leftovers of an interrupted run are removed first (:func:`remove_leftovers`).
    The finished directory holds :data:`MANIFEST_NAME`, the list of the files written there.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    with locked_beside(target):
        remove_leftovers(target)
        stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
        try:
            yield stage
            files = sorted(p.relative_to(stage).as_posix() for p in stage.rglob("*")
                           if not p.is_dir())  # fmt: skip
            (stage / MANIFEST_NAME).write_text("".join(f"{f}\n" for f in files), encoding="utf-8")
            replace_directory(stage, target)
        finally:
            shutil.rmtree(stage, ignore_errors=True)


def read_manifest(directory: str | os.PathLike[str]) -> set[str] | None:
    """The files that :func:`staged_directory` wrote into ``directory`` (None: no manifest)."""
    try:
        text = (Path(directory) / MANIFEST_NAME).read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    return {*text.splitlines(), MANIFEST_NAME}


def remove_leftovers(target: str | os.PathLike[str]) -> list[Path]:
    """Remove what an interrupted :func:`staged_directory` left beside ``target``; return it.

    Only our own temporary names are touched: ``.NAME.tmp-XXXXXXXX`` (a stage never swapped in)
    and ``.NAME.old-XXXXXXXX`` (the earlier ``target`` moved aside). If the run was cut between
    the two renames of the swap, ``target`` is missing and the earlier one is put back first.
    Call it holding the lock, so as not to remove the stage of a run in progress.
    """
    target = Path(target)
    ours = re.compile(rf"\.{re.escape(target.name)}\.(tmp|old)-[a-z0-9_]{{8}}")
    removed = []
    for p in sorted(target.parent.iterdir()):
        match = ours.fullmatch(p.name)
        if match is None or p.is_symlink() or not p.is_dir():
            continue
        previous = p / "previous"
        if match[1] == "old" and previous.is_dir() and not os.path.lexists(target):
            os.replace(previous, target)
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


@contextmanager
def work_directory(target: str | os.PathLike[str], label: str) -> Iterator[Path]:
    """A private directory beside ``target`` for intermediate files, removed after the block.

    Its name, ``.NAME.LABEL-PID-XXXXXXXX``, carries the id of this process: the directories that
    a process that no longer runs left (killed, the machine stopped) are removed first, and those
    of a run in progress are not touched.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    theirs = re.compile(rf"\.{re.escape(target.name)}\.{re.escape(label)}-([0-9]+)-[a-z0-9_]{{8}}")
    for p in target.parent.iterdir():
        match = theirs.fullmatch(p.name)
        if match and p.is_dir() and not p.is_symlink() and not _running(int(match[1])):
            shutil.rmtree(p, ignore_errors=True)
    prefix = f".{target.name}.{label}-{os.getpid()}-"
    with tempfile.TemporaryDirectory(prefix=prefix, dir=target.parent) as work:
        yield Path(work)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process, or a system that cannot tell: it may run
        return True
    return True


def remove_partial_files(directory: str | os.PathLike[str], names: str) -> list[Path]:
    """Remove the temporaries that :func:`atomic_path` left in ``directory`` (its writer killed)
    for the files whose names match the regular expression ``names``; return them.

    Call it holding :func:`locked_beside` on ``directory``: a run in progress has its own.
    """
    ours = re.compile(rf"\.(?:{names})\.[a-z0-9_]{{8}}\.tmp")
    found = sorted(p for p in Path(directory).iterdir() if ours.fullmatch(p.name) and p.is_file())
    for p in found:
        p.unlink(missing_ok=True)
    return found


@contextmanager
def locked_beside(target: str | os.PathLike[str]) -> Iterator[None]:
    """Hold an exclusive lock on ``.NAME.lock`` beside ``target`` while the block runs.

    Another run that asks for it waits (at most :data:`LOCK_WAIT_S`, then a one-line
    ``BlockingIOError`` naming ``target``). The lock file is removed after.
    """
    target = Path(target)
    if fcntl is None:
        yield
        return
    lock = target.parent / f".{target.name}.lock"
    deadline = time.monotonic() + LOCK_WAIT_S
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            if time.monotonic() > deadline:
                raise BlockingIOError(
                    errno.EAGAIN,
                    f"another run is writing it (waited {LOCK_WAIT_S:g} s on {lock.name}); "
                    "run again once it has finished, or choose another output directory",
                    str(target),
                ) from None
            time.sleep(0.05)
            continue
        # the run we waited for removes the file as it ends: lock the file that is there now
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        lock.unlink(missing_ok=True)
        os.close(fd)
