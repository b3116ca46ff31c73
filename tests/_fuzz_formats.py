"""Seeded mutation fuzzing of the other loaders: ROS 1 bag, rosbag2 folder, URDF, CSV (issue 22).

Each format starts from one valid input (a ROS 1 bag and a rosbag2 sqlite3 folder written by
rosbags' writers, the bundled robot model, a CSV of poses), mutated by byte flips, truncations,
deletions and duplicated spans (in a rosbag2 folder: its ``metadata.yaml`` or its db file), and
each mutant is classified as ``loaded``, a clean one-line error (the name of its
:class:`~fulcrum_analysis.errors.FulcrumAnalysisError` subclass) or ``crash`` (anything else,
kept with its repr). tests/test_io_fuzz.py asserts zero crashes; benchmarks/fuzz_loader.py
``--formats`` prints the counts.
"""

from __future__ import annotations

import shutil
import traceback
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fulcrum_analysis.errors import FulcrumAnalysisError

FORMATS = ("ros1", "rosbag2", "urdf", "csv")
KINDS = ("flip", "truncate", "delete", "duplicate")


def mutate(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One mutant of ``data``: (kind of mutation, bytes)."""
    b = bytearray(data)
    n = len(b)
    kind = str(rng.choice(KINDS))
    at = int(rng.integers(0, n))
    if kind == "flip":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == "truncate":
        del b[at:]
    elif kind == "delete":
        del b[at : at + int(rng.integers(1, 65))]
    else:
        b[at:at] = b[at : at + int(rng.integers(1, 200))]
    return kind, bytes(b)


@dataclass
class FormatStats:
    """What fuzzing one format found."""

    inputs: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    crashes: list[str] = field(default_factory=list)


def _seed(fmt: str, tmp: Path) -> tuple[Path, Callable[[Path], object]]:
    """The valid input of ``fmt`` under ``tmp`` and how to load it."""
    from fulcrum_analysis.io import load_csv_session, read_session

    if fmt == "ros1":
        from tests.test_io_hostile_bags import ros1_bag

        return ros1_bag(tmp / "seed.bag", chunk_bytes=4000), read_session
    if fmt == "rosbag2":
        from tests.test_io_hostile_rosbag2 import folder

        return folder(tmp / "seed-folder"), read_session
    if fmt == "urdf":
        from fulcrum_analysis.io.robot import load_chain
        from tests._robots import FREE_WRIST

        path = tmp / "seed.urdf"
        shutil.copyfile(FREE_WRIST, path)
        return path, lambda p: load_chain(p, "robot_base", "probe_tip")
    if fmt == "csv":
        path = tmp / "seed.csv"
        rows = "".join(
            f"{0.01 * i:.2f},0.0{i % 7},0,-0.2,0,0.{i % 3},1,0.0{i % 7},0.{i % 3},0.05\n"
            for i in range(60)
        )
        path.write_text("t,wx,wy,wz,ux,uy,uz,tx,ty,tz\n" + rows)
        return path, load_csv_session
    raise ValueError(fmt)


def fuzz_format(fmt: str, tmp: Path, *, seed: int, inputs: int) -> FormatStats:
    """Load ``inputs`` mutants of ``fmt``'s valid input; count the outcomes (never raises)."""
    base_dir = tmp / f"{fmt}-base"
    base_dir.mkdir()
    seed_path, load = _seed(fmt, base_dir)
    if seed_path.is_dir():  # a rosbag2 folder: mutate metadata.yaml or the db file
        members = sorted(p.name for p in seed_path.iterdir())
        originals = {m: (seed_path / m).read_bytes() for m in members}
    else:
        originals = {"": seed_path.read_bytes()}
    load(seed_path)  # the seed itself loads
    rng = np.random.default_rng(seed)
    stats = FormatStats()
    scratch = tmp / f"{fmt}-mutants"
    for k in range(inputs):
        member = sorted(originals)[int(rng.integers(0, len(originals)))]
        kind, data = mutate(originals[member], rng)
        case = scratch / str(k)
        case.mkdir(parents=True)
        if member:
            path = case / seed_path.name
            path.mkdir()
            for m, content in originals.items():
                (path / m).write_bytes(data if m == member else content)
        else:
            path = case / seed_path.name
            path.write_bytes(data)
        try:
            load(path)
            outcome = "loaded"
        except FulcrumAnalysisError as err:
            outcome = type(err).__name__
            if "\n" in str(err):
                outcome = "crash"
                stats.crashes.append(f"#{k} {kind} of {member or fmt}: multi-line {err!s}")
        except Exception as err:  # what this counts
            outcome = "crash"
            where = traceback.extract_tb(err.__traceback__)[-1]
            stats.crashes.append(
                f"#{k} {kind} of {member or fmt}: {type(err).__name__}: {err} "
                f"({Path(where.filename).name}:{where.lineno})"
            )
        stats.inputs += 1
        stats.outcomes[outcome] += 1
        shutil.rmtree(case)
    return stats
