"""
A tracked tool: pivot calibration, then the fulcrum of a port
==============================================================

An optical tracker gives the pose of the marker frame on a tool, not of its tip. A lab first
calibrates the tip by pivoting the tool about a divot (pivot calibration: the tip offset in the
marker frame), then records the tool moved through a port. Both recordings are written here as
the PLUS toolkit writes them (sequence metafiles: a text header of per-frame
``Seq_Frame####_StylusToTrackerTransform`` lines, frames the tracker could not see flagged
``MISSING``), from a simulated tool whose tip lies 3 degrees off the marker frame's +y axis.

The toolkit reads the header's transforms (``--pose-transform StylusToTracker`` on the command
line) and, given the calibrated offset alone (``--tip-offset-mm``), fits the fulcrum on the
tool's own axis: on the port. Naming the nearest frame axis instead (``--probe-axis +y``) fits
lines that miss the shaft, and the fulcrum lands centimetres away.
"""

import tempfile
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fulcrum_analysis.analysis import analyze_session
from fulcrum_analysis.core.pivot import pivot_calibration_from_matrices
from fulcrum_analysis.io import LoadOptions, read_session
from fulcrum_analysis.report import figures

rng = np.random.default_rng(7)
workdir = Path(tempfile.mkdtemp(prefix="fulcrum-example-"))
# the tool: its tip 250 mm from the marker frame's origin, 3 degrees off its +y axis
TIP = 250.0 * np.array([np.sin(np.radians(3.0)), np.cos(np.radians(3.0)), 0.0])


def tool_poses(centre, n, spread, slide):
    """Tool-to-tracker matrices of a tool whose axis passes through ``centre`` (mm), tilted
    about it by ``spread`` rad and slid along it by up to ``slide`` mm, with 0.2 mm of noise."""
    tool_axis = TIP / np.linalg.norm(TIP)
    base = Rotation.align_vectors([[0.0, 0.0, -1.0]], [tool_axis])[0]  # the tool points down
    t = np.linspace(0.0, 2.0 * np.pi, n)
    tilt = Rotation.from_rotvec(np.column_stack([spread * np.sin(t), spread * np.cos(1.3 * t),
                                                 0.4 * np.sin(0.7 * t)]))  # fmt: skip
    rot = tilt * base
    depth = 250.0 - slide * (0.5 + 0.5 * np.sin(0.9 * t))  # marker origin to centre, mm
    origin = centre - rot.apply(tool_axis) * depth[:, None]
    m = np.zeros((n, 4, 4))
    m[:, :3, :3] = rot.as_matrix()
    m[:, :3, 3] = origin + rng.normal(scale=0.2, size=origin.shape)
    m[:, 3, 3] = 1.0
    return m


def write_plus(path, matrices, missing=()):
    """A PLUS sequence metafile of the poses (20 Hz), no image pixels."""
    lines = ["ObjectType = Image", "NDims = 3", f"DimSize = 0 0 {len(matrices)}",
             "ElementType = MET_UCHAR", "UltrasoundImageOrientation = NA"]  # fmt: skip
    for i, m in enumerate(matrices):
        f = f"Seq_Frame{i:04d}"
        lines.append(f"{f}_StylusToTrackerTransform = " + " ".join(f"{v:.6f}" for v in m.ravel()))
        lines.append(f"{f}_StylusToTrackerTransformStatus = {'MISSING' if i in missing else 'OK'}")
        lines.append(f"{f}_Timestamp = {i / 20.0:.3f}")
    lines.append("ElementDataFile = LOCAL")
    path.write_text("\n".join(lines) + "\n")
    return path


# %%
# Pivot calibration: the tip held in a divot at (40, -30, -1500) mm, the tool pivoted about it.
# The algebraic one-step calibration gives the tip offset (in the marker frame) and the divot.
divot = np.array([40.0, -30.0, -1500.0])
recorded = tool_poses(divot, 600, 0.35, 0.0)
pivot_file = write_plus(workdir / "pivot.igs.mha", recorded)
cal = pivot_calibration_from_matrices(recorded)
print("tip offset", np.round(cal.tip_offset_mm, 2), "mm; true", np.round(TIP, 2))
print("pivot     ", np.round(cal.pivot_mm, 2), f"mm, rms {cal.rms_mm:.2f} mm")
offset = tuple(float(v) for v in cal.tip_offset_mm)
# the PLUS file read back with that offset: its fulcrum is the divot
again = analyze_session(read_session(pivot_file, options=LoadOptions(tip_offset_mm=offset)))
print("fulcrum of the pivot recording", np.round(again.fit.fulcrum_mm, 2), "mm")

# %%
# The tool through a port at (-60, 20, -1450) mm: swept about it and slid in and out; the
# tracker lost 15 frames
port = np.array([-60.0, 20.0, -1450.0])
missing = set(rng.choice(800, 15, replace=False).tolist())
port_file = write_plus(workdir / "port.igs.mha", tool_poses(port, 800, 0.25, 60.0), missing)
session = read_session(port_file, options=LoadOptions(tip_offset_mm=offset))
print(session.notes[0])
own = analyze_session(session)
named = LoadOptions(tip_offset_mm=offset, probe_axis="+y")  # the nearest frame axis
wrong = analyze_session(read_session(port_file, options=named))
for name, res in (("offset's direction", own), ("+y named", wrong)):
    miss = np.linalg.norm(res.fit.fulcrum_mm - port)
    print(f"axis {name:18s} A = {np.round(res.fit.fulcrum_mm, 2)} mm, {miss:6.2f} mm from the port")

fig = figures.probe_axes_figure(
    session.wrist_mm, session.axis, np.linalg.norm(session.tip_mm - session.wrist_mm, axis=1),
    own.fit.fulcrum_mm, title="tracked tool through a port (axis from the calibrated tip offset)",
)  # fmt: skip
