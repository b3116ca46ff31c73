"""Hostile ROS 1 bags, rosbag2 folders, robot models and CSV (issue 22).

Every file is built here from a valid recording written by rosbags' own writers (or the bundled
robot model, or a CSV), then damaged in one way; each case checks the exact one-line error,
exit 1, and that the input kept its bytes.
"""

from __future__ import annotations

import hashlib
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from typer.testing import CliRunner

from fulcrum_analysis.cli import app
from fulcrum_analysis.session import BiopsyEvent, Session
from tests._bags import TS, pose_streams

runner = CliRunner()


def session(n: int = 400) -> Session:
    rng = np.random.default_rng(3)
    stamp = 10**9 + np.arange(n, dtype=np.int64) * 10**7
    axis = rng.normal(size=(n, 3)) * 0.1 + [0, 0, 1]
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    wrist = rng.normal(size=(n, 3)) * 20 + [0, 0, -200]
    return Session(
        stamp, wrist, axis, wrist + 250 * axis,
        events=(BiopsyEvent(int(stamp[10]), "LBL"), BiopsyEvent(int(stamp[-10]), "RBL")),
    )  # fmt: skip


def ros1_bag(path: Path, *, chunk_bytes: int = 1 << 20, compression: str | None = None) -> Path:
    """The session as a ROS 1 bag by rosbags' writer, in chunks of about ``chunk_bytes``."""
    streams = pose_streams(session())
    writer = Ros1Writer(path)
    if compression is not None:
        writer.set_compression(getattr(Ros1Writer.CompressionFormat, compression.upper()))
    writer.chunk_threshold = chunk_bytes
    with writer:
        conns = [writer.add_connection(t, ty, typestore=TS) for t, ty, _ in streams]
        merged = sorted((ns, i, raw) for i, (_, _, msgs) in enumerate(streams) for ns, raw in msgs)
        for ns, i, raw in merged:
            writer.write(conns[i], ns, TS.cdr_to_ros1(raw, streams[i][1]))
    return path


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def cli_error(*args: str, keep: Path) -> str:
    """The one line of stderr of a command that must exit 1, the input unchanged."""
    before = digest(keep)
    result = runner.invoke(app, list(args))
    assert result.exit_code == 1, result.output
    assert digest(keep) == before
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("error: "), result.stderr
    return result.stderr[len("error: ") : -1]


def field(data: bytes, name: bytes, start: int = 0) -> int:
    """Where the value of the first header field ``name=`` at or after ``start`` begins."""
    at = data.index(name + b"=", start)
    return at + len(name) + 1


def chunk_positions(data: bytes) -> list[int]:
    """The chunk records' positions (the chunk infos' chunk_pos fields, in the index)."""
    index_pos = struct.unpack_from("<Q", data, field(data, b"index_pos"))[0]
    out, at = [], index_pos
    while (found := data.find(b"chunk_pos=", at)) >= 0:
        out.append(struct.unpack_from("<Q", data, found + 10)[0])
        at = found + 10
    return out


# -- ROS 1: the chunks the header counts ---------------------------------------------------------


def test_a_header_that_counts_fewer_chunks_than_the_file_holds_is_refused(tmp_path: Path) -> None:
    good = ros1_bag(tmp_path / "good.bag", chunk_bytes=4096)
    data = bytearray(good.read_bytes())
    n = len(chunk_positions(bytes(data)))
    assert n >= 4
    at = field(bytes(data), b"chunk_count")
    assert struct.unpack_from("<I", data, at)[0] == n
    struct.pack_into("<I", data, at, n - 1)
    bad = tmp_path / "short.bag"
    bad.write_bytes(bytes(data))
    last = chunk_positions(bytes(data))[-1]
    want = (
        f"{bad}: holds {n} chunks before its index at byte "
        f"{struct.unpack_from('<Q', data, field(bytes(data), b'index_pos'))[0]}, but its header "
        f"(chunk_count {n - 1}) and index list {n - 1}: 1 of them ({last}) would go unread; the "
        "header or the index is damaged or forged, refused rather than read in part"
    )
    assert cli_error("analyze", str(bad), keep=bad) == want
    info = runner.invoke(app, ["info", str(bad)])  # no count of the shortened index as fact
    assert info.exit_code == 1
    assert want in info.output
    assert runner.invoke(app, ["analyze", str(good)]).exit_code == 0


# -- ROS 1: md5sums ------------------------------------------------------------------------------


def test_the_md5sums_are_those_rosbags_computes_from_the_definitions() -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from fulcrum_analysis.io._schemas import ROS1_MD5SUMS

    noetic = get_typestore(Stores.ROS1_NOETIC)
    noetic.register(
        get_types_from_msg(
            "geometry_msgs/TransformStamped[] transforms\n", "tf2_msgs/msg/TFMessage"
        )
    )
    noetic.register(get_types_from_msg("time stamp\nstring site\n", "fulcrum_msgs/msg/BiopsyEvent"))
    for name, known in ROS1_MD5SUMS.items():
        want = {noetic.generate_msgdef(name)[1], TS.generate_msgdef(name, ros_version=1)[1]}
        assert known == want, name


def test_a_connection_with_another_layout_than_its_type_name_is_refused(tmp_path: Path) -> None:
    good = ros1_bag(tmp_path / "good.bag")
    pose_md5 = TS.generate_msgdef("geometry_msgs/msg/PoseStamped", ros_version=1)[1]
    # a PoseStamped whose orientation comes w first: its md5sum, in place of the type's
    other = hashlib.md5(b"std_msgs/Header header\nfloat64 w\nfloat64 x\n").hexdigest()
    data = good.read_bytes()
    assert data.count(pose_md5.encode()) == 2  # in the chunk and in the index
    bad = tmp_path / "w-first.bag"
    bad.write_bytes(data.replace(pose_md5.encode(), other.encode()))
    assert cli_error("analyze", str(bad), keep=bad) == (
        f"{bad}: topic /probe/pose: its connection's md5sum {other} is not that of "
        "geometry_msgs/msg/PoseStamped (64362206a284db490664e6fd9c66f4b4 or "
        "d3812c3cbc69362b77dc0b19b345f8f5): its message definition describes another layout "
        "than the type's name; refusing to decode it by the name"
    )


# -- ROS 1: decompression bombs ------------------------------------------------------------------


def one_chunk_bag(tmp_path: Path, compression: str) -> tuple[bytes, int, int]:
    """A compressed bag of one chunk; its bytes, where the chunk's data starts and its length."""
    data = ros1_bag(tmp_path / f"one-{compression}.bag", compression=compression).read_bytes()
    (pos,) = chunk_positions(data)
    (hlen,) = struct.unpack_from("<I", data, pos)
    dlen_at = pos + 4 + hlen
    return data, dlen_at + 4, struct.unpack_from("<I", data, dlen_at)[0]


def with_chunk_data(data: bytes, start: int, old: int, new: bytes, usize: int | None) -> bytes:
    """``data`` with its one chunk's compressed bytes replaced (and its declared size)."""
    out = bytearray(data[:start] + new + data[start + old :])
    struct.pack_into("<I", out, start - 4, len(new))
    index = field(bytes(out), b"index_pos")
    struct.pack_into("<Q", out, index, struct.unpack_from("<Q", out, index)[0] + len(new) - old)
    if usize is not None:
        struct.pack_into(
            "<I", out, field(bytes(out), b"size", field(bytes(out), b"compression")), usize
        )
    return bytes(out)


def bomb(compression: str, n: int) -> bytes:
    zeros = b"\0" * (8 << 20)
    if compression == "lz4":
        import lz4.frame

        c = lz4.frame.LZ4FrameCompressor()
        return c.begin() + b"".join(c.compress(zeros) for _ in range(n >> 23)) + c.flush()
    import bz2

    return bz2.compress(zeros) * (n >> 23)  # streams end to end: bz2.decompress reads them all


def run_measured(path: Path) -> tuple[int, str, float, float]:
    """analyze in a child process: exit code, stderr, seconds (after the imports the command
    makes, 1.4 s of scipy and the rest that a loaded machine stretches) and peak RSS (MB).

    The peak is the child's own (``VmHWM`` of /proc/self/status, its address space's high-water
    mark): ``getrusage``'s ``ru_maxrss`` keeps the peak of the process before ``exec``, a copy
    of this test run's own (726 MB late in the suite, whatever the child did)."""
    code = textwrap.dedent(f"""
        import sys, time
        from fulcrum_analysis.cli import app
        import fulcrum_analysis.analysis, fulcrum_analysis.io.session_io  # the command's imports
        t = time.perf_counter()  # times the reading and its refusal, not the imports
        try:
            app(["analyze", {str(path)!r}])
        except SystemExit as e:
            code = e.code
        seconds = time.perf_counter() - t
        with open("/proc/self/status") as f:
            hwm_kb = next(int(ln.split()[1]) for ln in f if ln.startswith("VmHWM:"))
        print(seconds, hwm_kb, code, file=sys.stdout)
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    seconds, rss_kb, exit_code = (res.stdout.split() or [res.stderr])[-3:]
    return int(exit_code), res.stderr, float(seconds), int(rss_kb) / 1024


@pytest.mark.slow  # two child processes: their imports take most of the 6-8 s
@pytest.mark.parametrize(("compression", "size"), [("bz2", 1 << 30), ("lz4", 700 << 20)])
def test_a_chunk_bomb_is_refused_in_bounded_time_and_memory(
    tmp_path: Path, compression: str, size: int
) -> None:
    data, start, old = one_chunk_bag(tmp_path, compression)
    # the chunk's honest declared size, and compressed data that inflates to ``size``
    bad = tmp_path / f"bomb-{compression}.bag"
    packed = bomb(compression, size)
    bad.write_bytes(with_chunk_data(data, start, old, packed, None))
    before = digest(bad)
    code, err, seconds, rss_mb = run_measured(bad)
    (pos,) = chunk_positions(bad.read_bytes())
    usize = struct.unpack_from("<I", data, field(data, b"size", field(data, b"compression")))[0]
    assert (code, err) == (1, (
        f"error: {bad}: the chunk at byte {pos}: {compression} data decompresses to more than "
        f"the {usize:,} bytes the chunk header declares; refused unread (a decompression bomb "
        "or a corrupt file)\n"
    ))  # fmt: skip
    assert seconds < 5 and rss_mb < 500, (seconds, rss_mb)
    print(f"{compression} bomb of {size >> 20} MiB: {seconds:.2f} s, peak RSS {rss_mb:.0f} MB")
    assert digest(bad) == before
    # the same data declaring its true size: refused before anything is inflated
    forged = tmp_path / f"declared-{compression}.bag"
    forged.write_bytes(with_chunk_data(data, start, old, packed, size))
    code, err, seconds, rss_mb = run_measured(forged)
    file_size = forged.stat().st_size
    clen = len(packed)
    assert (code, err) == (1, (
        f"error: {forged}: the chunk at byte {pos}: declares {size:,} bytes uncompressed from "
        f"{clen:,} bytes of {compression}; with the chunks before it the file would inflate to "
        f"more than 16 times its {file_size:,} bytes (+16 MiB): refused unread as a likely "
        "decompression bomb\n"
    ))  # fmt: skip
    assert seconds < 5 and rss_mb < 500, (seconds, rss_mb)


# -- URDF: a tree, and three numbers an axis --------------------------------------------------


def edited_model(tmp_path: Path, old: str, new: str, name: str = "robot.urdf") -> Path:
    from tests._robots import FREE_WRIST

    text = FREE_WRIST.read_text()
    assert text.count(old) == 1, old
    out = tmp_path / name
    out.write_text(text.replace(old, new))
    return out


TWO_PARENTS = """  <joint name="second_lift" type="prismatic">
    <parent link="column_base"/>
    <child link="carriage"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="0.4" effort="200" velocity="0.05"/>
  </joint>
</robot>"""


@pytest.mark.parametrize(
    ("old", "new", "problem"),
    [
        ("</robot>", TWO_PARENTS,
         "link 'carriage' is the child of two joints ('lift' and 'second_lift'): a model is a "
         "tree, each link has one parent joint"),
        ("</robot>", '  <link name="a"/><link name="b"/>\n'
         '  <joint name="ab" type="fixed"><parent link="a"/><child link="b"/></joint>\n'
         '  <joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint>\n</robot>',
         "the joints form a loop, not a tree (links 'a', 'b' are on or below it)"),
        ('<parent link="column_base"/>', '<parent link="colum_base"/>',
         "joint 'column_yaw' has parent link 'colum_base', which the model does not define"),
        ('<joint name="lift"', '<joint name="column_yaw"',
         "joint 'column_yaw' defined more than once: a model names each joint once"),
        ('<axis xyz="0 1 0"/>', '<axis xyz="1 0"/>',
         "joint 'reach': its axis has 2 numbers, expected three (<axis xyz=\"x y z\"/>)"),
    ],
    ids=["two-parents", "loop-off-the-chain", "no-parent-link", "joint-twice", "axis-of-two"],
)  # fmt: skip
def test_a_model_that_is_not_a_tree_is_refused_naming_what(
    tmp_path: Path, old: str, new: str, problem: str
) -> None:
    from fulcrum_analysis.errors import RobotModelError
    from fulcrum_analysis.io.robot import load_chain

    model = edited_model(tmp_path, old, new)
    before = digest(model)
    with pytest.raises(RobotModelError) as err:
        load_chain(model, "robot_base", "probe_tip")
    assert str(err.value) == f"{model}: {problem}"
    assert digest(model) == before
    assert load_chain(edited_model(tmp_path, "</robot>", "</robot>", "same.urdf"),
                      "robot_base", "probe_tip").joints  # fmt: skip


# -- CSV: the header read first, bounded -------------------------------------------------------

CSV_HEAD = "t,wx,wy,wz,ux,uy,uz"
CSV_ROWS = "".join(f"{0.01 * i:.2f},0,0,0.1,0,0,1\n" for i in range(50))
NS_ROWS = "".join(f"{10**9 + i * 10**7},0,0,0.1,0,0,1\n" for i in range(50))


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        ((CSV_HEAD + ",x" * 1_000_000 + "\n" + CSV_ROWS).encode(),
         "line 1: the header line is longer than 65,536 bytes: not a CSV of poses (see "
         "data_schema/README.md, CSV input)"),
        ((CSV_HEAD + ",x" * 65 + "\n" + CSV_ROWS).encode(),
         "line 1: 72 columns, 65 of them unknown (x, x, x, ...): more than 64 unknown columns "
         "is not a CSV of poses (see data_schema/README.md, CSV input)"),
        ((CSV_HEAD + ",caf\xe9\n" + CSV_ROWS).encode("latin-1"),
         "line 1: byte 0xe9 at offset 23 is not UTF-8; save the CSV as UTF-8"),
        ((CSV_HEAD + "\n" + CSV_ROWS).encode("utf-16"),
         "line 1: is UTF-16 text; save the CSV as UTF-8"),
        ((CSV_HEAD + "\n" + NS_ROWS.replace("1490000000,", "99999999999999999999,")).encode(),
         "line 51, column t: '99999999999999999999' ns is beyond the range of a stamp (a signed "
         "64-bit number of ns)"),
    ],
    ids=["million-columns", "65-unknown", "latin-1-header", "utf-16", "ns-beyond-int64"],
)  # fmt: skip
def test_a_hostile_csv_is_one_line_in_bounded_time(
    tmp_path: Path, content: bytes, problem: str
) -> None:
    import time
    import tracemalloc

    csv = tmp_path / "poses.csv"
    csv.write_bytes(content)
    unit = ["--time-unit", "ns"] if "ns" in problem else []
    tracemalloc.start()
    start = time.perf_counter()
    err = cli_error("convert", str(csv), "-o", str(tmp_path / "s.mcap"), *unit, keep=csv)
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert err == f"{csv}: {problem}"
    assert seconds < 5 and peak < 100 << 20, (seconds, peak)
    assert not (tmp_path / "s.mcap").exists()
