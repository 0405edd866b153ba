"""Test helpers: a minimal 8-bit PNG reader/writer (zlib + struct) and scene lookup.

The tests must not depend on the image decoder of the compiled core, so they
pass :func:`read_png` (or its cached form) as ``read_image`` to
:func:`gs2m.datasets.load_dataset`. Only non-interlaced 8-bit greyscale,
grey+alpha, RGB and RGBA images are supported, which covers the development
scenes and COLMAP's output.
"""

from __future__ import annotations

import functools
import os
import struct
import zlib
from pathlib import Path

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}


def _chunks(data: bytes) -> list[tuple[bytes, bytes]]:
    """Split a PNG byte string into (type, payload) chunks."""
    out = []
    pos = len(_SIGNATURE)
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        out.append((kind, data[pos + 8 : pos + 8 + length]))
        pos += 12 + length
    return out


def _paeth_row(line: bytearray, prev: bytes, bpp: int) -> None:
    """Undo the Paeth filter of one scanline in place."""
    for i in range(len(line)):
        a = line[i - bpp] if i >= bpp else 0
        b = prev[i]
        c = prev[i - bpp] if i >= bpp else 0
        p = a + b - c
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
        pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
        line[i] = (line[i] + pred) & 0xFF


def _unfilter(raw: bytes, height: int, stride: int, bpp: int) -> np.ndarray:
    """Undo the per-scanline PNG filters; returns (height, stride) uint8."""
    out = np.zeros((height, stride), np.uint8)
    prev = np.zeros(stride, np.uint8)
    for y in range(height):
        start = y * (stride + 1)
        ftype = raw[start]
        line = np.frombuffer(raw, np.uint8, stride, start + 1).copy()
        if ftype == 1:
            line = _undo_sub(line, bpp)
        elif ftype == 2:
            line = line + prev
        elif ftype == 3:
            buf = bytearray(line.tobytes())
            pb = prev.tobytes()
            for i in range(stride):
                a = buf[i - bpp] if i >= bpp else 0
                buf[i] = (buf[i] + ((a + pb[i]) >> 1)) & 0xFF
            line = np.frombuffer(bytes(buf), np.uint8)
        elif ftype == 4:
            buf = bytearray(line.tobytes())
            _paeth_row(buf, prev.tobytes(), bpp)
            line = np.frombuffer(bytes(buf), np.uint8)
        elif ftype != 0:
            raise ValueError(f"bad PNG filter type {ftype}")
        out[y] = line
        prev = out[y]
    return out


def _undo_sub(line: np.ndarray, bpp: int) -> np.ndarray:
    """Undo the Sub filter: a running sum (mod 256) per interleaved channel."""
    pixels = line.reshape(-1, bpp)
    return np.cumsum(pixels, axis=0, dtype=np.uint8).reshape(-1)


def read_png(path: str | Path) -> np.ndarray:
    """Decode an 8-bit, non-interlaced PNG file.

    Args:
        path: the PNG file.

    Returns:
        (H, W, C) uint8 array, C in {1, 2, 3, 4}.

    Raises:
        ValueError: not a PNG this reader supports.
    """
    data = Path(path).read_bytes()
    if not data.startswith(_SIGNATURE):
        raise ValueError(f"{path}: not a PNG file")
    chunks = _chunks(data)
    width, height, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    if depth != 8 or interlace or ctype not in _CHANNELS:
        raise ValueError(f"{path}: unsupported PNG (depth {depth}, colour type {ctype})")
    channels = _CHANNELS[ctype]
    raw = zlib.decompress(b"".join(payload for kind, payload in chunks if kind == b"IDAT"))
    rows = _unfilter(raw, height, width * channels, channels)
    return rows.reshape(height, width, channels)


@functools.lru_cache(maxsize=256)
def _read_cached(path: str) -> np.ndarray:
    """Decode once per test session (the arrays are marked read-only)."""
    image = read_png(path)
    image.flags.writeable = False
    return image


def read_png_cached(path: str | Path) -> np.ndarray:
    """:func:`read_png` memoised on the path (the development scenes never change)."""
    return _read_cached(str(Path(path).resolve()))


def scene_dir(name: str) -> Path | None:
    """Folder of a development scene, or None when shared/ is not available.

    Looks in ``$GS2M_SCENES``, ``<repo>/shared/scenes`` and ``<repo>/../shared/scenes``.
    """
    repo = Path(__file__).resolve().parents[1]
    roots = [Path(os.environ["GS2M_SCENES"])] if "GS2M_SCENES" in os.environ else []
    roots += [repo / "shared" / "scenes", repo.parent / "shared" / "scenes"]
    for root in roots:
        if (root / name).is_dir():
            return root / name
    return None


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Encode an (H, W, C) uint8 image (C in {1, 3, 4}) as PNG with filter 0."""
    img = np.ascontiguousarray(image, np.uint8)
    if img.ndim == 2:
        img = img[:, :, None]
    height, width, channels = img.shape
    ctype = {1: 0, 3: 2, 4: 6}[channels]
    rows = np.concatenate([np.zeros((height, 1), np.uint8), img.reshape(height, -1)], axis=1)

    def chunk(kind: bytes, payload: bytes) -> bytes:
        crc = zlib.crc32(kind + payload) & 0xFFFFFFFF
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", width, height, 8, ctype, 0, 0, 0)
    Path(path).write_bytes(
        _SIGNATURE
        + chunk(b"IHDR", header)
        + chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
        + chunk(b"IEND", b"")
    )
