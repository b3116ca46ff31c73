"""Seeded mutation fuzzing of the session loader (tests/test_io_fuzz.py, benchmarks/fuzz_loader.py).

Valid sessions of several kinds (our writer with zstd, lz4 and no compression, chunked finely;
mcap's own writer without CRCs) are mutated by bit flips, insertions, deletions, truncations,
overwritten length fields, duplicated ranges and splices of two sessions, and each mutant is
read: the only exception allowed out is :class:`~fulcrum_analysis.errors.FulcrumAnalysisError`.
"""

from __future__ import annotations

import shutil
import struct
import tempfile
import time
import tracemalloc
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fulcrum_analysis.errors import FulcrumAnalysisError
from fulcrum_analysis.io import describe_file, read_session, validate_file, write_session
from fulcrum_analysis.io._format import LoadOptions
from fulcrum_analysis.session import BiopsyEvent, Session

SALVAGE = LoadOptions(salvage=True)


def seed_session(n: int = 50, seed: int = 9) -> Session:
    """A small valid session: a probe through a point, two cores."""
    rng = np.random.default_rng(seed)
    stamp = 10**9 + np.arange(n, dtype=np.int64) * 2 * 10**6
    axis = rng.normal(size=(n, 3)) * 0.2 + [0.0, 1.0, 0.0]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = np.array([0.0, 400.0, 0.0]) - 150.0 * axis
    return Session(
        stamp,
        wrist,
        axis,
        wrist + 250 * axis,
        events=(BiopsyEvent(int(stamp[10]), "LBL"), BiopsyEvent(int(stamp[40]), "T1")),
        metadata={"patient_id": "Z", "source": "lab", "probe_length_m": "0.25"},
    )


def seed_files(tmp: Path) -> list[bytes]:
    """The valid inputs the mutants start from."""
    from tests.test_io_fuzz import crcless_file

    out = []
    s = seed_session()
    for i, (compression, chunk) in enumerate(
        [("zstd", 3000), ("lz4", 4000), ("none", 2500), ("zstd", 1 << 20)]
    ):
        path = tmp / f"seed-{i}.mcap"
        write_session(s, path, compression=compression, chunk_size=chunk)  # type: ignore[arg-type]
        out.append(path.read_bytes())
    out.append(crcless_file(tmp / "seed-crcless.mcap").read_bytes())
    return out


def mutate(data: bytes, seeds: list[bytes], rng: np.random.Generator) -> tuple[str, bytes]:
    """One mutant of ``data``: (kind of mutation, bytes)."""
    b = bytearray(data)
    n = len(b)
    kind = str(
        rng.choice(["flip", "insert", "delete", "truncate", "length", "duplicate", "splice"])
    )
    at = int(rng.integers(0, n))
    if kind == "flip":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == "insert":
        b[at:at] = rng.integers(0, 256, size=int(rng.integers(1, 17)), dtype=np.uint8).tobytes()
    elif kind == "delete":
        del b[at : at + int(rng.integers(1, 65))]
    elif kind == "truncate":
        del b[at:]
    elif kind == "length":  # a length-like u64: huge, zero, or off by a little
        value = [2**64 - 1, 2**63, 2**40, 0, 1, 9, 31][int(rng.integers(0, 7))]
        if rng.random() < 0.5 and at + 8 <= n:
            value = (struct.unpack_from("<Q", b, at)[0] + int(rng.integers(-40, 41))) % 2**64
        b[at : at + 8] = struct.pack("<Q", value)
    elif kind == "duplicate":
        length = int(rng.integers(1, 200))
        b[at:at] = b[at : at + length]
    else:
        other = seeds[int(rng.integers(0, len(seeds)))]
        cut = int(rng.integers(0, len(other)))
        b = b[:at] + other[cut:]
    return kind, bytes(b)


@dataclass
class FuzzStats:
    """What a fuzzing run found."""

    inputs: int = 0
    outcomes: Counter[str] = field(default_factory=Counter)
    slowest_s: float = 0.0
    slowest: str = ""
    peak_bytes: int = 0


def fuzz(
    tmp: Path,
    *,
    seed: int,
    inputs: int | None = None,
    seconds: float | None = None,
    check: Callable[[Path, str], None] | None = None,
    traced: bool = False,
) -> FuzzStats:
    """Read mutants until ``inputs`` were tried or ``seconds`` have passed.

    Each mutant goes through ``read_session`` (every 8th also salvaged, every 32nd also
    through ``validate_file`` and ``describe_file``); an exception that is not a
    FulcrumAnalysisError propagates. ``check(path, outcome)`` may assert more.
    """
    seeds = seed_files(tmp)
    rng = np.random.default_rng(seed)
    # rewriting a file costs ~4 ms on this machine's disk, ~20 us in RAM: mutants go to RAM
    ram = Path("/dev/shm")
    scratch = Path(tempfile.mkdtemp(prefix="fuzz-", dir=ram if ram.is_dir() else tmp))
    path = scratch / "mutant.mcap"
    stats = FuzzStats()
    start = time.perf_counter()
    if traced:
        tracemalloc.start()
    try:
        while True:
            if inputs is not None and stats.inputs >= inputs:
                break
            if seconds is not None and time.perf_counter() - start >= seconds:
                break
            base = int(rng.integers(0, len(seeds)))
            kind, data = mutate(seeds[base], seeds, rng)
            path.write_bytes(data)
            k = stats.inputs
            t0 = time.perf_counter()
            try:
                outcome = _read(path, salvage=False)
                if k % 8 == 0:
                    _read(path, salvage=True)
                if k % 32 == 0:
                    validate_file(path)
                    try:
                        describe_file(path, salvage=k % 64 == 0)
                    except FulcrumAnalysisError:
                        pass
            except BaseException:
                shutil.copyfile(path, tmp / "escaped.mcap")  # the input, to reproduce it
                raise
            dt = time.perf_counter() - t0
            if check is not None:
                check(path, outcome)
            stats.inputs += 1
            stats.outcomes[outcome] += 1
            if dt > stats.slowest_s:
                stats.slowest_s = dt
                stats.slowest = f"#{k}: {kind} of seed {base} ({len(data):,} bytes)"
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
        if traced:
            stats.peak_bytes = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
    return stats


def _read(path: Path, *, salvage: bool) -> str:
    try:
        read_session(path, options=SALVAGE if salvage else None)
    except FulcrumAnalysisError as err:
        return type(err).__name__
    return "read"
