"""Dataset loaders: NeRF-synthetic / nerfstudio, COLMAP and IDR/DTU layouts.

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

import json
import logging
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .cameras import Camera
from .errors import InputError

__all__ = ["Dataset", "detect_format", "load_dataset"]

logger = logging.getLogger("gs2m")

ImageReader = Callable[[Path], np.ndarray]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".PNG", ".JPG", ".JPEG")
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
_DTU_NPZ = ("cameras_sphere.npz", "cameras.npz")
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
_SKEW_NOISE = 1e-6
#: COLMAP's mapper defaults for a plausible camera (``Camera::HasBogusParams``).
_MIN_FOCAL_RATIO, _MAX_FOCAL_RATIO, _MAX_DISTORTION = 0.1, 10.0, 1.0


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


def camera_extent(cameras: Sequence[Camera]) -> float:
    """3DGS scene extent: 1.1 × max distance of camera centres from their mean.

    Args:
        cameras: the cameras (at least one).

    Returns:
        The extent (0 for a single camera).
    """
    centers = np.stack([c.center for c in cameras])
    return float(1.1 * np.linalg.norm(centers - centers.mean(axis=0), axis=1).max())


def decompose_projection(P: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a 3x4 projection ``P ~ K [R | t]`` with an RQ decomposition.

    Args:
        P: (3, 4) or (4, 4) projection matrix, defined up to scale.
        where: what ``P`` is (file and key), for error messages.

    A rotation stored in limited precision (e.g. float32, |R Rᵀ - I| ~ 1e-8)
    comes back as a skew ``K[0, 1]`` ~ 1e-8·fx; a skew below 1e-6·fx is such
    noise and is set to 0.

    Returns:
        ``(K, R, t)``: (3, 3) intrinsics with positive diagonal and
        ``K[2, 2] = 1``, (3, 3) rotation with det +1, (3,) translation.

    Raises:
        InputError: ``P`` has the wrong shape, is not finite or singular.
    """
    from scipy.linalg import rq

    P = np.asarray(P, dtype=np.float64)
    if P.shape not in ((3, 4), (4, 4)) or not np.all(np.isfinite(P)):
        raise InputError(f"{where}: projection must be a finite 3x4 or 4x4 matrix, got {P.shape}")
    M, p4 = P[:3, :3], P[:3, 3]
    if abs(np.linalg.det(M)) < 1e-12 * max(1.0, np.abs(M).max()) ** 3:
        raise InputError(f"{where}: the 3x3 block of the projection is singular; fix the file")
    K, R = rq(M)
    signs = np.diag(np.sign(np.diag(K)))
    K, R = K @ signs, signs @ R
    if np.linalg.det(R) < 0:  # P is homogeneous: decompose -P instead
        R, p4 = -R, -p4
    t = np.linalg.solve(K, p4)
    K = K / K[2, 2]
    if abs(K[0, 1]) < _SKEW_NOISE * K[0, 0]:
        K[0, 1] = 0.0
    return K, R, t


# --------------------------------------------------------------------------- format detection


def _resolve_format(root: Path, forced: str | None) -> str:
    """Return the canonical format name, detecting it when not forced."""
    if forced is None or forced == "auto":
        return detect_format(root)
    fmt = _FORMAT_ALIASES.get(forced.lower())
    if fmt is None:
        raise InputError(f"format must be one of {sorted(set(_FORMAT_ALIASES))}, got {forced!r}")
    return fmt


def _check_folder(path: Path, what: str) -> Path:
    """Raise InputError unless ``path`` is an existing, non-empty folder."""
    if not path.exists():
        raise InputError(f"{what} {path} does not exist; check the path")
    if not path.is_dir():
        raise InputError(f"{what} {path} is not a folder; pass the folder that contains it")
    if not any(path.iterdir()):
        raise InputError(f"{what} {path} is empty; point it at the folder with the data")
    return path


def _check_downscale(downscale: int) -> int:
    """Validate the integer downscale factor."""
    if isinstance(downscale, bool) or not isinstance(downscale, (int, np.integer)) or downscale < 1:
        raise InputError(f"downscale must be an integer >= 1, got {downscale!r}")
    return int(downscale)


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


# --------------------------------------------------------------------------- NeRF / nerfstudio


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


def _relative_name(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` as a POSIX string (absolute if outside)."""
    try:
        return path.resolve().relative_to(root.resolve()).as_posix()
    except ValueError:
        return path.as_posix()


# --------------------------------------------------------------------------- COLMAP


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


# --------------------------------------------------------------------------- IDR / DTU


def _load_dtu(root: Path, split: str, test_every: int, normalize: bool) -> _Layout:
    """Frames of an IDR/NeuS/DTU folder (``cameras_sphere.npz`` + ``image/``)."""
    npz_path = next((root / n for n in _DTU_NPZ if (root / n).is_file()), None)
    if npz_path is None:
        raise InputError(f"{root}: no {' or '.join(_DTU_NPZ)} found")
    image_dir = next((root / n for n in ("image", "images") if (root / n).is_dir()), None)
    if image_dir is None:
        raise InputError(f"{root}: no image/ or images/ folder next to {npz_path.name}")
    paths = _list_images(image_dir)
    mats = _read_npz(npz_path)
    to_world = _dtu_scale_mat(mats, len(paths), npz_path) if normalize else np.eye(4)
    mask_dir = root / "mask"
    frames = []
    for index, path in enumerate(paths):
        key = f"world_mat_{index}"
        if key not in mats:
            raise InputError(
                f"{npz_path}: missing {key} for image {path.name} ({len(paths)} images in "
                f"{image_dir}); every image needs a world_mat"
            )
        K, R, t = decompose_projection(mats[key] @ to_world, f"{npz_path} {key}")
        name = _relative_name(path, root)
        mask = _dtu_mask(mask_dir, path) if mask_dir.is_dir() else None
        frames.append(_Frame(name, path, _dtu_builder(K, R, t, name, f"{npz_path} {key}"), mask))
    extra = sum(1 for k in mats if k.startswith("world_mat_")) - len(paths)
    if extra > 0:
        logger.warning("%s has %d more world_mat entries than images; ignored", npz_path, extra)
    return _Layout(_select_split(frames, split, test_every, str(npz_path)), to_world=to_world)


def _read_npz(npz_path: Path) -> dict[str, np.ndarray]:
    """All arrays of an npz file, as float64."""
    try:
        with np.load(npz_path) as data:
            return {k: np.asarray(data[k], dtype=np.float64) for k in data.files}
    except (OSError, ValueError) as err:
        raise InputError(f"{npz_path}: cannot read ({err}); fix or regenerate the file") from err


def _dtu_scale_mat(mats: dict[str, np.ndarray], count: int, npz_path: Path) -> np.ndarray:
    """The shared ``scale_mat`` (normalised -> world); all images must agree."""
    if "scale_mat_0" not in mats:
        raise InputError(f"{npz_path}: normalize=True needs scale_mat_0, which is missing")
    scale = mats["scale_mat_0"]
    for index in range(count):
        other = mats.get(f"scale_mat_{index}", scale)
        if other.shape != (4, 4) or not np.allclose(other, scale):
            raise InputError(
                f"{npz_path}: scale_mat_{index} differs from scale_mat_0; the normalised frame "
                "must be shared by all cameras (load with normalize=False)"
            )
    if not np.all(np.isfinite(scale)) or abs(np.linalg.det(scale[:3, :3])) < 1e-12:
        raise InputError(f"{npz_path}: scale_mat_0 is not an invertible finite matrix")
    return scale


def _dtu_builder(
    K: np.ndarray, R: np.ndarray, t: np.ndarray, name: str, where: str
) -> Callable[[int, int], Camera]:
    """Builder of a decomposed DTU camera (the npz has no image size)."""

    def build(width: int, height: int) -> Camera:
        return _wrap(where, lambda: Camera.from_rt(K, R, t, width, height, name))

    return build


def _dtu_mask(mask_dir: Path, image_path: Path) -> Path:
    """``mask/<name>`` or ``mask/<stem>.png`` for a DTU image."""
    for candidate in (mask_dir / image_path.name, mask_dir / f"{image_path.stem}.png"):
        if candidate.is_file():
            return candidate
    raise InputError(
        f"{mask_dir}: no mask for {image_path.name} (looked for {image_path.name} and "
        f"{image_path.stem}.png); add it or remove the mask/ folder"
    )


def _list_images(folder: Path) -> list[Path]:
    """Image files of a folder sorted by name; raises InputError when empty."""
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in _IMAGE_SUFFIXES)
    if not paths:
        raise InputError(f"{folder}: no images ({', '.join(_IMAGE_SUFFIXES)}) found")
    return paths


# --------------------------------------------------------------------------- pixels


def _default_reader() -> ImageReader:
    """The core's image decoder, imported only when needed."""
    from .images import read_image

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
