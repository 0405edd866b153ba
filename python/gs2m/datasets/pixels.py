"""Pixels: decoding, sizes, masks (alpha or a masks folder), downscaling and the NCC gray images."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import InputError

from .base import Dataset, ImageReader, _check_folder, _Frame, camera_extent, logger



def _default_reader() -> ImageReader:
    """The core's image decoder, imported only when needed."""
    from ..images import read_image

    return read_image


def _resolve_mask_dir(masks: str | Path, root: Path) -> Path:
    """A masks folder: relative paths are tried against the dataset first."""
    mask_dir = Path(masks)
    if not mask_dir.is_absolute() and (root / mask_dir).is_dir():
        mask_dir = root / mask_dir
    return _check_folder(mask_dir, "masks folder")


def _read_views(
    frames: list[_Frame], reader: ImageReader, mask_dir: Path | None, factor: int, ncc_scale: int
) -> tuple[list[Camera], list[np.ndarray], list[np.ndarray] | None, list[np.ndarray] | None]:
    """Decode, check sizes, build cameras, extract masks, downscale, and the NCC gray images."""
    cameras, images, masks, grays = [], [], [], []
    first: tuple[Path, tuple[int, int]] | None = None
    for frame in frames:
        raw = _decode(reader, frame.image_path)
        size = (raw.shape[1], raw.shape[0])
        if first is None:
            first = (frame.image_path, size)
        elif size != first[1]:
            raise InputError(
                f"{frame.image_path}: image is {size[0]}x{size[1]} but {first[0]} is "
                f"{first[1][0]}x{first[1][1]}; all images of a split must have one size "
                "(resize or crop them consistently)"
            )
        camera = frame.camera(*size)
        cameras.append(camera.scaled(1.0 / factor) if factor > 1 else camera)
        mask = _frame_mask(frame, raw, reader, mask_dir)
        rgb = _rgb(raw).astype(np.float32) / 255.0
        image, small, gray = _scaled_view(rgb, mask, factor, ncc_scale, frame.image_path, not images)
        images.append(image)
        masks.append(small)
        grays.append(gray)
    return cameras, images, _fill_masks(masks, images), None if ncc_scale == 1 else grays


def default_ncc_scale(factor: int) -> int:
    """The NCC gray images' scale for a downscale factor: 2 when it is even, else 1."""
    return 2 if factor % 2 == 0 else 1


def _check_ncc_scale(ncc_scale: int | None, factor: int) -> int:
    """Validate ``ncc_scale`` against the downscale factor (None: the default)."""
    if ncc_scale is None:
        return default_ncc_scale(factor)
    if isinstance(ncc_scale, bool) or not isinstance(ncc_scale, (int, np.integer)) or not 1 <= ncc_scale <= 4 \
            or factor % ncc_scale:
        raise InputError(f"ncc_scale must be 1..4 and divide downscale {factor}, got {ncc_scale!r}")
    return int(ncc_scale)


def _scaled_view(
    rgb: np.ndarray, mask: np.ndarray | None, factor: int, ncc_scale: int, path: Path, warn: bool
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Image and mask downscaled by ``factor``, and the gray image ``ncc_scale`` times finer
    (luma × mask, from ``factor / ncc_scale`` blocks; None at scale 1). ``warn``: log the crop
    (once per dataset: its images share one size)."""
    image = _downscale(rgb, factor, path)
    rows, cols = image.shape[0] * factor, image.shape[1] * factor
    if warn and (rows, cols) != rgb.shape[:2]:
        logger.warning(
            "%s: %dx%d is not divisible by %d; dropping the right/bottom %d columns and %d rows of every image",
            path, rgb.shape[1], rgb.shape[0], factor, rgb.shape[1] - cols, rgb.shape[0] - rows,
        )
    small = None if mask is None else _downscale(mask, factor, path)
    if ncc_scale == 1:
        return image, small, None
    fine = factor // ncc_scale
    gray = _downscale(rgb[:rows, :cols] @ _LUMA, fine, path)
    if mask is not None:
        gray *= _downscale(mask[:rows, :cols], fine, path)
    return image, small, gray


def downscale_dataset(data: Dataset, factor: int) -> Dataset:
    """A full-resolution dataset downscaled by ``factor``, with NCC gray images at the default scale."""
    if factor == 1:
        return data
    fine = default_ncc_scale(factor)
    masks = data.masks or [None] * len(data.images)
    views = [_scaled_view(im, m, factor, fine, p, i == 0)
             for i, (im, m, p) in enumerate(zip(data.images, masks, data.image_paths))]
    cams = [c.scaled(1.0 / factor) for c in data.cameras]
    return replace(
        data,
        cameras=cams,
        images=[v[0] for v in views],
        masks=None if data.masks is None else [v[1] for v in views],
        extent=camera_extent(cams),
        ncc_scale=fine,
        ncc_images=None if fine == 1 else [v[2] for v in views],
    )


def _decode(reader: ImageReader, path: Path) -> np.ndarray:
    """Call the reader and check it returned (H, W[, C]) uint8 with C in {1, 3, 4}."""
    raw = np.asarray(reader(path))
    if raw.ndim == 2:
        raw = raw[:, :, None]
    if raw.dtype != np.uint8 or raw.ndim != 3 or raw.shape[2] not in (1, 3, 4):
        raise InputError(
            f"{path}: expected an 8-bit grey, RGB or RGBA image, got dtype {raw.dtype} shape "
            f"{raw.shape}; convert it to 8-bit PNG or JPEG"
        )
    return raw


def _rgb(raw: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB of a grey/RGB/RGBA uint8 image (alpha dropped)."""
    return np.repeat(raw, 3, axis=2) if raw.shape[2] == 1 else raw[:, :, :3]


#: ITU-R 601 luma weights (gs2m's NCC gray, as the reference's).
_LUMA = np.array([0.299, 0.587, 0.114], np.float32)


def _luma(raw: np.ndarray) -> np.ndarray:
    """(H, W) float32 in [0, 1]: grey as is, RGB(A) as ITU-R 601 luma (PIL "L")."""
    if raw.shape[2] == 1:
        return raw[:, :, 0].astype(np.float32) / 255.0
    return (raw[:, :, :3].astype(np.float32) @ _LUMA) / 255.0


def _frame_mask(
    frame: _Frame, raw: np.ndarray, reader: ImageReader, mask_dir: Path | None
) -> np.ndarray | None:
    """Mask of a view: masks folder, then the frame's mask file, then alpha."""
    path: Path | None
    if mask_dir is not None:
        path = mask_dir / f"{frame.image_path.stem}.png"
        if not path.is_file():
            raise InputError(f"{mask_dir}: no mask {path.name} for image {frame.image_path}")
    else:
        path = frame.mask_path
    if path is not None:
        mask_raw = _decode(reader, path)
        if mask_raw.shape[:2] != raw.shape[:2]:
            raise InputError(
                f"{path}: mask is {mask_raw.shape[1]}x{mask_raw.shape[0]} but image "
                f"{frame.image_path} is {raw.shape[1]}x{raw.shape[0]}; masks must match"
            )
        return _luma(mask_raw)
    if raw.shape[2] == 4:
        return raw[:, :, 3].astype(np.float32) / 255.0
    return None


def _fill_masks(
    masks: list[np.ndarray | None], images: list[np.ndarray]
) -> list[np.ndarray] | None:
    """None when no view has a mask, else ones for the views without one."""
    if all(m is None for m in masks):
        return None
    return [np.ones(img.shape[:2], np.float32) if m is None else m for m, img in zip(masks, images)]


def _downscale(image: np.ndarray, factor: int, path: Path) -> np.ndarray:
    """Average ``factor × factor`` blocks of an (H, W) or (H, W, C) float32 array."""
    if factor == 1:
        return image
    height, width = image.shape[0] // factor, image.shape[1] // factor
    if height == 0 or width == 0:
        raise InputError(
            f"{path}: image {image.shape[1]}x{image.shape[0]} is smaller than downscale {factor}"
        )
    crop = image[: height * factor, : width * factor]
    blocks = crop.reshape(height, factor, width, factor, *image.shape[2:])
    return blocks.mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
