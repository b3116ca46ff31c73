"""Every message of an MCAP file as a Python object, through the toolkit's reader (test helper)."""

from __future__ import annotations

import os
from dataclasses import dataclass

from fulcrum_analysis.io.mcap import McapReader, MessageBatch


@dataclass(frozen=True)
class McapMessage:
    """One message as a Python object."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def read_messages(path: str | os.PathLike[str]) -> list[McapMessage]:
    """Every message of a file, in file order."""
    found: list[tuple[int, McapMessage]] = []

    def sink(b: MessageBatch) -> None:
        for i in range(b.index.size):
            found.append(
                (
                    int(b.order[i]),
                    McapMessage(
                        b.channel_id,
                        int(b.sequence[i]),
                        int(b.log_time[i]),
                        int(b.publish_time[i]),
                        bytes(b.data[i]),
                    ),
                )
            )

    with McapReader(path) as r:
        r.scan(lambda ch, schema: True, sink)
    found.sort(key=lambda t: t[0])
    return [m for _, m in found]
