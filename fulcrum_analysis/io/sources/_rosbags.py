"""What the two rosbags sources share: rosbags' errors as one-liners, and reading by rosbags.

rosbag2 folders (:mod:`._rosbag2`) and ROS 1 bags (:mod:`._ros1`) are opened by the raw readers
of ``rosbags`` (bytes per message; the only per-message Python work is collecting them). Each
container reads its payloads in bulk where it can (:meth:`_RosbagsSource._bulk`); otherwise
rosbags' own iteration is collected here into batches of equal length.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from fulcrum_analysis.errors import CorruptFileError, FulcrumAnalysisError, MissingFileError
from fulcrum_analysis.io.sources._protocol import (
    ProgressCallback,
    RawBatch,
    SinkFn,
    SourceScan,
    Topic,
    WantedFn,
)

#: Payloads of a rosbags source are handed on in batches of at most this many messages per
#: topic (peak memory: the bytes objects of one batch).
_BATCH = 1 << 16


@contextmanager
def _rosbags_errors(path: str, what: str) -> Iterator[None]:
    """Errors of rosbags (and of sqlite, yaml, lz4, zstd under it) as one-line errors."""
    try:
        yield
    except FulcrumAnalysisError:
        raise
    except FileNotFoundError as err:
        raise MissingFileError("does not exist", path=path) from err
    except Exception as err:  # rosbags' own errors and whatever its storage layers let through
        lines = str(err).strip().splitlines()
        text = lines[0] if lines else type(err).__name__
        raise CorruptFileError(f"not a readable {what}: {text}", path=path) from err


class _RosbagsSource:
    """Shared reading of the rosbags readers: bytes per message, gathered into batches."""

    #: What the container is, for ``info`` (a rosbag2 folder says its storage once opened).
    kind = ""
    #: The container in rosbags' errors: ``not a readable {what}: ...``.
    what = ""

    def __init__(self, path: str) -> None:
        self.path = path
        with _rosbags_errors(path, self.what):
            self.reader = self._open(Path(path))
            self.reader.open()

    @classmethod
    def open(cls, path: str, *, salvage: bool = False) -> _RosbagsSource:
        """Open ``path`` (a bag has no salvaging read: ``salvage`` is ignored)."""
        return cls(path)

    def __enter__(self) -> _RosbagsSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _open(self, path: Path) -> Any:
        raise NotImplementedError

    def close(self) -> None:
        with _rosbags_errors(self.path, self.what):
            self.reader.close()

    def known_topics(self) -> dict[int, Topic]:
        raise NotImplementedError  # each container's: the counts and encodings are its own

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        topics = self.known_topics()
        conns = [c for c in self.reader.connections if wanted(topics[c.id])]
        total = sum(topics[c.id].count or 0 for c in conns)
        bulk = False
        if conns:
            with _rosbags_errors(self.path, self.what):
                bulk = self._bulk(conns, sink)
        if conns and not bulk:
            pending: dict[int, tuple[list[bytes], list[int]]] = {c.id: ([], []) for c in conns}
            done = dict.fromkeys(pending, 0)
            seen = 0
            with _rosbags_errors(self.path, self.what):
                for conn, log_time, raw in self.reader.messages(connections=conns):
                    data, times = pending[conn.id]
                    data.append(raw)
                    times.append(log_time)
                    if len(data) >= _BATCH:
                        done[conn.id] = _flush(conn.id, data, times, done[conn.id], sink)
                        seen += _BATCH
                        if progress is not None:
                            progress(seen, total)
            for cid, (data, times) in pending.items():
                done[cid] = _flush(cid, data, times, done[cid], sink)
        if progress is not None:
            progress(total, total)
        return SourceScan(topics, [], has_metadata=False)

    def _bulk(self, conns: list[Any], sink: SinkFn) -> bool:
        """Read the payloads of ``conns`` without rosbags' per-message iteration, if this
        container allows it (False: use :meth:`read`'s generic path)."""
        return False


def _flush(
    cid: int, data: Sequence[bytes], times: Sequence[int] | np.ndarray, start: int, sink: SinkFn
) -> int:
    """Hand ``data`` on as batches of equal length; empty the lists; the next message index."""
    n = len(data)
    if not n:
        return start
    lengths = np.fromiter(map(len, data), dtype=np.int64, count=n)
    log = np.array(times, dtype=np.int64)
    index = np.arange(start, start + n, dtype=np.int64)
    for size in np.unique(lengths).tolist():
        if lengths[0] == size and (lengths == size).all():
            rows = np.frombuffer(b"".join(data), dtype=np.uint8).reshape(n, size)
            sink(RawBatch(cid, index, log, rows))
            break
        sel = np.flatnonzero(lengths == size)
        joined = b"".join([data[i] for i in sel.tolist()])
        rows = np.frombuffer(joined, dtype=np.uint8).reshape(sel.size, size)
        sink(RawBatch(cid, index[sel], log[sel], rows))
    if isinstance(data, list) and isinstance(times, list):
        data.clear()
        times.clear()
    return start + n
