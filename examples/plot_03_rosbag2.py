"""
A rosbag2 recording analysed
============================

A lab recording is often a rosbag2 folder rather than a session file. Here a simulated session
is written as a rosbag2 folder (sqlite3 storage) with the ``rosbags`` package's own serialiser and
writer, the way a ROS 2 system would record it, with the probe pose on a topic of its own name.
The toolkit reads the folder directly: no conversion, the topic named by
:class:`~fulcrum_analysis.io.SessionTopics` (``--pose-topic`` on the command line), and the
patient id taken from the folder name (a bag has no metadata record).
"""

import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.io import SessionTopics, axis_to_quaternion, describe_file, read_session
from fulcrum_analysis.report import figures
from fulcrum_analysis.sim.cohort import simulate_cohort
from fulcrum_analysis.sim.procedure import ProcedureParams

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
(path,) = simulate_cohort(
    workdir / "sim",
    n_patients=1,
    seed=1,
    procedure=ProcedureParams(rate_hz=20.0, pace=0.3),
    executor=ThreadPoolExecutor(1),  # any concurrent.futures.Executor
)
sim = read_session(path)

# %%
# Write it as a ROS 2 system would: PoseStamped on /robot/tool_pose (metres), PointStamped on
# /probe/tip and one fulcrum_msgs/msg/BiopsyEvent per core
store = get_typestore(Stores.ROS2_HUMBLE)
store.register(
    get_types_from_msg(
        "builtin_interfaces/Time stamp\nstring site\n", "fulcrum_msgs/msg/BiopsyEvent"
    )
)
T = store.types


def header(ns):
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
        frame_id="robot_base",
    )


def point(p):
    return T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2])


bag = workdir / "patient-07-bag"
quats = axis_to_quaternion(sim.axis)
with Writer(bag, version=9) as writer:
    pose = writer.add_connection(
        "/robot/tool_pose", "geometry_msgs/msg/PoseStamped", typestore=store
    )
    tip = writer.add_connection("/probe/tip", "geometry_msgs/msg/PointStamped", typestore=store)
    event = writer.add_connection("/biopsy/events", "fulcrum_msgs/msg/BiopsyEvent", typestore=store)
    rows = zip(sim.stamp_ns.tolist(), (sim.wrist_mm / 1e3).tolist(), quats.tolist(),
               (sim.tip_mm / 1e3).tolist(), strict=True)  # fmt: skip
    for ns, w, q, t in rows:
        msg = T["geometry_msgs/msg/PoseStamped"](
            header=header(ns),
            pose=T["geometry_msgs/msg/Pose"](
                position=point(w), orientation=T["geometry_msgs/msg/Quaternion"](*q)
            ),
        )
        writer.write(pose, ns, store.serialize_cdr(msg, msg.__msgtype__))
        msg = T["geometry_msgs/msg/PointStamped"](header=header(ns), point=point(t))
        writer.write(tip, ns, store.serialize_cdr(msg, msg.__msgtype__))
    for e in sim.events:
        msg = T["fulcrum_msgs/msg/BiopsyEvent"](stamp=header(e.stamp_ns).stamp, site=e.site)
        writer.write(event, e.stamp_ns, store.serialize_cdr(msg, msg.__msgtype__))

# %%
# What is in the folder (``fulcrum-analysis info patient-07-bag``)
info = describe_file(bag)
for channel in info.channels:
    print(f"{channel.topic:20s} {channel.schema_name:32s} {channel.message_count} messages")

# %%
# Read and analyse it: the same numbers as the session file it was made from
session = read_session(bag, topics=SessionTopics(pose="/robot/tool_pose"))
analysis = analyze_session(session)
print(session.patient_id, "A =", np.round(analysis.fit.fulcrum_mm, 2), "mm")
print(f"mean |eps| {analysis.mean_error_norm_mm:.3f} mm "
      f"(session file: {analyze_session(sim).mean_error_norm_mm:.3f} mm)")  # fmt: skip
fig = figures.site_errors_figure(analysis.sites_frame(), title=f"{session.patient_id} (rosbag2)")
