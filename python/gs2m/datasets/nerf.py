"""NeRF-synthetic (``transforms_{split}.json``) and nerfstudio (``transforms.json``) layouts."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import InputError

from .base import _IMAGE_SUFFIXES, _Frame, _Layout, _relative_name, _select_split, _wrap

_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")



def _load_nerf(root: Path, split: str, test_every: int) -> _Layout:
    """Frames of a NeRF-synthetic or nerfstudio transforms file."""
    per_split = [root / f"transforms_{s}.json" for s in ("train", "test", "val")]
    single = root / "transforms.json"
    if any(p.is_file() for p in per_split):
        names = [split]
        if split == "all":  # train + test (those present), as 3DGS without --eval
            names = [s for s in ("train", "test") if (root / f"transforms_{s}.json").is_file()]
        frames: list[_Frame] = []
        for name in names:
            file = root / f"transforms_{name}.json"
            if not file.is_file():
                raise InputError(
                    f"{file} not found (split {split!r}); present: "
                    f"{[p.name for p in per_split if p.is_file()]}"
                )
            frames += _nerf_frames(root, file, _read_json(file)["frames"])
        return _Layout(frames)
    if single.is_file():
        frames = _nerf_frames(root, single, _read_json(single)["frames"])
        return _Layout(_select_split(frames, split, test_every, str(single)))
    raise InputError(f"{root}: no transforms_{split}.json or transforms.json found")


def _read_json(file: Path) -> dict:
    """Read a transforms file and check it has a non-empty ``frames`` list."""
    try:
        meta = json.loads(file.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise InputError(f"{file}: cannot read JSON ({err}); fix or regenerate the file") from err
    frames = meta.get("frames") if isinstance(meta, dict) else None
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{file}: no 'frames' list (or it is empty); every view needs a frame")
    for frame in frames:
        for key, value in meta.items():
            if key != "frames":
                frame.setdefault(key, value)
    return meta


def _nerf_frames(root: Path, file: Path, frames: list[dict]) -> list[_Frame]:
    """Turn transforms-file frames (with top-level keys merged in) into _Frames."""
    out = []
    for index, frame in enumerate(frames):
        where = f"{file} frame {index}"
        if "file_path" not in frame or "transform_matrix" not in frame:
            raise InputError(f"{where}: needs 'file_path' and 'transform_matrix'")
        _check_nerf_distortion(frame, where)
        image_path = _find_image(root, frame["file_path"], where)
        name = _relative_name(image_path, root)
        c2w = np.array(frame["transform_matrix"], dtype=np.float64)
        if c2w.shape != (4, 4):
            raise InputError(f"{where}: transform_matrix must be 4x4, got shape {c2w.shape}")
        c2w[:3, 1:3] *= -1.0  # OpenGL (y up, z back) -> OpenCV (y down, z forward)
        mask_path = _nerf_mask_path(root, frame, image_path, where)
        build = _nerf_camera_builder(frame, c2w, name, where)
        out.append(_Frame(name, image_path, build, mask_path))
    return out


def _check_nerf_distortion(frame: dict, where: str) -> None:
    """Reject distorted or non-pinhole nerfstudio cameras."""
    model = str(frame.get("camera_model", "OPENCV")).upper()
    coeffs = {k: float(frame[k]) for k in _DISTORTION_KEYS if k in frame}
    if model not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE") or any(coeffs.values()):
        raise InputError(
            f"{where}: camera_model {model} with distortion {coeffs} is not supported; gs2m "
            "needs undistorted pinhole images: undistort them first (e.g. run COLMAP's "
            "image_undistorter and load the COLMAP output)"
        )


def _nerf_camera_builder(
    frame: dict, c2w: np.ndarray, name: str, where: str
) -> Callable[[int, int], Camera]:
    """Return the builder of a transforms-file camera given the image size."""

    def build(width: int, height: int) -> Camera:
        for key, actual in (("w", width), ("h", height)):
            if key in frame and int(frame[key]) != actual:
                raise InputError(
                    f"{where}: '{key}' is {frame[key]} but the image is {width}x{height}; "
                    "fix the transforms file or the image"
                )
        fx = _nerf_focal(frame, "fl_x", "camera_angle_x", width, where)
        fy = _nerf_focal(frame, "fl_y", "camera_angle_y", height, where, fallback=fx)
        cx = float(frame.get("cx", width / 2.0))
        cy = float(frame.get("cy", height / 2.0))
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return _wrap(where, lambda: Camera.from_c2w(K, c2w, width, height, name))

    return build


def _nerf_focal(
    frame: dict, fl_key: str, angle_key: str, size: int, where: str, fallback: float | None = None
) -> float:
    """Focal length from ``fl_*`` or a field-of-view angle (radians)."""
    if fl_key in frame:
        return float(frame[fl_key])
    if angle_key in frame:
        return 0.5 * size / math.tan(0.5 * float(frame[angle_key]))
    if fallback is not None:
        return fallback
    raise InputError(f"{where}: needs '{fl_key}' or '{angle_key}' for the focal length")


def _find_image(root: Path, file_path: str, where: str) -> Path:
    """Resolve a frame's file_path (relative to the dataset), with or without extension."""
    candidates = [root / file_path] + [root / (file_path + s) for s in _IMAGE_SUFFIXES]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise InputError(
        f"{where}: image {file_path!r} not found (tried {candidates[0]} and extensions "
        f"{', '.join(_IMAGE_SUFFIXES)}); add the image or fix file_path"
    )


def _nerf_mask_path(root: Path, frame: dict, image_path: Path, where: str) -> Path | None:
    """nerfstudio ``mask_path`` or a NeRF-synthetic ``<stem>_alpha.png`` beside the image."""
    if "mask_path" in frame:
        mask = root / frame["mask_path"]
        if not mask.is_file():
            raise InputError(f"{where}: mask_path {mask} not found; add it or remove the key")
        return mask
    alpha = image_path.with_name(image_path.stem + "_alpha.png")
    return alpha if alpha.is_file() else None


