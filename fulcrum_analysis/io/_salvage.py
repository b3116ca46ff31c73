"""What a salvaging read recovered of a damaged recording, in the session's terms.

The container reader says what it found in chunks, channels and messages
(:class:`~fulcrum_analysis.io.mcap.McapSalvage`); this module says it in pose samples and
biopsy events (:class:`~fulcrum_analysis.session.SalvageReport`), the terms a user reads.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fulcrum_analysis.io import _cdr
from fulcrum_analysis.io._format import SessionTopics
from fulcrum_analysis.io._mapping import Streams
from fulcrum_analysis.io.sources import McapSource, Source
from fulcrum_analysis.session import EVENT_GAP_MIN_S, EVENT_GAP_PERIODS, SalvageReport, Session

__all__ = ["keep_what_pairs", "with_salvage_report"]


def keep_what_pairs(streams: Streams) -> None:
    """Trim the recovered streams (in place) to what still makes samples and cores.

    A lost chunk takes the poses and tips of its time span, but its edges rarely fall between
    a pose and its tip: only the stamps both streams recovered are kept (one for one, as the
    session format pairs them). A biopsy event whose poses were lost has no pose to analyse
    and is left out (the report counts it as lost) rather than refusing the whole session.
    """
    pose, tip = streams.pose, streams.tip
    if pose is not None and tip is not None and pose.stamp_ns.shape != tip.stamp_ns.shape:
        common, ip, it = np.intersect1d(pose.stamp_ns, tip.stamp_ns, return_indices=True)
        streams.pose = dataclasses.replace(
            pose,
            stamp_ns=pose.stamp_ns[ip],
            position_m=pose.position_m[ip],
            orientation_xyzw=pose.orientation_xyzw[ip],
        )
        streams.tip = dataclasses.replace(tip, stamp_ns=common, point_m=tip.point_m[it])
    pose = streams.pose
    if pose is None or not streams.events or pose.stamp_ns.size == 0:
        return
    stamp = np.sort(pose.stamp_ns)
    period_s = float(np.median(np.diff(stamp))) * 1e-9 if stamp.size > 1 else 0.0
    limit_ns = max(EVENT_GAP_PERIODS * period_s, EVENT_GAP_MIN_S) * 1e9
    kept = []
    for index, block in streams.events:
        ev = block.stamp_ns
        right = np.clip(np.searchsorted(stamp, ev), 0, stamp.size - 1)
        left = np.clip(right - 1, 0, stamp.size - 1)
        gap = np.minimum(np.abs(stamp[right] - ev), np.abs(stamp[left] - ev))
        ok = gap <= limit_ns
        sites = tuple(site for site, keep in zip(block.sites, ok.tolist(), strict=True) if keep)
        kept.append((index[ok], _cdr.DecodedEvents(ev[ok], sites)))
    streams.events = kept


def with_salvage_report(session: Session, source: Source, topics: SessionTopics) -> Session:
    """``session`` with :attr:`Session.salvage` saying what the salvaging read recovered.

    Parameters
    ----------
    session
        The session built from what was recovered.
    source
        The source it was read from, after reading (MCAP: its salvage record; bags are read
        whole or refused by their readers, and the session is returned as it is).
    topics
        The topic names of the pose and the events streams.
    """
    sv = source.salvage if isinstance(source, McapSource) else None
    if sv is None or not isinstance(source, McapSource):
        return session
    listed: dict[str, int] | None = None
    if sv.listed_counts is not None:
        chans = source.reader.channels
        listed = {chans[c].topic: n for c, n in sv.listed_counts.items() if c in chans}
    report = SalvageReport(
        damage=sv.damage,
        chunks_read=sv.chunks_read,
        chunks_lost=len(sv.lost_chunks),
        chunks_listed=sv.chunks_listed,
        samples=session.n_samples,
        samples_listed=None if listed is None else listed.get(topics.pose),
        events=len(session.events),
        events_listed=None if listed is None else listed.get(topics.events),
        start_ns=session.start_ns,
        end_ns=int(session.stamp_ns[-1]),
        lost_ns=tuple(
            (c.start_ns, c.end_ns)
            for c in sv.lost_chunks
            if c.start_ns is not None and c.end_ns is not None
        ),
        bytes_skipped=sv.bytes_skipped,
    )
    return dataclasses.replace(session, salvage=report)
