"""Mesh metrics: Chamfer distance and F-score between point sets sampled on both surfaces."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from ..errors import InputError

MeshLike = Union[Any, tuple[np.ndarray, np.ndarray], str, Path]

_DEFAULT_THRESHOLD_FRACTION = 0.005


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


def _as_points(points: Any, what: str) -> np.ndarray:
    """(N, 3) float64 points of an array, a geometry with vertices or a point / mesh file."""
    if isinstance(points, (str, Path)):
        points = _load_geometry(Path(points))
    pts = np.asarray(points.vertices if hasattr(points, "vertices") else points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise InputError(f"{what}: expected (N, 3) points (N >= 1), got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise InputError(f"{what}: the points must be finite")
    return pts


def _as_points_or_mesh(mesh: Any, what: str) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """(vertices, faces) of a mesh, or (points, None) of a point cloud."""
    if isinstance(mesh, (str, Path)):
        mesh = _load_geometry(Path(mesh))
    faces = mesh[1] if isinstance(mesh, tuple) and len(mesh) == 2 else getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        points = mesh[0] if isinstance(mesh, tuple) else getattr(mesh, "vertices", mesh)
        return _as_points(points, what), None
    return _as_mesh(mesh, what)


def _load_geometry(path: Path) -> Any:
    """A mesh or point cloud file loaded with trimesh (a scene becomes one mesh)."""
    import trimesh

    if not path.is_file():
        raise InputError(f"{path}: the file does not exist; check the path")
    try:
        geometry = trimesh.load(path, process=False)
        if isinstance(geometry, trimesh.Scene):
            geometry = trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many exception types per format
        raise InputError(f"{path}: cannot read it ({err}); export it as PLY") from err
    return geometry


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
