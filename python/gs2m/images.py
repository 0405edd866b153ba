"""Image files, decoded by the native core (the Rust ``image`` crate: PNG and JPEG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _core

__all__ = ["read_image"]


def read_image(path: str | Path) -> np.ndarray:
    """Decode an 8-bit image file as stored (no EXIF rotation).

    Args:
        path: a PNG or JPEG file.

    Returns:
        ``(H, W, C)`` uint8 array, C in {1, 3, 4}.

    Raises:
        FileNotFoundError: the file does not exist.
        InputError: the file cannot be decoded (the message names it).
    """
    return _core.read_image(Path(path))
