"""Benchmark of the vectorised forward kinematics (issue 12).

Run: ``python benchmarks/bench_kinematics.py [--samples 1000000] [--reference 2000]``

:meth:`fulcrum_analysis.core.kinematics.KinematicChain.forward` of the 6-joint arm of
``tests/_robots.py`` (five rotary joints and a prismatic one, tilted origins) on N random
configurations at once, against pytransform3d's ``UrdfTransformManager`` (one sample at a time:
``set_joint`` per joint, then ``get_transform``). The per-sample library is timed on a subsample
of ``--reference`` configurations, checked against the vectorised result (largest difference,
mm) and extrapolated to N; the output says so. The target is N = 1,000,000 in under 1 s. Peak RSS
of the process is printed at the end.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fulcrum_analysis.core.kinematics import KinematicChain
from fulcrum_analysis.io.robot import load_chain
from tests._robots import ARM6, ARM6_LIMITS, random_q


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--reference", type=int, default=2000)
    args = parser.parse_args()

    import tempfile

    from pytransform3d.urdf import UrdfTransformManager

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "arm6.urdf"
        path.write_text(ARM6)
        chain: KinematicChain = load_chain(path, "base", "tool")
    q = random_q(ARM6_LIMITS, args.samples, seed=0)

    best = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        frames = chain.forward(q)
        best = min(best, time.perf_counter() - t0)
    print(
        f"vectorised FK, {len(chain.joint_names)} joints, {args.samples:,} samples: {best:.3f} s "
        f"({args.samples / best / 1e6:.2f} M samples/s; target < 1 s for 1,000,000)"
    )

    tm = UrdfTransformManager()
    tm.load_urdf(ARM6)
    kinds = {j.name: j.kind for j in chain.joints}
    m = min(args.reference, args.samples)
    ref = np.empty((m, 3))
    t0 = time.perf_counter()
    for i in range(m):
        for name, value in zip(chain.joint_names, q[i], strict=True):
            tm.set_joint(name, value / 1000.0 if kinds[name] == "prismatic" else value)
        ref[i] = tm.get_transform("tool", "base")[:3, 3] * 1000.0
    per_sample = (time.perf_counter() - t0) / m
    diff = float(np.abs(ref - frames.position_mm[:m]).max())
    full = per_sample * args.samples
    print(
        f"pytransform3d UrdfTransformManager, per sample: {per_sample * 1e6:.1f} us/sample "
        f"(timed on {m:,} samples, extrapolated to {args.samples:,}: {full:.1f} s)"
    )
    print(f"ratio (per-sample library / vectorised): {full / best:,.0f}x")
    print(f"largest tip difference on the {m:,} samples: {diff:.2e} mm")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak RSS: {rss:.0f} MiB")


if __name__ == "__main__":
    main()
