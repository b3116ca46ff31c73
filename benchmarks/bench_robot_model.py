"""How does loading a robot model and its forward kinematics scale with the model's joints?

Run: ``python benchmarks/bench_robot_model.py [--joints 20000] [--samples 1000] [--repeat 3]``

The bundled ``free-wrist.urdf`` (11 joints) and the same model with ``--joints`` fixed joints
inserted on its chain (``robot_base -> extra_0 -> ... -> column_base``, each 0.01 mrad about z:
on its chain). For each: the CPU time of a run, what each command pays
(:func:`fulcrum_analysis.io.robot.load_robot`, its cache cleared, then :meth:`RobotModel.poses`
of ``--samples`` joint configurations), and, as the baseline measured in the same run, of one
bare ``yourdfpy.URDF.load`` of the same file (the parser the loader uses: the least a load can
cost); the ratio of the run to that baseline, the CPU time per joint, the peak of Python's
allocations during the run (tracemalloc), and the time of ``poses`` again (the model loaded).
CPU time (``time.process_time``) rather than wall time: the machine may be shared. Best of
``--repeat``. Peak RSS at the end.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis.io import robot
from fulcrum_analysis.io.robot import RobotSpec, free_wrist_urdf, load_robot


def big_model(path: Path, n: int) -> Path:
    """free-wrist.urdf with ``n`` fixed joints inserted between robot_base and column_base."""
    text = free_wrist_urdf().read_text()
    old = '<parent link="robot_base"/>\n    <child link="column_base"/>'
    assert text.count(old) == 1
    text = text.replace(old, f'<parent link="extra_{n - 1}"/>\n    <child link="column_base"/>')
    extra = "".join(
        f'  <link name="extra_{i}"/>\n  <joint name="extra_j{i}" type="fixed">'
        f'<parent link="{"robot_base" if i == 0 else f"extra_{i - 1}"}"/>'
        f'<child link="extra_{i}"/><origin xyz="0 0 0" rpy="0 0 0.00001"/></joint>\n'
        for i in range(n)
    )
    path.write_text(text.replace("</robot>", extra + "</robot>"))
    return path


def cpu(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - t0)
    return best, out


def measure(urdf: Path, samples: int, repeat: int) -> None:
    import yourdfpy

    spec = RobotSpec(str(urdf), "robot_base", "probe_tip")

    def run() -> robot.RobotModel:
        robot._load_model.cache_clear()
        model = load_robot(spec)
        model.poses(np.zeros((samples, len(model.chain.joint_names))))
        return model

    floor, parsed = cpu(
        lambda: yourdfpy.URDF.load(str(urdf), build_scene_graph=False, load_meshes=False), repeat
    )
    joints = len(parsed.robot.joints)
    seconds, model = cpu(run, repeat)
    tracemalloc.start()
    run()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    q = np.zeros((samples, len(model.chain.joint_names)))
    fk, _ = cpu(lambda: model.poses(q), repeat)
    print(
        f"{joints:>6,} joints ({len(model.chain.joints):,} on the chain): load and poses of "
        f"{samples:,} samples {seconds:.3f} s ({seconds / joints * 1e6:.0f} us per joint), "
        f"{seconds / floor:.2f}x one bare yourdfpy.URDF.load ({floor:.3f} s); peak of "
        f"allocations {peak / 2**20:.1f} MiB; poses again {fk:.4f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", type=int, default=20_000)
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        measure(free_wrist_urdf(), args.samples, args.repeat)
        measure(big_model(Path(tmp) / "big.urdf", args.joints), args.samples, args.repeat)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
