"""What every source is: the :class:`Source` protocol and the records it hands on.

A source knows its topics (name, message type, serialisation, count) and hands the payloads of
the topics the caller wants to a sink as :class:`RawBatch` objects: ``(k, P)`` byte arrays of
equal-length payloads with their place among the topic's messages and their log times. It
decodes nothing (that is the codec's step, :data:`fulcrum_analysis.io._cdr.CODECS`) and checks
nothing but its container (the rest is the mapping's step, :mod:`fulcrum_analysis.io._mapping`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

__all__ = [
    "ProgressCallback",
    "RawBatch",
    "SinkFn",
    "Source",
    "SourceScan",
    "Topic",
    "WantedFn",
]

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class Topic:
    """One topic (an MCAP channel, a rosbag connection).

    Attributes
    ----------
    id : int
        Channel or connection id.
    topic : str
        Topic name.
    type_name : str
        Message type as recorded (``pkg/msg/Type`` or ROS 1 ``pkg/Type``); empty if none.
    encoding : str
        Serialisation of the payloads: ``cdr``, ``ros1``, or whatever the file says.
    count : int or None
        Messages on the topic, if the container says before reading.
    metadata : mapping of str to str
        Channel metadata (MCAP).
    """

    id: int
    topic: str
    type_name: str
    encoding: str
    count: int | None = None
    metadata: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class RawBatch:
    """Payloads of one topic with one length.

    Attributes
    ----------
    topic_id : int
        The :attr:`Topic.id`.
    index : (k,) int64
        Position of each message among the topic's messages, in file order.
    log_time : (k,) int64
        Log (receive) times, ns.
    data : (k, P) uint8
        Payloads.
    """

    topic_id: int
    index: npt.NDArray[np.int64]
    log_time: npt.NDArray[np.int64]
    data: npt.NDArray[np.uint8]


@dataclass
class SourceScan:
    """What reading a source found besides the payloads.

    Attributes
    ----------
    topics : dict of int to Topic
        Every topic of the recording.
    metadata : list of (str, dict)
        Metadata records (MCAP), in file order.
    has_metadata : bool
        Whether the container can hold our metadata record at all (MCAP: yes; bags: no).
    """

    topics: dict[int, Topic]
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    has_metadata: bool = True


WantedFn = Callable[[Topic], bool]
SinkFn = Callable[[RawBatch], None]


class Source(Protocol):
    """A recording opened for reading, and a context manager that closes it.

    Each container's source class (the values of :data:`~fulcrum_analysis.io.sources.SOURCES`)
    says which paths it reads (:meth:`recognises`) and opens one (:meth:`open`); the opened
    source lists its topics and hands their payloads on.
    """

    #: What the container is, for ``info``: ``mcap``, ``rosbag2 (sqlite3)``, ...
    kind: str
    #: The recording, as given.
    path: str

    @classmethod
    def recognises(cls, path: Path) -> bool:
        """Whether ``path`` is a recording of this container (by its kind and name only)."""
        ...

    @classmethod
    def open(cls, path: str, *, salvage: bool = False) -> Source:
        """Open ``path``; ``salvage``: read what a damaged file still holds, where the
        container allows it (MCAP: its complete chunks), else read it as it is."""
        ...

    def __enter__(self) -> Source: ...

    def __exit__(self, *exc: object) -> None: ...

    def close(self) -> None:
        """Release the file."""
        ...

    def known_topics(self) -> dict[int, Topic] | None:
        """The topics, if known before reading (a summary or an index); None otherwise."""
        ...

    def read(
        self, wanted: WantedFn, sink: SinkFn, *, progress: ProgressCallback | None = None
    ) -> SourceScan:
        """Hand the payloads of every topic ``wanted`` says yes to to ``sink``, in file order.

        Parameters
        ----------
        wanted
            Called once per topic, before any of its payloads.
        sink
            Called with the :class:`RawBatch` objects of the wanted topics.
        progress
            Called with (work done, work in total) in the source's own unit.
        """
        ...
