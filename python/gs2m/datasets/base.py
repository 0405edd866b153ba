"""What the format loaders share: the :class:`Dataset`, a view before its pixels are read, the
layout a loader returns, and the split and folder checks."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import InputError

logger = logging.getLogger("gs2m")

ImageReader = Callable[[Path], np.ndarray]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")



@dataclass
class Dataset:
    """Cameras and decoded images of one split.

    Attributes:
        cameras: one camera per image, already scaled by ``downscale``.
        image_paths: the image files, in the same order.
        images: (H, W, 3) float32 sRGB in [0, 1] (raw RGB, alpha not composited).
        masks: (H, W) float32 in [0, 1] per image, or None when no image has a
            mask (an image without alpha next to ones with alpha gets ones).
        points: (P, 3) float32 sparse points (COLMAP only), else None.
        point_colors: (P, 3) float32 colours in [0, 1] of ``points``, else None.
        extent: 1.1 × the largest distance of a camera centre from the mean
            centre (3DGS ``getNerfppNorm``).
        format: ``"nerf"``, ``"colmap"`` or ``"dtu"``.
        to_world: (4, 4) float64 transform from the returned coordinates to
            the dataset's own world frame; identity except for a DTU dataset
            loaded with ``normalize=True`` (then it is ``scale_mat``).
        ncc_scale: how much finer ``ncc_images`` are than ``images``.
        ncc_images: (s·H, s·W) float32 luma (ITU-R 601) of the masked finer
            image per view for the NCC terms, or None at ``ncc_scale`` 1
            (gs2m computes it from ``images``).
    """

    cameras: list[Camera]
    image_paths: list[Path]
    images: list[np.ndarray]
    masks: list[np.ndarray] | None
    points: np.ndarray | None
    point_colors: np.ndarray | None
    extent: float
    format: str
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))
    ncc_scale: int = 1
    ncc_images: list[np.ndarray] | None = None


@dataclass
class _Frame:
    """One view before its pixels are read.

    ``camera`` builds the full-resolution camera from the decoded image size
    (width, height); it raises InputError when the size contradicts the file.
    """

    name: str
    image_path: Path
    camera: Callable[[int, int], Camera]
    mask_path: Path | None = None


@dataclass
class _Layout:
    """What a format loader found: frames, sparse points and the frame change."""

    frames: list[_Frame]
    points: np.ndarray | None = None
    point_colors: np.ndarray | None = None
    to_world: np.ndarray = field(default_factory=lambda: np.eye(4))


def _check_folder(path: Path, what: str) -> Path:
    """Raise InputError unless ``path`` is an existing, non-empty folder."""
    if not path.exists():
        raise InputError(f"{what} {path} does not exist; check the path")
    if not path.is_dir():
        raise InputError(f"{what} {path} is not a folder; pass the folder that contains it")
    if not any(path.iterdir()):
        raise InputError(f"{what} {path} is empty; point it at the folder with the data")
    return path


def _select_split(items: list, split: str, test_every: int, where: str) -> list:
    """Pick the split from a single sorted list of items (see module doc)."""
    if test_every < 0:
        raise InputError(f"test_every must be >= 0, got {test_every}")
    if split == "all":
        return items
    if test_every == 0:
        if split == "train":
            return items
        raise InputError(
            f"{where} has no separate {split!r} split; pass test_every=8 to hold out every "
            "8th image (as 3DGS --eval), or load split='train'"
        )
    is_test = [i % test_every == 0 for i in range(len(items))]
    want_test = split in ("test", "val")
    return [item for item, held in zip(items, is_test) if held == want_test]


def _wrap(where: str, build: Callable[[], Camera]) -> Camera:
    """Build a camera, prefixing any InputError with the file it came from."""
    try:
        return build()
    except InputError as err:
        raise InputError(f"{where}: {err}") from err


def _list_images(folder: Path) -> list[Path]:
    """Image files of a folder sorted by name; raises InputError when empty."""
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in _IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"{folder}: no images ({', '.join(_IMAGE_SUFFIXES)}) found")
    return paths


def camera_extent(cameras: Sequence[Camera]) -> float:
    """3DGS scene extent: 1.1 × max distance of camera centres from their mean.

    Args:
        cameras: the cameras (at least one).

    Returns:
        The extent (0 for a single camera).
    """
    centers = np.stack([c.center for c in cameras])
    return float(1.1 * np.linalg.norm(centers - centers.mean(axis=0), axis=1).max())


def _relative_name(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` as a POSIX string (absolute if outside)."""
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.as_posix()
