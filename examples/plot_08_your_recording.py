"""
Your lab's recording, step by step
==================================

A recording from a lab is rarely in this toolkit's own layout: a ROS 1 bag of ``/tf`` from a
tracker or a robot driver, or a joint log of an arm, with no biopsy events. Both go through the
same commands. Here the bag is written with rosbags' own writer (as ``rosbag record`` would),
the tool pivoting about a point 150 mm beyond its frame's origin, then

1. ``analyze`` reads it as a lab recording (one note says so) and gives the fulcrum;
2. ``report`` turns the folder into a report (HTML, figures, tables);
3. a joint log of a published arm (the Franka Panda of example-robot-data, vendored in
   ``tests/data/robots/``) goes through ``analyze --robot`` with its URDF.

The commands are run in-process here; in a shell they are ``fulcrum-analysis analyze ...``.
"""

import contextlib
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation

from fulcrum_analysis.cli import app
from fulcrum_analysis.io import LoadOptions, read_session
from fulcrum_analysis.io.robot import load_chain
from fulcrum_analysis.report import figures

workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
rng = np.random.default_rng(8)


def run(*args):
    """Run one command as the shell would, printing it and what it prints (notes included)."""
    print("$ fulcrum-analysis", " ".join(str(a) for a in args))
    with contextlib.redirect_stderr(sys.stdout):
        try:
            app([str(a) for a in args], prog_name="fulcrum-analysis", standalone_mode=False)
        except SystemExit as stop:  # pragma: no cover - a failing command
            print("exit", stop.code)


# %%
# The recording: ``/tf_static`` (world -> camera) once, ``/tf`` (camera -> probe) at 50 Hz for
# 12 s; the probe's +z is the instrument axis, swept about the pivot (40, 120, 80) mm in
# ``world`` and slid along it. Nothing else: no events, no metadata.
ts = get_typestore(Stores.ROS2_HUMBLE)  # the message types; written as ROS 1 below
TF = "tf2_msgs/msg/TFMessage"
Transform, Stamped = (
    ts.types["geometry_msgs/msg/Transform"],
    ts.types["geometry_msgs/msg/TransformStamped"],
)
Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
Vec, Quat = ts.types["geometry_msgs/msg/Vector3"], ts.types["geometry_msgs/msg/Quaternion"]


def tf_message(ns, parent, child, rotation, position_m):
    x, y, z, w = rotation.as_quat()
    header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=parent)
    tr = Transform(translation=Vec(*position_m), rotation=Quat(x=x, y=y, z=z, w=w))
    return ros1(ts.types[TF](transforms=[Stamped(header=header, child_frame_id=child,
                                                 transform=tr)]), TF)  # fmt: skip


def ros1(msg, kind):
    """A message in ROS 1 serialisation, as a ROS 1 bag holds it."""
    return ts.cdr_to_ros1(ts.serialize_cdr(msg, kind), kind)


pivot = np.array([40.0, 120.0, 80.0])
n = 600
t = np.arange(n) / 50.0
stamps = 1_700_000_000 * 10**9 + np.arange(n, dtype=np.int64) * 20_000_000
probe_rot = Rotation.from_rotvec(
    np.column_stack([0.3 * np.sin(0.9 * t), 0.25 * np.cos(0.6 * t), 0.2 * np.sin(0.4 * t)])
) * Rotation.from_euler("x", 180, degrees=True)  # pointing down
depth = 150.0 + 15.0 * np.sin(0.5 * t)  # probe origin to pivot, mm
origin = pivot - probe_rot.apply([0.0, 0.0, 1.0]) * depth[:, None]
origin += rng.normal(scale=0.15, size=origin.shape)  # tracker noise
camera_rot = Rotation.from_euler("xyz", [10, -20, 35], degrees=True)
camera_pos = np.array([0.3, -0.2, 1.1])  # m
rel_rot = camera_rot.inv() * probe_rot
rel_pos = camera_rot.inv().apply(origin / 1000.0 - camera_pos)

recordings = workdir / "recordings"
recordings.mkdir()
bag = recordings / "pivot-trial.bag"
with Writer(bag) as writer:
    static = writer.add_connection("/tf_static", TF, typestore=ts, latching=1)
    dynamic = writer.add_connection("/tf", TF, typestore=ts)
    writer.write(static, int(stamps[0]), tf_message(int(stamps[0]), "world", "camera",
                                                    camera_rot, camera_pos))  # fmt: skip
    for i, ns in enumerate(stamps.tolist()):
        writer.write(dynamic, ns, tf_message(ns, "camera", "probe", rel_rot[i], rel_pos[i]))

# %%
# Step 1: what is in it, then the fulcrum (``--json`` also writes it as a document).
# ``--pose-frames`` names the chain of transforms to compose (world -> camera -> probe),
# ``--probe-length-mm`` where the tip is on the axis.
run("info", bag)
frames = ["--pose-frames", "world", "probe", "--probe-length-mm", "250"]
doc_path = workdir / "pivot-trial.json"
run("analyze", bag, *frames, "--json", doc_path)
doc = json.loads(doc_path.read_text())
print("source:", doc["source"], "| A =", np.round(doc["fulcrum_mm"], 2), "mm | planted", pivot)

# %%
# Step 2: the report of the folder (the same options apply to every recording in it).
report = workdir / "report"
run("report", recordings, "-o", report, "--workers", "1", *frames)
print(sorted(p.name for p in report.iterdir()))

# %%
# The probe axes of the recording, and the fulcrum found.
session = read_session(bag, options=LoadOptions(pose_frames=("world", "probe"),
                                                probe_length_mm=250.0))  # fmt: skip
fig = figures.probe_axes_figure(
    session.wrist_mm, session.axis, np.full(session.n_samples, 250.0),
    np.asarray(doc["fulcrum_mm"]), title="a ROS 1 /tf recording without events",
)  # fmt: skip

# %%
# Step 3: a joint log and the robot model. The Panda's seven joint angles are logged as
# ``sensor_msgs/JointState`` on ``/joint_states``; its URDF (from example-robot-data, meshes not
# needed) gives the tool pose by forward kinematics. Here the hand pivots about (463, 0, 463) mm
# in ``panda_link0``: the angles are solved for by damped least squares.
# the repository's folder: this script's (run as a file) or one above the working directory
# (sphinx-gallery runs it in examples/ without __file__)
here = Path(globals().get("__file__", Path.cwd() / "x")).resolve().parent
root = next(p for p in (here, *here.parents) if (p / "tests" / "data" / "robots").is_dir())
urdf = root / "tests" / "data" / "robots" / "panda.urdf"
chain = load_chain(urdf, "panda_link0", "panda_hand_tcp")
target_pivot = np.array([463.0, 0.0, 463.0])
m = 300
s = np.linspace(0.0, 2.0 * np.pi, m)
d = np.column_stack([0.25 * np.sin(s), 0.2 * np.sin(2.0 * s + 0.5), -np.ones(m)])
d /= np.linalg.norm(d, axis=1)[:, None]
target = target_pivot + (60.0 + 20.0 * np.sin(3.0 * s))[:, None] * d
q = np.tile([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785], (m, 1))


def residual(q):
    frame = chain.forward(q)
    return np.concatenate([frame.position_mm - target, 100.0 * (frame.rotation[:, :, 2] - d)], 1)


for _ in range(30):  # damped least squares, all samples at once
    r = residual(q)
    jac = np.stack([(residual(q + h) - residual(q - h)) / 2e-6 for h in 1e-6 * np.eye(7)], 2)
    jjt = jac @ jac.transpose(0, 2, 1) + 1e-6 * np.eye(6)
    q -= (jac.transpose(0, 2, 1) @ np.linalg.solve(jjt, r[:, :, None]))[:, :, 0]

JointState = ts.types["sensor_msgs/msg/JointState"]
log = workdir / "panda-joints.bag"
with Writer(log) as writer:
    conn = writer.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
    for ns, row in zip(stamps[:m].tolist(), q, strict=True):
        header = Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
        msg = JointState(header=header, name=list(chain.joint_names), position=row,
                         velocity=np.zeros(0), effort=np.zeros(0))  # fmt: skip
        writer.write(conn, ns, ros1(msg, "sensor_msgs/msg/JointState"))

robot = ["--robot", urdf, "--base-link", "panda_link0", "--probe-link", "panda_hand_tcp",
         "--wrist-link", "panda_link8"]  # fmt: skip
run("analyze", log, *robot)
