"""A PLUS sequence metafile (``.mha``, ``.mhd``, ``.igs.mha``) as streams for the mapping.

The PLUS toolkit (plustoolkit.github.io), with which image-guided-intervention labs record
tracked tools, writes a MetaImage header of ``Key = Value`` text lines, the per-frame fields
among them (``Seq_Frame0000_ProbeToTrackerTransform = 16 numbers``, row-major, mm;
``Seq_Frame0000_ProbeToTrackerTransformStatus = OK``; ``Seq_Frame0000_Timestamp = seconds``),
ending with ``ElementDataFile = LOCAL`` (the image data follows in the same file) or a file
name. Only the header is read, line by line up to ``ElementDataFile``: the image data is never
read into memory (its declared size is compared with the file's, so that a truncated file is
not taken for a whole one). The pose is one ``<Tool>To<Reference>Transform``; frames whose
status is not ``OK`` are skipped, counted in the metadata (``skipped_frames``) and in a note.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np

from fulcrum_analysis.errors import SessionFormatError
from fulcrum_analysis.io._digest import open_hashed
from fulcrum_analysis.io._format import METADATA_NAME
from fulcrum_analysis.io._mapping import PoseStream, Streams
from fulcrum_analysis.io.robot import rotation_to_quaternion

__all__ = ["PLUS_SUFFIXES", "is_plus_file", "plus_transforms", "read_plus_streams"]

#: File name endings of PLUS sequence metafiles (``.igs.mha`` ends in ``.mha``).
PLUS_SUFFIXES = (".mha", ".mhd")
#: A header line longer than this is not text: the file is not a MetaImage header.
_MAX_LINE = 1 << 16
#: Bytes of one element of each MetaImage ElementType.
_ELEMENT_BYTES = {
    "MET_CHAR": 1, "MET_UCHAR": 1, "MET_SHORT": 2, "MET_USHORT": 2, "MET_INT": 4, "MET_UINT": 4,
    "MET_LONG": 4, "MET_ULONG": 4, "MET_LONG_LONG": 8, "MET_ULONG_LONG": 8, "MET_FLOAT": 4,
    "MET_DOUBLE": 8,
}  # fmt: skip
_FRAME = re.compile(r"Seq_Frame(\d+)_(.+)")
_MM_PER_M = 1000.0
#: How far the last row of a transform may be from 0 0 0 1, and R^T R from the identity.
_RIGID_TOLERANCE = 1e-4


def is_plus_file(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a PLUS sequence metafile (by its ending)."""
    return os.fspath(path).lower().endswith(PLUS_SUFFIXES)


def _header(path: str) -> tuple[list[tuple[int, str, str]], int]:
    """The ``(line number, key, value)`` of every header line, and the header's size in bytes."""
    fields: list[tuple[int, str, str]] = []
    with open_hashed(path) as f:  # the report's digest from the same open (io/_digest)
        n = 0
        while True:
            raw = f.readline(_MAX_LINE + 1)
            n += 1
            if not raw:
                what = "is empty" if n == 1 else f"ends at line {n - 1}"
                raise SessionFormatError(
                    f"{what} without ElementDataFile: not a complete PLUS sequence metafile header",
                    path=path,
                )
            if len(raw) > _MAX_LINE:
                raise SessionFormatError(
                    f"line {n} is longer than {_MAX_LINE} bytes: not a MetaImage text header",
                    path=path,
                )
            try:
                line = raw.decode("utf-8").strip()
            except UnicodeDecodeError:
                raise SessionFormatError(
                    f"line {n} is not text: not a MetaImage header (or it ends without "
                    "ElementDataFile)",
                    path=path,
                ) from None
            if not line:
                continue
            key, eq, value = line.partition("=")
            key, value = key.strip(), value.strip()
            if not eq or not key:
                raise SessionFormatError(
                    f"line {n}: expected 'Key = Value', got {line[:60]!r}", path=path
                )
            if not fields and key != "ObjectType":
                raise SessionFormatError(
                    f"line {n}: a MetaImage header starts with 'ObjectType = ...', got "
                    f"{key[:60]!r}",
                    path=path,
                )
            fields.append((n, key, value))
            if key == "ElementDataFile":
                return fields, f.tell()


def _integers(path: str, line: int, key: str, value: str) -> list[int]:
    parts = value.split()
    if not parts or not all(p.isdigit() for p in parts):
        raise SessionFormatError(
            f"line {line}: {key} {value[:60]!r} is not a list of whole numbers", path=path
        )
    return [int(p) for p in parts]


def _check_image_data(path: str, header: dict[str, tuple[int, str]], end: int) -> None:
    """The image data the header declares fits in what follows it (LOCAL data only)."""
    line, data_file = header["ElementDataFile"]
    if data_file != "LOCAL":
        return  # another file (a .mhd's .raw): not ours to read
    if header.get("CompressedData", (0, "False"))[1].lower() == "true":
        if "CompressedDataSize" not in header:
            return
        at, text = header["CompressedDataSize"]
        declared = _integers(path, at, "CompressedDataSize", text)[0]
        what = "compressed image data (CompressedDataSize)"
    else:
        if "DimSize" not in header:
            raise SessionFormatError("the header has no DimSize", path=path)
        at, text = header["DimSize"]
        dims = _integers(path, at, "DimSize", text)
        at, kind = header.get("ElementType", (line, "MET_UCHAR"))
        if kind not in _ELEMENT_BYTES:
            raise SessionFormatError(
                f"line {at}: ElementType {kind[:40]!r} is not a MetaImage element type",
                path=path,
            )
        at, text = header.get("ElementNumberOfChannels", (line, "1"))
        channels = _integers(path, at, "ElementNumberOfChannels", text)[0]
        declared = math.prod(dims) * _ELEMENT_BYTES[kind] * channels
        what = f"image data (DimSize {' '.join(map(str, dims))}, {kind})"
    held = os.path.getsize(path) - end
    if declared > held:
        raise SessionFormatError(
            f"declares {declared:,} bytes of {what} after the header, the file holds "
            f"{held:,}: truncated",
            path=path,
        )


def _transform_name(wanted: str | None, found: list[str], path: str) -> str:
    if wanted is not None:
        name = wanted.removesuffix("Transform")
        if name not in found:
            raise SessionFormatError(
                f"no {name}Transform in the header; transforms found: {', '.join(found) or 'none'}",
                path=path,
            )
        return name
    if len(found) == 1:
        return found[0]
    if not found:
        raise SessionFormatError(
            "no Seq_Frame####_<Tool>To<Reference>Transform in the header: no tool poses",
            path=path,
        )
    raise SessionFormatError(
        f"holds {len(found)} transforms ({', '.join(found)}): choose the tool's with "
        "--pose-transform",
        path=path,
    )


_Frames = dict[int, dict[str, tuple[int, str, str]]]


def _frames(path: str) -> tuple[_Frames, list[str]]:
    """Each frame's fields (``{field: (line, value, key)}`` by frame number) and the names of
    the transforms found (``ProbeToTracker`` ...), the header checked."""
    fields, end = _header(path)
    header = {key: (line, value) for line, key, value in fields}
    _check_image_data(path, header, end)
    frames: _Frames = {}
    for line, key, value in fields:
        match = _FRAME.fullmatch(key)
        if match:
            frames.setdefault(int(match.group(1)), {})[match.group(2)] = (line, value, key)
    found = sorted(
        {
            f[: -len("Transform")]
            for per in frames.values()
            for f in per
            if f.endswith("Transform") and len(f) > len("Transform")
        }
    )
    return frames, found


def plus_transforms(
    path: str | os.PathLike[str],
) -> list[tuple[str, int, int, int | None, int | None]]:
    """What ``info`` lists of a PLUS file: each transform's name, its frames, how many of them
    are ``OK``, and the first and last of their timestamps (ns, None if none reads as a
    number); the header read and checked as :func:`read_plus_streams` reads it."""
    frames, found = _frames(os.fspath(path))
    out = []
    for name in found:
        have = [per for per in frames.values() if f"{name}Transform" in per]
        ok = sum(per.get(f"{name}TransformStatus", (0, "OK", ""))[1] == "OK" for per in have)
        stamps = []
        for per in have:
            try:
                seconds = float(per.get("Timestamp", (0, "nan", ""))[1])
            except ValueError:
                continue
            if math.isfinite(seconds) and abs(seconds) <= 9e9:
                stamps.append(round(seconds * 1e9))
        first, last = (min(stamps), max(stamps)) if stamps else (None, None)
        out.append((name, len(have), ok, first, last))
    return out


def read_plus_streams(path: str | os.PathLike[str], pose_transform: str | None = None) -> Streams:
    """The tool poses of a PLUS sequence metafile, ready for the mapping.

    Parameters
    ----------
    path : path-like
        The ``.mha`` / ``.mhd`` file.
    pose_transform : str, optional
        The transform that is the probe pose, ``ProbeToTracker`` (``Transform`` appended or
        not); default: the only one in the file.

    Returns
    -------
    Streams
        A pose stream in the transform's reference frame (``Tracker`` of ``ProbeToTracker``),
        the frames whose status is ``OK`` only (a frame without a status field counts as OK);
        metadata ``source`` ``lab`` (no biopsy events), and ``skipped_frames`` /
        ``skipped_frames_status`` when frames were skipped.

    Raises
    ------
    SessionFormatError
        A truncated or non-text header, a line that is not ``Key = Value``, a transform of
        other than 16 numbers or not rigid, a missing timestamp, image data the file cannot
        hold, no or several transforms without ``pose_transform``: each one line naming the
        file (and the line).
    """
    spath = os.fspath(path)
    frames, found = _frames(spath)
    name = _transform_name(pose_transform, found, spath)
    field, status_field = f"{name}Transform", f"{name}TransformStatus"
    stamps: list[int] = []
    matrices: list[list[float]] = []
    where: list[str] = []
    skipped: dict[str, int] = {}
    for index in sorted(frames):
        per = frames[index]
        status = per.get(status_field, (0, "OK", ""))[1]
        if field not in per:
            status = "no transform"
        if status != "OK":
            skipped[status] = skipped.get(status, 0) + 1
            continue
        line, text, key = per[field]
        try:
            values = [float(v) for v in text.split()]
        except ValueError:
            values = []
        if len(values) != 16 or not all(math.isfinite(v) for v in values):
            raise SessionFormatError(
                f"line {line}: {key} {text[:60]!r}: expected 16 finite numbers (a 4x4 matrix, "
                "row by row)",
                path=spath,
            )
        if "Timestamp" not in per:
            raise SessionFormatError(
                f"line {line}: {key} has no Seq_Frame{key[9:].split('_')[0]}_Timestamp",
                path=spath,
            )
        at, stamp_text, stamp_key = per["Timestamp"]
        try:
            seconds = float(stamp_text)
        except ValueError:
            seconds = math.nan
        if not math.isfinite(seconds) or abs(seconds) > 9e9:
            raise SessionFormatError(
                f"line {at}: {stamp_key} {stamp_text[:40]!r} is not a time in seconds",
                path=spath,
            )
        stamps.append(round(seconds * 1e9))
        matrices.append(values)
        where.append(f"line {line}: {key}")
    if not matrices:
        raise SessionFormatError(
            f"no frame with {status_field} OK (of {sum(skipped.values())} frames)", path=spath
        )
    m = np.array(matrices, dtype=np.float64).reshape(-1, 4, 4)
    rot = m[:, :3, :3]
    bad_row = np.abs(m[:, 3] - (0.0, 0.0, 0.0, 1.0)).max(axis=1) > _RIGID_TOLERANCE
    gram = np.einsum("nji,njk->nik", rot, rot) - np.eye(3)
    bad_rot = np.abs(gram).max(axis=(1, 2)) > _RIGID_TOLERANCE
    for bad, what in ((bad_row, "its last row is not 0 0 0 1"),
                      (bad_rot, "its rotation is not orthonormal (a scale?)")):  # fmt: skip
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise SessionFormatError(
                f"{where[i]}: {what}: not a rigid tool pose",
                path=spath,
            )
    reference = name.rpartition("To")[2] or "Tracker"
    streams = Streams(spath, {}, [], has_metadata=False)
    stamp = np.array(stamps, dtype=np.int64)
    position_m = np.ascontiguousarray(m[:, :3, 3]) / _MM_PER_M
    streams.pose = PoseStream(field, stamp, position_m, rotation_to_quaternion(rot), {reference})
    meta = {"source": "lab"}
    if skipped:
        meta["skipped_frames"] = str(sum(skipped.values()))
        meta["skipped_frames_status"] = ", ".join(f"{k} {v}" for k, v in sorted(skipped.items()))
        streams.notes.append(
            f"{spath}: {meta['skipped_frames']} of {len(frames)} frames skipped, their "
            f"{status_field} not OK ({meta['skipped_frames_status']})"
        )
    streams.metadata = [(METADATA_NAME, meta)]
    return streams
