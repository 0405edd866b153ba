"""IDR / NeuS / DTU folders: ``cameras_sphere.npz`` with ``world_mat_i = K [R | t]`` and ``image/``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..cameras import Camera
from ..errors import InputError

from .base import _Frame, _Layout, _list_images, _relative_name, _select_split, _wrap, logger

_DTU_NPZ = ("cameras_sphere.npz", "cameras.npz")
_SKEW_NOISE = 1e-6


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

