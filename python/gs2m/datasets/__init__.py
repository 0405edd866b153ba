"""Dataset loaders: NeRF-synthetic / nerfstudio, COLMAP and IDR/DTU layouts, a module each
(:mod:`.nerf`, :mod:`.colmap`, :mod:`.dtu`), with the pixels (decoding, masks, downscaling, the
NCC gray images) in :mod:`.pixels` and what they share in :mod:`.base`.

Every loader returns cameras in the OpenCV convention of
:mod:`gs2m.cameras` (world-to-camera, x right / y down / z forward, pixel
(0, 0)'s centre at (0.5, 0.5)) together with the decoded images.

Formats (detected in this order, or forced with ``format=``):

- ``"colmap"``: ``sparse/0/`` or ``sparse/`` with ``cameras``/``images``/
  ``points3D`` ``.bin`` or ``.txt``, images in ``images/``. Only PINHOLE and
  SIMPLE_PINHOLE cameras; COLMAP's principal point is kept as is.
- ``"nerf"``: ``transforms_{split}.json`` (NeRF-synthetic) or
  ``transforms.json`` (nerfstudio). ``transform_matrix`` is camera-to-world in
  OpenGL axes; columns 1 and 2 of its rotation are negated to get OpenCV axes.
- ``"dtu"``: ``cameras_sphere.npz`` (or ``cameras.npz``) with
  ``world_mat_i = K [R | t]`` (and ``scale_mat_i``), images in ``image/`` or
  ``images/`` sorted by name, optional masks in ``mask/``.

Splits: ``"train"``, ``"test"``, ``"val"`` or ``"all"``. NeRF-synthetic has a
file per split (``"all"`` = train + test, as 3DGS without ``--eval``). The
single-list formats (COLMAP, DTU, nerfstudio ``transforms.json``) return
every image for ``"train"`` and ``"all"`` unless ``test_every = N > 0``, in
which case image ``i`` (sorted order) is a test image when ``i % N == 0``
(3DGS ``--eval`` uses N = 8) and a train image otherwise.

Downscaling by an integer factor ``f`` averages ``f × f`` pixel blocks. When
the size is not divisible by ``f`` the last ``W mod f`` columns and
``H mod f`` rows are dropped first (a warning is logged); since the crop is at
the right/bottom edge, ``K' = K`` with its first two rows divided by ``f``
stays exact. The multi-view NCC terms compare gray patches of the finer
originals, as GS-2M samples them at the original resolution of its ``-r 2``
runs: with ``ncc_scale = s`` (default 2 when ``f`` is even, else 1) the
dataset keeps a gray image at ``s`` times the training size, averaged from
``f/s × f/s`` blocks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .base import Dataset, ImageReader, _check_folder, camera_extent
from .colmap import _colmap_model_dir, _load_colmap, check_colmap_intrinsics
from .dtu import _DTU_NPZ, _load_dtu, decompose_projection
from .nerf import _load_nerf
from .pixels import _check_ncc_scale, _default_reader, _read_views, _resolve_mask_dir, default_ncc_scale, downscale_dataset

__all__ = [
    "Dataset",
    "camera_extent",
    "check_colmap_intrinsics",
    "decompose_projection",
    "default_ncc_scale",
    "detect_format",
    "downscale_dataset",
    "load_dataset",
]

_SPLITS = ("train", "test", "val", "all")
_FORMAT_ALIASES = {
    "nerf": "nerf",
    "blender": "nerf",
    "nerfstudio": "nerf",
    "colmap": "colmap",
    "dtu": "dtu",
    "idr": "dtu",
    "neus": "dtu",
}


def load_dataset(
    path: str | Path,
    split: str = "train",
    downscale: int = 1,
    masks: str | Path | None = None,
    read_image: ImageReader | None = None,
    *,
    format: str | None = None,
    test_every: int = 0,
    normalize: bool = False,
    ncc_scale: int | None = None,
) -> Dataset:
    """Load the cameras and images of a dataset folder.

    Args:
        path: the dataset folder.
        split: ``"train"``, ``"test"``, ``"val"`` or ``"all"`` (see module doc).
        downscale: integer factor ≥ 1 applied to images, masks and K.
        masks: optional folder of masks named ``<image stem>.png`` (relative
            paths are tried against ``path`` first, then the working
            directory); read as luminance, they take precedence over alpha.
        read_image: ``path -> (H, W, C) uint8`` with C in {1, 3, 4}; defaults
            to :func:`gs2m.images.read_image`.
        format: ``"nerf"``, ``"colmap"`` or ``"dtu"`` (aliases: blender,
            nerfstudio, idr, neus) to skip detection.
        test_every: hold-out period for the single-list formats (0 = none).
        normalize: DTU only. False (default) returns cameras in the frame of
            ``world_mat`` (the dataset's world); True multiplies by
            ``scale_mat`` so the object lies in the unit sphere and sets
            ``Dataset.to_world = scale_mat``.
        ncc_scale: resolution of the NCC gray images relative to the
            training images, a divisor of ``downscale`` up to 4; default 2
            when ``downscale`` is even, else 1 (see module doc).

    Returns:
        The dataset.

    Raises:
        InputError: missing or empty folder, unknown format, missing images
            or frames, invalid matrices, mixed image sizes, unsupported
            camera model, bad arguments.
    """
    root = _check_folder(Path(path), "dataset folder")
    if split not in _SPLITS:
        raise InputError(f"split must be one of {_SPLITS}, got {split!r}")
    factor = _check_downscale(downscale)
    fine = _check_ncc_scale(ncc_scale, factor)
    fmt = _resolve_format(root, format)
    if normalize and fmt != "dtu":
        raise InputError(f"{root}: normalize=True only applies to DTU datasets, this is {fmt!r}")
    if fmt == "nerf":
        layout = _load_nerf(root, split, test_every)
    elif fmt == "colmap":
        layout = _load_colmap(root, split, test_every)
    else:
        layout = _load_dtu(root, split, test_every, normalize)
    if not layout.frames:
        raise InputError(f"{root}: split {split!r} has no images; check the split name")
    reader = read_image if read_image is not None else _default_reader()
    mask_dir = _resolve_mask_dir(masks, root) if masks is not None else None
    cameras, images, mask_list, grays = _read_views(layout.frames, reader, mask_dir, factor, fine)
    return Dataset(
        cameras=cameras,
        image_paths=[f.image_path for f in layout.frames],
        images=images,
        masks=mask_list,
        points=layout.points,
        point_colors=layout.point_colors,
        extent=camera_extent(cameras),
        format=fmt,
        to_world=layout.to_world,
        ncc_scale=fine,
        ncc_images=grays,
    )


def detect_format(root: str | Path) -> str:
    """Detect a dataset folder's layout.

    Args:
        root: the dataset folder.

    Returns:
        ``"colmap"``, ``"nerf"`` or ``"dtu"``.

    Raises:
        InputError: none of the known layouts is present (the message lists
            what was looked for).
    """
    root = Path(root)
    if _colmap_model_dir(root) is not None:
        return "colmap"
    if (root / "transforms.json").is_file() or any(root.glob("transforms_*.json")):
        return "nerf"
    if any((root / name).is_file() for name in _DTU_NPZ):
        return "dtu"
    raise InputError(
        f"{root}: unknown dataset layout. Looked for a COLMAP model "
        "(sparse/0/ or sparse/ with cameras.bin|txt), NeRF transforms "
        "(transforms_train.json or transforms.json) and IDR/DTU cameras "
        "(cameras_sphere.npz or cameras.npz). For a folder of photos, run "
        "`gs2m reconstruct` (structure from motion) first"
    )


# --------------------------------------------------------------------------- format detection


def _resolve_format(root: Path, forced: str | None) -> str:
    """Return the canonical format name, detecting it when not forced."""
    if forced is None or forced == "auto":
        return detect_format(root)
    fmt = _FORMAT_ALIASES.get(forced.lower())
    if fmt is None:
        raise InputError(f"format must be one of {sorted(set(_FORMAT_ALIASES))}, got {forced!r}")
    return fmt


def _check_downscale(downscale: int) -> int:
    """Validate the integer downscale factor."""
    if isinstance(downscale, bool) or not isinstance(downscale, (int, np.integer)) or downscale < 1:
        raise InputError(f"downscale must be an integer >= 1, got {downscale!r}")
    return int(downscale)

