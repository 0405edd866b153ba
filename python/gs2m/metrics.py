"""Evaluation metrics: mesh Chamfer distance / F-score, image PSNR and SSIM, rendered views.

Mesh metrics compare point sets sampled uniformly (area-weighted) on the
triangles of both meshes, with nearest neighbours from ``scipy.spatial.cKDTree``
(sample-to-sample distances, as the DTU and Tanks-and-Temples scripts do; the
sampling adds a bias of roughly half the sample spacing). Image metrics follow
3DGS's ``metrics.py``: PSNR ``= -10 log10(MSE)`` for data in [0, 1] and SSIM
with an 11×11 Gaussian window (σ = 1.5), zero padding, C1 = 0.01², C2 = 0.03².
:func:`evaluate_views` applies them to a trained scene's renders of a dataset's
views (the held-out test split, usually), averaging per view as 3DGS does.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Optional, Sequence, Union

import numpy as np

from .errors import InputError

__all__ = ["chamfer", "evaluate_views", "psnr", "sample_surface", "ssim"]

MeshLike = Union[Any, tuple[np.ndarray, np.ndarray], str, Path]

_DEFAULT_THRESHOLD_FRACTION = 0.005
_SSIM_WINDOW = 11
_SSIM_SIGMA = 1.5
_SSIM_C1 = 0.01**2
_SSIM_C2 = 0.03**2


def chamfer(
    mesh_a: MeshLike,
    mesh_b: MeshLike,
    *,
    samples: int = 200_000,
    threshold: float | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """Chamfer distance and F-score between a mesh and a reference mesh.

    Args:
        mesh_a: the evaluated mesh: a ``trimesh.Trimesh`` (or anything with
            ``vertices`` and ``faces``), a ``(vertices (V, 3), faces (F, 3))``
            tuple, or a mesh file path.
        mesh_b: the reference mesh, same kinds.
        samples: points sampled on each mesh.
        threshold: distance for precision / recall / F1; None uses 0.5 % of
            the diagonal of ``mesh_b``'s bounding box.
        seed: sampling seed; each mesh is sampled with a generator seeded by
            it, so a mesh compared with itself gives exactly 0.

    Returns:
        ``accuracy`` (mean distance a→b), ``completeness`` (mean b→a),
        ``chamfer`` (their mean), ``precision`` (fraction of a's samples
        within ``threshold`` of b), ``recall`` (b's within it of a), ``f1``
        (harmonic mean, 0 when both are 0) and the ``threshold`` used; all
        floats, distances in the meshes' units.

    Raises:
        InputError: unreadable path, bad arrays, a mesh without area,
            ``samples`` < 1 or ``threshold`` <= 0.
    """
    from scipy.spatial import cKDTree

    if samples < 1:
        raise InputError(f"samples must be >= 1, got {samples}")
    verts_a, faces_a = _as_mesh(mesh_a, "mesh_a")
    verts_b, faces_b = _as_mesh(mesh_b, "mesh_b")
    if threshold is None:
        diagonal = float(np.linalg.norm(verts_b.max(axis=0) - verts_b.min(axis=0)))
        threshold = _DEFAULT_THRESHOLD_FRACTION * diagonal
    if not threshold > 0:
        raise InputError(f"threshold must be > 0, got {threshold}")
    pts_a = sample_surface(verts_a, faces_a, samples, seed)
    pts_b = sample_surface(verts_b, faces_b, samples, seed)
    d_ab = cKDTree(pts_b).query(pts_a, workers=-1)[0]
    d_ba = cKDTree(pts_a).query(pts_b, workers=-1)[0]
    precision = float(np.mean(d_ab < threshold))
    recall = float(np.mean(d_ba < threshold))
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    accuracy, completeness = float(d_ab.mean()), float(d_ba.mean())
    return {
        "accuracy": accuracy,
        "completeness": completeness,
        "chamfer": 0.5 * (accuracy + completeness),
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "threshold": float(threshold),
    }


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0
) -> np.ndarray:
    """Sample points uniformly (area-weighted) on a triangle mesh.

    Args:
        vertices: (V, 3) float vertex positions.
        faces: (F, 3) integer vertex indices.
        count: number of points.
        seed: seed of the ``numpy.random.default_rng`` generator.

    Returns:
        (count, 3) float64 points.

    Raises:
        InputError: the mesh has zero total area.
    """
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    areas = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    total = float(areas.sum())
    if not total > 0:
        raise InputError("mesh has zero surface area; nothing to sample")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(areas) / total
    face = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(areas) - 1)
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[face]
    return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio for images in [0, 1].

    Args:
        a: (H, W) or (H, W, C) image, any float/int dtype (values in [0, 1]).
        b: same shape as ``a``.
        mask: optional (H, W) weights in [0, 1]; the MSE is the mask-weighted
            mean over the pixels (all channels).

    Returns:
        ``-10 log10(MSE)`` in dB; ``inf`` when the images are identical
        (no cap).

    Raises:
        InputError: shapes differ, or the mask is the wrong shape or all zero.
    """
    x, y = _pair(a, b)
    err = (x - y) ** 2
    if err.ndim == 3:
        err = err.mean(axis=2)
    if mask is None:
        mse = float(err.mean())
    else:
        w = np.asarray(mask, dtype=np.float64)
        if w.shape != err.shape:
            raise InputError(f"mask shape {w.shape} does not match the image's {err.shape}")
        if not w.sum() > 0:
            raise InputError("mask is all zero; PSNR is undefined")
        mse = float((err * w).sum() / w.sum())
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Structural similarity as in 3DGS (Gaussian 11×11, σ = 1.5, zero padding).

    Args:
        a: (H, W) or (H, W, C) image with values in [0, 1]; channels are
            filtered separately.
        b: same shape as ``a``.

    Returns:
        The mean of the SSIM map over pixels and channels (1 for identical
        images).

    Raises:
        InputError: shapes differ.
    """
    from scipy.ndimage import correlate1d

    x, y = _pair(a, b)
    offsets = np.arange(_SSIM_WINDOW) - _SSIM_WINDOW // 2
    g = np.exp(-(offsets**2) / (2 * _SSIM_SIGMA**2))
    g /= g.sum()

    def blur(img: np.ndarray) -> np.ndarray:
        out = correlate1d(img, g, axis=0, mode="constant", cval=0.0)
        return correlate1d(out, g, axis=1, mode="constant", cval=0.0)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x**2
    var_y = blur(y * y) - mu_y**2
    cov = blur(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _SSIM_C1) * (2 * cov + _SSIM_C2)
    den = (mu_x**2 + mu_y**2 + _SSIM_C1) * (var_x + var_y + _SSIM_C2)
    return float((num / den).mean())


def evaluate_views(trainer: Any, dataset: Any, *, background: Optional[Sequence[float]] = None) -> dict:
    """PSNR and SSIM of a trained scene's renders against a dataset's images.

    Each view is rendered from its camera (colours clipped to [0, 1]) and compared with its
    image. Where the dataset has masks the image is first composited over the background, as
    the training target is, so an object-only scene is scored on the object and its silhouette.
    The means are over views (3DGS's ``metrics.py``), not the PSNR of the pooled error.

    Args:
        trainer: a :class:`gs2m.Trainer` (anything with ``render(camera, background)`` returning
            a dict with ``"color"`` (H, W, 3) and, when ``background`` is None, a ``config``
            with a ``background`` field).
        dataset: a :class:`gs2m.Dataset` of the views to score, usually the held-out split:
            ``gs2m.load_dataset(path, split="test")`` at the training resolution.
        background: RGB in [0, 1] rendered behind the scene and composited behind masked
            images; None takes the training background (white for ``"white"``, black for
            ``"black"`` and ``"random"``).

    Returns:
        dict with **psnr** (dB) and **ssim**, the means over views; **num_views**; and
        **views**, one ``{"name", "psnr", "ssim"}`` per view in the dataset's order. A view
        rendered exactly has PSNR ``inf`` (and so then has the mean).

    Raises:
        InputError: the dataset has no views, or a render's size differs from its image.
    """
    if not dataset.cameras:
        raise InputError("evaluate_views: the dataset has no views")
    if background is None:
        background = (1.0, 1.0, 1.0) if getattr(trainer.config, "background", "black") == "white" else (0.0, 0.0, 0.0)
    bg = tuple(float(v) for v in background)
    masks = dataset.masks if dataset.masks is not None else [None] * len(dataset.cameras)
    views = []
    for cam, image, mask in zip(dataset.cameras, dataset.images, masks):
        target = np.asarray(image, np.float64)
        if mask is not None:
            m = np.asarray(mask, np.float64)[..., None]
            target = target * m + np.asarray(bg) * (1.0 - m)
        color = np.clip(np.asarray(trainer.render(cam, bg)["color"], np.float64), 0.0, 1.0)
        views.append({"name": cam.name, "psnr": psnr(color, target), "ssim": ssim(color, target)})
    return {
        "psnr": float(np.mean([v["psnr"] for v in views])),
        "ssim": float(np.mean([v["ssim"] for v in views])),
        "num_views": len(views),
        "views": views,
    }


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two images as float64 arrays of one (H, W) or (H, W, C) shape."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim not in (2, 3):
        raise InputError(f"images must have one (H, W[, C]) shape, got {x.shape} and {y.shape}")
    return x, y


def _as_mesh(mesh: MeshLike, what: str) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces of a mesh-like input."""
    if isinstance(mesh, (str, Path)):
        mesh = _load_mesh(Path(mesh))
    if isinstance(mesh, tuple) and len(mesh) == 2:
        verts, faces = mesh
    elif hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        verts, faces = mesh.vertices, mesh.faces
    else:
        raise InputError(
            f"{what}: expected a trimesh.Trimesh, a (vertices, faces) tuple or a mesh path, "
            f"got {type(mesh).__name__}"
        )
    verts = np.asarray(verts, dtype=np.float64)
    faces = np.asarray(faces)
    if verts.ndim != 2 or verts.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise InputError(
            f"{what}: need (V, 3) vertices and (F, 3) faces, got {verts.shape}, {faces.shape}"
        )
    if len(faces) == 0 or not np.all(np.isfinite(verts)):
        raise InputError(f"{what}: the mesh has no faces or non-finite vertices")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise InputError(f"{what}: face indices out of range [0, {len(verts)})")
    return verts, faces.astype(np.int64)


def _load_mesh(path: Path) -> Any:
    """Load a mesh file with trimesh (scenes are concatenated into one mesh)."""
    import trimesh

    if not path.is_file():
        raise InputError(f"mesh file {path} does not exist; check the path")
    try:
        return trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many exception types per format
        raise InputError(f"{path}: cannot read the mesh ({err}); export it as PLY or OBJ") from err
