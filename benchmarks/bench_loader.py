"""Benchmark of the session loader against mcap_ros2's decoder on the same file.

Run: ``python benchmarks/bench_loader.py [--messages 1000000] [--compression zstd]``

Builds a session of N pose samples (plus the tip topic and 12 biopsy events) with our writer in
a temporary directory, then times

1. ``fulcrum_analysis.io.read_session`` (vectorised), and
2. ``mcap.reader.make_reader(f, decoder_factories=[mcap_ros2.decoder.DecoderFactory()])``
   ``.iter_decoded_messages(topics=["/probe/pose"])``, collecting every pose into numpy arrays
   (measured at ~48 k msg/s on 100,000 poses when the project started),

and prints both times, their ratio (target >= 20x), and the peak memory of ``read_session``
(tracemalloc) against the size of the arrays it returns (target < 3x).

It also prints the loader against its floor: reading the file and decompressing its chunks, one
after the other in one thread (:func:`floor`), which any reader of the file pays at least once
(target: ``read_session`` within 2x of it; ``read_session`` decompresses on worker threads,
so its CPU time, every thread's and the calling thread's, is printed too, and the part of it
that constructing the :class:`Session` costs). The machine's load average is printed with it: on a
shared machine, compare the ratios of one run, not times across runs.
"""

from __future__ import annotations

import argparse
import os
import struct
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from fulcrum_analysis.io import quaternion_to_axis, read_session, write_session
from fulcrum_analysis.io.mcap import DECOMPRESSION_THREADS as threads
from fulcrum_analysis.session import BiopsyEvent, Session
from fulcrum_analysis.sites import SYSTEMATIC_SITES


def build_session(n: int, seed: int = 0) -> Session:
    """A synthetic session of n samples at 500 Hz (probe pivoting about a point)."""
    rng = np.random.default_rng(seed)
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 2_000_000
    t = np.arange(n) / 500.0
    fulcrum = np.array([0.0, 400.0, 0.0])
    axis = np.stack([0.2 * np.sin(0.3 * t), np.ones(n), 0.2 * np.cos(0.2 * t)], axis=1)
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = fulcrum - 150.0 * axis + rng.normal(scale=0.5, size=(n, 3))
    tip = wrist + 300.0 * axis + rng.normal(scale=0.5, size=(n, 3))
    idx = np.linspace(n // 20, n - 1 - n // 20, 12).astype(int)
    events = tuple(
        BiopsyEvent(int(stamp[i]), s) for i, s in zip(idx, SYSTEMATIC_SITES, strict=True)
    )
    meta = {"patient_id": "BENCH", "source": "synthetic", "probe_length_m": "0.3"}
    return Session(stamp, wrist, axis, tip, events=events, metadata=meta)


def floor(path: Path) -> int:
    """Read the file and decompress every chunk, in one thread; returns the bytes inflated."""
    from fulcrum_analysis.io.mcap import decompress as _decompress

    data = path.read_bytes()
    view = memoryview(data)
    pos, total = 8, 0
    while pos + 9 <= len(data):
        op, n = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:  # a Chunk: start, end, uncompressed size, crc, compression, records
            body = pos + 9
            usize = struct.unpack_from("<Q", data, body + 16)[0]
            (k,) = struct.unpack_from("<I", data, body + 28)
            compression = bytes(view[body + 32 : body + 32 + k]).decode()
            at = body + 32 + k
            (clen,) = struct.unpack_from("<Q", data, at)
            total += len(_decompress(compression, view[at + 8 : at + 8 + clen], usize, "", ""))
        elif op in (0x0F, 0x02):  # DataEnd, Footer
            break
        pos += 9 + n
    return total


def baseline(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mcap_ros2: decode every pose message into Python objects, then into arrays."""
    stamps, pos, quat = [], [], []
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/probe/pose"]):
            st = msg.header.stamp
            stamps.append(st.sec * 1_000_000_000 + st.nanosec)
            p, o = msg.pose.position, msg.pose.orientation
            pos.append((p.x, p.y, p.z))
            quat.append((o.x, o.y, o.z, o.w))
    return np.array(stamps, dtype=np.int64), np.array(pos), np.array(quat)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--messages",
        type=int,
        default=1_000_000,
        help="pose messages in the file (default 1,000,000)",
    )
    parser.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    args = parser.parse_args()
    n = args.messages
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        session = build_session(n)
        t0 = time.perf_counter()
        write_session(session, path, compression=args.compression)
        t_write = time.perf_counter() - t0
        del session
        size_mb = path.stat().st_size / 1e6
        print(
            f"file: {n:,} pose + {n:,} tip messages, {args.compression}, {size_mb:.1f} MB, "
            f"written in {t_write:.2f} s"
        )

        read_session(path)  # warm the page cache and the imports
        times, cpus, mains = [], [], []
        for _ in range(3):
            t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
            s = read_session(path)
            times.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)  # every thread's
            mains.append(time.thread_time() - m0)  # this thread's: the rest is the workers'
        t_ours, c_ours = sorted(times)[1], sorted(cpus)[1]  # the medians of 3 runs
        m_ours = sorted(mains)[1]
        checks = []
        for _ in range(3):  # what Session() itself costs (its copies and checks)
            t0 = time.perf_counter()
            Session(s.stamp_ns, s.wrist_mm, s.axis, s.tip_mm, s.events, dict(s.metadata))
            checks.append(time.perf_counter() - t0)
        t_session = sorted(checks)[1]
        floors = []
        for _ in range(3):
            t0 = time.perf_counter()
            floor(path)
            floors.append(time.perf_counter() - t0)
        t_floor = sorted(floors)[1]

        tracemalloc.start()
        s2 = read_session(path)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        returned = s2.stamp_ns.nbytes + s2.wrist_mm.nbytes + s2.axis.nbytes + s2.tip_mm.nbytes
        del s2

        t0 = time.perf_counter()
        stamps, pos, quat = baseline(path)
        t_base = time.perf_counter() - t0
        assert np.array_equal(stamps, s.stamp_ns)
        assert np.allclose(pos * 1000.0, s.wrist_mm, atol=1e-9, rtol=0)
        assert np.allclose(quaternion_to_axis(quat), s.axis, atol=1e-12, rtol=0)

    print(
        f"read_session (median of 3):           {t_ours:6.3f} s  ({n / t_ours / 1e6:.2f} M pose "
        f"msg/s, tip and events read too; {c_ours:.3f} s CPU on {threads} decompression "
        "threads)"
    )
    print(f"  of which Session() (checks, no copy): {t_session:6.3f} s")
    print(
        f"  CPU of the calling thread:           {m_ours:6.3f} s  (the wall time when the "
        f"workers have cores of their own: {m_ours / t_floor:.2f}x the floor)"
    )
    print(
        f"mcap_ros2 DecoderFactory (pose only): {t_base:6.3f} s  ({n / t_base / 1e3:.1f} k msg/s)"
    )
    print(
        f"floor: read + decompress, 1 thread:   {t_floor:6.3f} s  (read_session = "
        f"{t_ours / t_floor:.2f}x the floor, target <= 2x)"
    )
    print(f"speed-up: {t_base / t_ours:.1f}x (target >= 20x)")
    print(f"load average (1, 5, 15 min): {', '.join(f'{x:.1f}' for x in os.getloadavg())} "
          f"on {os.cpu_count()} CPUs")  # fmt: skip
    print(
        f"peak memory of read_session: {peak / 1e6:.1f} MB for {returned / 1e6:.1f} MB of "
        f"returned arrays = {peak / returned:.2f}x (target < 3x)"
    )


if __name__ == "__main__":
    main()
