"""PNG encoding of an RGBA image, for the report's figures.

Pillow, through which matplotlib writes PNGs, chooses a filter for each row by trying them
(adaptive filtering); on a figure (large flat areas, thin lines) that was more than half of
its encoding time and won little: the "up" filter on every row (each byte minus the one above
it) compresses a figure to within a few per cent of Pillow's file, in less than half its time
(measured on the report's figures at 150 dpi, zlib level 1: 16-23 ms against 42-52 ms). The
format is PNG 1.2 (ISO/IEC 15948): signature, IHDR, pHYs (the resolution), one IDAT, IEND; no
text chunk, so the same pixels give the same bytes. Tests decode the files with Pillow and
compare every pixel.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
import numpy.typing as npt

__all__ = ["encode_png"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_UP = 2  # PNG filter type "up"
_ROWS_PER_BLOCK = 64  # filtered and compressed this many rows at a time: a small buffer


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def encode_png(rgba: npt.NDArray[np.uint8], dpi: float, level: int = 1) -> bytes:
    """The PNG file of ``rgba`` (``(height, width, 4)`` uint8, rows from the top), 8 bits per
    channel, marked as ``dpi`` dots per inch, compressed at zlib ``level``."""
    if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
        raise ValueError(
            f"expected a (height, width, 4) uint8 image, got {rgba.shape} {rgba.dtype}"
        )
    height, width = int(rgba.shape[0]), int(rgba.shape[1])
    flat = rgba.reshape(height, width * 4)
    deflate = zlib.compressobj(level)
    parts = []
    rows = np.empty((_ROWS_PER_BLOCK, width * 4 + 1), dtype=np.uint8)
    rows[:, 0] = _UP
    for start in range(0, height, _ROWS_PER_BLOCK):
        stop = min(start + _ROWS_PER_BLOCK, height)
        block = rows[: stop - start]
        if start == 0:  # the row above the first is zeros
            block[0, 1:] = flat[0]
            np.subtract(flat[1:stop], flat[: stop - 1], out=block[1:, 1:])
        else:  # byte arithmetic modulo 256, as the filter is defined
            np.subtract(flat[start:stop], flat[start - 1 : stop - 1], out=block[:, 1:])
        parts.append(deflate.compress(block.data))
    parts.append(deflate.flush())
    per_metre = round(dpi / 0.0254)
    header = struct.pack(">IIBBBBB", width, height, 8, 6, 0, 0, 0)  # 8-bit RGBA, no interlace
    return b"".join(
        [
            _SIGNATURE,
            _chunk(b"IHDR", header),
            _chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
            _chunk(b"IDAT", b"".join(parts)),
            _chunk(b"IEND", b""),
        ]
    )
