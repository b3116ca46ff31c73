"""The MCAP source: any MCAP file (ours, rosbag2's, ``mcap_ros2``'s, ...), read by our reader.

The reader (:class:`~fulcrum_analysis.io.mcap.McapReader`) checks every CRC, inflates one chunk
at a time and hands on runs of payloads as views of the chunk; this module only turns its
channels into :class:`~._protocol.Topic` objects and its batches into
:class:`~._protocol.RawBatch` objects.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fulcrum_analysis.io.mcap import (
    McapChannel,
    McapReader,
    McapSalvage,
    McapScan,
    McapSchema,
    MessageBatch,
)
from fulcrum_analysis.io.sources._protocol import (
    ProgressCallback,
    RawBatch,
    SinkFn,
    SourceScan,
    Topic,
    WantedFn,
)

__all__ = ["McapSource"]


class McapSource:
    """An MCAP file (ours, rosbag2's, ``mcap_ros2``'s, ...), read by :class:`McapReader`."""

    kind = "mcap"

    def __init__(self, path: str, *, salvage: bool = False) -> None:
        self.path = path
        self.reader = McapReader(path, salvage=salvage)
        #: decompress and CRC-check every chunk as :meth:`read` walks the file (``validate``:
        #: the container checked in the pass that reads the session)
        self.check_chunks = False
        self.scan: McapScan | None = None  # the walk of :meth:`read`, once it completed

    @property
    def salvage(self) -> McapSalvage | None:
        """What a salvaging read found, once read."""
        return None if self.scan is None else self.scan.salvage

    @classmethod
    def recognises(cls, path: Path) -> bool:
        """Any path that is not a directory: the reader says clearly when it is not MCAP."""
        return not path.is_dir()

    @classmethod
    def open(cls, path: str, *, salvage: bool = False) -> McapSource:
        return cls(path, salvage=salvage)

    def __enter__(self) -> McapSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.reader.close()

    def _topic(self, ch: McapChannel, schema: McapSchema | None) -> Topic:
        return Topic(
            ch.id,
            ch.topic,
            schema.name if schema is not None else "",
            ch.message_encoding if schema is not None else "",
            self.reader.message_count_hint(ch.id),  # a forged 2**40 is no hint
            ch.metadata,
        )

    def known_topics(self) -> dict[int, Topic] | None:
        if not self.reader.channels:
            return None
        return {
            cid: self._topic(ch, self.reader.schemas.get(ch.schema_id))
            for cid, ch in self.reader.channels.items()
        }

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        def want(ch: McapChannel, schema: McapSchema | None) -> bool:
            return wanted(self._topic(ch, schema))

        def put(b: MessageBatch) -> None:
            sink(RawBatch(b.channel_id, b.index, b.log_time.astype(np.int64), b.data))

        scan = self.reader.scan(want, put, check_chunks=self.check_chunks, progress=progress)
        self.scan = scan
        topics = {
            cid: self._topic(ch, scan.schemas.get(ch.schema_id))
            for cid, ch in scan.channels.items()
        }
        return SourceScan(topics, list(scan.metadata))
