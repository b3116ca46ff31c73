"""The ros2msg schemas our writer stores: rosbag2's layout, and in step with data_schema/msg."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap_ros2._dynamic import generate_dynamic

from fulcrum_analysis.io import _schemas

TYPES = [_schemas.POSE_STAMPED, _schemas.POINT_STAMPED, _schemas.JOINT_STATE, _schemas.BIOPSY_EVENT]


def fields(text: str) -> list[str]:
    return [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]


@pytest.mark.parametrize("name", TYPES)
def test_layout_is_rosbag2s_complete_definition(name: str) -> None:
    text = _schemas.full_text(name)
    parts = text.split("\n" + "=" * 80 + "\n")
    assert "MSG:" not in parts[0] and "=" * 80 not in parts[0]
    deps = []
    for part in parts[1:]:
        first, _, body = part.partition("\n")
        assert first.startswith("MSG: ") and first.count("/") == 2  # pkg/msg/Type
        deps.append(first[5:])
        assert body.strip()
    assert deps == sorted(deps) and len(set(deps)) == len(deps)
    assert "builtin_interfaces/msg/Time" in deps
    # every type referred to is defined
    assert name in generate_dynamic(name, text)


def test_dependencies_are_complete() -> None:
    deps = {
        ln[5:]
        for ln in _schemas.full_text(_schemas.POSE_STAMPED).splitlines()
        if ln.startswith("MSG: ")
    }
    assert deps == {
        "builtin_interfaces/msg/Time",
        "std_msgs/msg/Header",
        "geometry_msgs/msg/Pose",
        "geometry_msgs/msg/Point",
        "geometry_msgs/msg/Quaternion",
    }


def test_biopsy_event_schema_matches_the_spec_file(repo_dir: Path) -> None:
    spec = (repo_dir / "data_schema" / "msg" / "BiopsyEvent.msg").read_text()
    ours = _schemas.full_text(_schemas.BIOPSY_EVENT).split("\n" + "=" * 80 + "\n")[0]
    assert fields(spec) == fields(ours) == ["builtin_interfaces/Time stamp", "string site"]
