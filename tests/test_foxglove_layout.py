"""The Foxglove layout written beside simulated sessions (issue 25 §6): one file that opens a
session in Foxglove with the probe in 3D, the tip and wrist plotted and the biopsy events listed.

Foxglove itself is not run here (no network); what is checked is what the layout promises of our
files: it is the layout Foxglove's own files have (``configById``, a ``layout`` tree naming only
configured panels), and every topic and message field it names is in a simulated session, with
the field in that topic's message type.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from typer.testing import CliRunner

from fulcrum_analysis._resources import FOXGLOVE_LAYOUT, data_file
from fulcrum_analysis.cli import app
from fulcrum_analysis.io import FRAME_ID, describe_file

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]

#: The fields of the message types the layout's paths may address (ROS 2 definitions).
FIELDS = {
    "geometry_msgs/msg/PoseStamped": {"pose.position.x", "pose.position.y", "pose.position.z"},
    "geometry_msgs/msg/PointStamped": {"point.x", "point.y", "point.z"},
}


def _panels(tree: object) -> list[str]:
    if isinstance(tree, str):
        return [tree]
    assert isinstance(tree, dict) and {"first", "second", "direction"} <= set(tree), tree
    return _panels(tree["first"]) + _panels(tree["second"])


def test_the_layout_is_written_beside_the_sessions_and_names_only_what_they_hold(
    tmp_path: Path,
) -> None:
    out = tmp_path / "cohort"
    res = runner.invoke(app, ["simulate", "cohort", str(out), "-n", "1", "--rate-hz", "10",
                              "-j", "1"])  # fmt: skip
    assert res.exit_code == 0, res.output
    written = out / FOXGLOVE_LAYOUT
    assert res.stdout.splitlines()[-1] == (
        f"to replay a session in Foxglove, open it with the layout {written}"
    )
    assert written.read_bytes() == (REPO / "data_schema" / FOXGLOVE_LAYOUT).read_bytes()
    assert data_file(FOXGLOVE_LAYOUT).read_bytes() == written.read_bytes()
    layout = json.loads(written.read_text())
    panels = _panels(layout["layout"])
    assert sorted(panels) == sorted(layout["configById"])  # every panel configured, and shown
    assert {p.split("!")[0] for p in panels} == {"3D", "Plot", "RawMessages"}
    types = {c.topic: c.schema_name for c in describe_file(out / "patient-01.mcap").channels}
    named = set(layout["configById"]["3D!probe"]["topics"])
    named.add(layout["configById"]["RawMessages!events"]["topicPath"])
    for name, config in layout["configById"].items():
        for path in config.get("paths", []):
            topic, field = re.fullmatch(r"(/[a-z_/]+)\.(.+)", path["value"]).groups()
            assert field in FIELDS[types[topic]], (name, path)
            named.add(topic)
    assert named <= set(types), named - set(types)
    # the 3D panel draws poses (not PointStamped: no such type in its list), in our frame
    assert {types[t] for t in layout["configById"]["3D!probe"]["topics"]} == {
        "geometry_msgs/msg/PoseStamped"
    }
    assert layout["configById"]["3D!probe"]["followTf"] == FRAME_ID
    # a layout of the user's in that folder is kept
    written.write_text("{}")
    res = runner.invoke(app, ["simulate", "cohort", str(out), "-n", "1", "--rate-hz", "10",
                              "-j", "1", "--force"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert written.read_text() == "{}"
