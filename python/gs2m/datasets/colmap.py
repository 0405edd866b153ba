"""COLMAP workspaces: a sparse model (binary or text) and ``images/``."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np

from ..cameras import Camera
from ..errors import InputError

from .base import _check_folder, _Frame, _Layout, _select_split, _wrap

#: COLMAP's mapper defaults for a plausible camera (``Camera::HasBogusParams``).
_MIN_FOCAL_RATIO, _MAX_FOCAL_RATIO, _MAX_DISTORTION = 0.1, 10.0, 1.0



def _colmap_model_dir(root: Path) -> Path | None:
    """``sparse/0`` or ``sparse`` when it holds a cameras.bin|txt file."""
    for folder in (root / "sparse" / "0", root / "sparse"):
        if any((folder / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return folder
    return None


def _load_colmap(root: Path, split: str, test_every: int) -> _Layout:
    """Frames and sparse points of a COLMAP workspace (pinhole cameras only)."""
    import pycolmap

    model_dir = _colmap_model_dir(root)
    if model_dir is None:
        raise InputError(f"{root}: no COLMAP model (sparse/0/ or sparse/ with cameras.bin|txt)")
    image_dir = root / "images"
    _check_folder(image_dir, "COLMAP image folder")
    _check_binary_model(model_dir)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as err:  # pycolmap raises plain RuntimeError/ValueError
        raise InputError(f"{model_dir}: cannot read the COLMAP model ({err}); a file is truncated or corrupt: "
                         "restore it or re-run structure from motion") from err
    for cam in rec.cameras.values():
        where = model_dir / ("cameras.bin" if (model_dir / "cameras.bin").is_file() else "cameras.txt")
        check_colmap_intrinsics(cam, where, "the file is corrupt or the calibration failed: re-run structure from motion")
    images = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: im.name)
    if not images:
        raise InputError(f"{model_dir}: the COLMAP model has no registered images")
    frames = [_colmap_frame(rec, im, image_dir, model_dir) for im in images]
    points, colors = _colmap_points(rec)
    return _Layout(_select_split(frames, split, test_every, str(model_dir)), points, colors)


def _check_binary_model(model_dir: Path) -> None:
    """Walk each binary file of a COLMAP model by its layout before pycolmap reads it.

    pycolmap reads a ``cameras.bin``, ``images.bin`` or ``points3D.bin`` cut short without an error
    (a truncated camera comes back with cx, cy and k equal to f) or, when the cut falls inside a
    count, tries to allocate gigabytes; here every record must end inside the file and the last one
    at its end.
    """
    import pycolmap

    def camera(data: bytes, pos: int) -> int:  # i32 id, i32 model, u64 width, u64 height, f64 params[]
        _, model, _, _ = struct.unpack_from("<iiQQ", data, pos)
        try:
            count = len(pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId(model), 1.0, 1, 1).params)
        except (ValueError, TypeError, RuntimeError):
            raise struct.error(f"unknown camera model {model}") from None
        return pos + 24 + 8 * count

    def image(data: bytes, pos: int) -> int:  # u32 id, f64 q[4], f64 t[3], u32 camera, name\0, u64 n, 24 B × n
        end = data.find(b"\0", pos + 64)
        if end < 0:
            raise struct.error("no end to an image name")
        (points,) = struct.unpack_from("<Q", data, end + 1)
        return end + 9 + 24 * points

    def point(data: bytes, pos: int) -> int:  # u64 id, f64 xyz[3], u8 rgb[3], f64 error, u64 n, 8 B × n
        (track,) = struct.unpack_from("<Q", data, pos + 43)
        return pos + 51 + 8 * track

    for name, record in (("cameras.bin", camera), ("images.bin", image), ("points3D.bin", point)):
        path = model_dir / name
        if not path.is_file():
            continue
        data = path.read_bytes()
        try:
            (count,) = struct.unpack_from("<Q", data)
            pos = 8
            for _ in range(count):
                pos = record(data, pos)
                if pos > len(data):
                    break
            if pos != len(data):
                raise struct.error(f"its records end at byte {pos}")
        except struct.error as err:
            raise InputError(
                f"{path}: the file is {len(data)} bytes and does not hold what it declares ({err}); it is "
                "truncated or corrupt. Restore it from the SfM run or re-run structure from motion"
            ) from None


def check_colmap_intrinsics(cam: Any, where: str | Path, fix: str) -> None:
    """Refuse a COLMAP camera with non-finite or implausible parameters (COLMAP's own test:
    focal length within 0.1–10× the image size, distortion coefficients below 1), naming the file."""
    params = np.asarray(cam.params, dtype=np.float64)
    if not np.all(np.isfinite(params)) or cam.width <= 0 or cam.height <= 0 \
            or cam.has_bogus_params(_MIN_FOCAL_RATIO, _MAX_FOCAL_RATIO, _MAX_DISTORTION):
        raise InputError(
            f"{where}: camera {cam.camera_id} ({cam.model.name} {cam.width}x{cam.height}, "
            f"{cam.params_info} = {', '.join(f'{v:g}' for v in params)}) has implausible intrinsics; {fix}"
        )


def _colmap_frame(rec: Any, image: Any, image_dir: Path, model_dir: Path) -> _Frame:
    """One registered COLMAP image as a _Frame."""
    cam = rec.cameras[image.camera_id]
    K = _colmap_intrinsics(cam, model_dir)
    pose = image.cam_from_world()
    R, t = pose.rotation.matrix(), np.asarray(pose.translation)
    image_path = image_dir / image.name
    if not image_path.is_file():
        raise InputError(
            f"{model_dir}: image {image.name!r} of the model is missing from {image_dir}; "
            "restore it or re-run the reconstruction"
        )
    where = f"{model_dir} image {image.name!r}"

    def build(width: int, height: int) -> Camera:
        if (width, height) != (cam.width, cam.height):
            raise InputError(
                f"{image_path}: image is {width}x{height} but its COLMAP camera is "
                f"{cam.width}x{cam.height}; use the images the model was built from"
            )
        return _wrap(where, lambda: Camera.from_rt(K, R, t, width, height, image.name))

    return _Frame(image.name, image_path, build)


def _colmap_intrinsics(cam: Any, model_dir: Path) -> np.ndarray:
    """K of a PINHOLE / SIMPLE_PINHOLE COLMAP camera; other models are rejected."""
    model = cam.model.name
    p = np.asarray(cam.params, dtype=np.float64)
    if model == "PINHOLE":
        fx, fy, cx, cy = p
    elif model == "SIMPLE_PINHOLE":
        fx, cx, cy = p
        fy = fx
    else:
        raise InputError(
            f"{model_dir}: camera {cam.camera_id} uses the {model} model, but gs2m needs "
            "undistorted PINHOLE or SIMPLE_PINHOLE cameras. Undistort first: "
            "`gs2m reconstruct` does it, or run `colmap image_undistorter --image_path IMAGES "
            "--input_path SPARSE --output_path OUT` and load OUT"
        )
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _colmap_points(rec: Any) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(P, 3) float32 points and colours in [0, 1] of a reconstruction."""
    pts = list(rec.points3D.values())
    if not pts:
        return None, None
    xyz = np.array([p.xyz for p in pts], dtype=np.float32)
    rgb = np.array([p.color for p in pts], dtype=np.float32) / 255.0
    return xyz, rgb

