"""Benchmark of reading bags: our loader against rosbags' own per-message deserialisation.

Run: ``python benchmarks/bench_bags.py [--messages 1000000] [--baseline-messages 200000]``

Writes N ``geometry_msgs/msg/PoseStamped`` messages (plus 12 biopsy events) with rosbags' own
writers as a sqlite3 rosbag2 folder and as a ROS 1 bag in a temporary directory (payloads built
with numpy: this is not what is timed), then times

1. ``fulcrum_analysis.io.read_session`` (rosbags' raw reader hands the bytes, the codec table
   decodes them in bulk, the mapping checks them and builds the Session), and
2. rosbags' own way: ``reader.messages()`` and ``typestore.deserialize_cdr`` /
   ``deserialize_ros1`` per message, the poses collected into numpy arrays,

and prints both rates and their ratio (target >= 10x). Times are CPU time of this process
(``time.process_time``: both ways are single-threaded, and on a shared machine wall time
mostly measures the neighbours). The baseline runs on the first
``--baseline-messages`` messages and is extrapolated linearly to N (it is per-message work;
the output says when it was extrapolated).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Reader as Ros1Reader
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Reader as Rosbag2Reader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fulcrum_analysis.io import LoadOptions, axis_to_quaternion, read_session
from fulcrum_analysis.io._cdr import encode_biopsy_events, encode_pose_stamped
from fulcrum_analysis.sites import SYSTEMATIC_SITES

POSE = "geometry_msgs/msg/PoseStamped"
EVENT = "fulcrum_msgs/msg/BiopsyEvent"
FRAME = "robot_base"


def poses(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps (ns), positions (m) and quaternions of a probe pivoting about a point, 500 Hz."""
    rng = np.random.default_rng(seed)
    stamp = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 2_000_000
    t = np.arange(n) / 500.0
    axis = np.stack([0.2 * np.sin(0.3 * t), np.ones(n), 0.2 * np.cos(0.2 * t)], axis=1)
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = np.array([0.0, 0.4, 0.0]) - 0.15 * axis + rng.normal(scale=5e-4, size=(n, 3))
    return stamp, wrist, axis_to_quaternion(axis)


def ros1_pose_payloads(stamp: np.ndarray, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """ROS 1 PoseStamped payloads (seq, time, frame_id, 7 doubles; packed), as (n, P) bytes."""
    n = stamp.size
    frame = FRAME.encode()
    dt = np.dtype(
        [
            ("seq", "<u4"),
            ("sec", "<u4"),
            ("nsec", "<u4"),
            ("len", "<u4"),
            ("frame", f"S{len(frame)}"),
            ("v", "<f8", (7,)),
        ]
    )
    rec = np.zeros(n, dtype=dt)
    rec["seq"] = np.arange(n)
    rec["sec"] = stamp // 10**9
    rec["nsec"] = stamp % 10**9
    rec["len"] = len(frame)
    rec["frame"] = frame
    rec["v"] = np.concatenate([pos, quat], axis=1)
    return rec.view(np.uint8).reshape(n, dt.itemsize)


def typestore(ros1: bool):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    text = "time stamp\nstring site\n" if ros1 else "builtin_interfaces/Time stamp\nstring site\n"
    ts.register(get_types_from_msg(text, EVENT))
    return ts


def write(path: Path, kind: str, n: int) -> None:
    stamp, pos, quat = poses(n)
    idx = np.linspace(n // 20, n - 1 - n // 20, 12).astype(int)
    ev_stamp = stamp[idx].tolist()
    events = encode_biopsy_events(ev_stamp, list(SYSTEMATIC_SITES))
    if kind == "ros1":
        ts = typestore(True)
        rows = ros1_pose_payloads(stamp, pos, quat)
        ev_rows = [e[4:] for e in events]  # ROS 1 time is two uint32 too: the CDR body unpadded
        with Ros1Writer(path) as w:
            pc = w.add_connection("/probe/pose", POSE, typestore=ts)
            ec = w.add_connection("/biopsy/events", EVENT, typestore=ts)
            for ns, row in zip(stamp.tolist(), rows, strict=True):
                w.write(pc, ns, row.tobytes())
            for ns, raw in zip(ev_stamp, ev_rows, strict=True):
                w.write(ec, ns, raw)
        return
    ts = typestore(False)
    rows = encode_pose_stamped(stamp, pos, quat, FRAME)
    with Rosbag2Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        pc = w.add_connection("/probe/pose", POSE, typestore=ts)
        ec = w.add_connection("/biopsy/events", EVENT, typestore=ts)
        for ns, row in zip(stamp.tolist(), rows, strict=True):
            w.write(pc, ns, row.tobytes())
        for ns, raw in zip(ev_stamp, events, strict=True):
            w.write(ec, ns, raw)


def baseline(path: Path, kind: str, limit: int) -> tuple[float, int]:
    """rosbags: deserialise every pose message into a Python object, then into arrays."""
    ros1 = kind == "ros1"
    ts = typestore(ros1)
    deserialize = ts.deserialize_ros1 if ros1 else ts.deserialize_cdr
    stamps, vals = [], []
    start = time.process_time()
    reader = Ros1Reader(path) if ros1 else Rosbag2Reader(path)
    with reader:
        conns = [c for c in reader.connections if c.topic == "/probe/pose"]
        for _, _, raw in reader.messages(connections=conns):
            msg = deserialize(raw, POSE)
            st, p, o = msg.header.stamp, msg.pose.position, msg.pose.orientation
            stamps.append(st.sec * 1_000_000_000 + st.nanosec)
            vals.append((p.x, p.y, p.z, o.x, o.y, o.z, o.w))
            if len(stamps) >= limit:
                break
    np.array(stamps, dtype=np.int64), np.array(vals)
    return time.process_time() - start, len(stamps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=1_000_000)
    parser.add_argument("--baseline-messages", type=int, default=200_000)
    args = parser.parse_args()
    n = args.messages
    opts = LoadOptions(probe_length_mm=300.0)
    with tempfile.TemporaryDirectory() as tmp:
        for kind, name in (("sqlite3", "poses"), ("ros1", "poses.bag")):
            path = Path(tmp) / name
            t0 = time.process_time()
            write(path, kind, n)
            print(
                f"{kind}: {n:,} PoseStamped written by rosbags in {time.process_time() - t0:.1f} s"
            )
            times = []
            for _ in range(3):
                t0 = time.process_time()
                session = read_session(path, options=opts)
                times.append(time.process_time() - t0)
            assert session.n_samples == n
            ours = float(np.median(times))
            base_t, base_n = baseline(path, kind, min(n, args.baseline_messages))
            base = base_t * n / base_n
            note = "" if base_n == n else f" (measured on {base_n:,}, extrapolated to {n:,})"
            print(
                f"  read_session (median of 3):       {ours:.2f} s  ({n / ours / 1e3:.0f} k msg/s)"
            )
            print(
                f"  rosbags deserialise per message:  {base:.2f} s  "
                f"({base_n / base_t / 1e3:.0f} k msg/s){note}"
            )
            print(f"  speed-up: {base / ours:.1f}x (target >= 10x)")


if __name__ == "__main__":
    main()
