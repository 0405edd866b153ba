"""The DTU MVS 2014 protocol: observation mask, ground plane, 0.2 mm down-sampling, 20 mm cut-off."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence, Union

import numpy as np

from ..errors import InputError
from .mesh import _DEFAULT_THRESHOLD_FRACTION, _as_points, _as_points_or_mesh


@dataclass(frozen=True)
class DtuProtocol:
    """The files and parameters of the DTU MVS 2014 evaluation (see :func:`dtu_chamfer`).

    Attributes:
        obs_mask: ``ObsMask/ObsMask{scan}_10.mat`` of DTU's SampleSet (keys ``ObsMask``, the
            voxel grid of observed space; ``BB``, its (2, 3) bounding box; ``Res``, the voxel
            size in mm).
        plane: ``ObsMask/Plane{scan}.mat`` (key ``P``, the ground plane ``a x + b y + c z + d``;
            ground-truth points with ``P · (x, y, z, 1) > 0`` are kept).
        downsample_density: sampling spacing and down-sampling radius in mm (the script's
            ``--downsample_density``, 0.2).
        patch_size: margin in mm around ``BB`` of the points kept for completeness (the
            script's ``--patch_size``, 60: ``BB[0] - patch`` to ``BB[1] + 2 patch``).
        max_dist: distances at or above it (mm) are outliers, left out of both means (the
            script's ``--max_dist``, 20).
    """

    obs_mask: Union[str, Path]
    plane: Union[str, Path]
    downsample_density: float = 0.2
    patch_size: float = 60.0
    max_dist: float = 20.0


#: Above this many candidate samples the mesh is taken to be in the wrong units.
_DTU_MAX_SAMPLES = 100_000_000
#: A mesh whose bounding box is smaller than this fraction of BB's is taken to be normalised.
_DTU_MIN_EXTENT_FRACTION = 0.02
_DTU_FRAME_FIX = (
    "the mesh must be in DTU's world frame (millimetres, the frame of stl*_total.ply); a mesh "
    "extracted in the normalised frame of cameras_sphere.npz must first be mapped back with "
    "its scale_mat: v_world = scale_mat[:3, :3] @ v + scale_mat[:3, 3]"
)


def dtu_chamfer(
    mesh: Any,
    gt_points: Any,
    protocol: DtuProtocol,
    *,
    threshold: float | None = None,
    seed: int = 0,
) -> dict[str, float]:
    """DTU MVS 2014 accuracy, completeness and overall of a mesh, as DTUeval-python computes them.

    Follows jzhangbs's DTUeval-python ``eval.py`` (github.com/jzhangbs/DTUeval-python, the
    ``eval_dtu`` of NeuS, 2DGS and PGSR) step for step:

    1. mesh mode: every triangle of non-zero area is sampled on the script's barycentric grid at
       ``downsample_density`` (``sample_single_tri``) and the vertices are added; a point cloud
       is used as it is (the script's pcd mode);
    2. the points are shuffled and thinned greedily so that no two are within
       ``downsample_density`` (:func:`dtu_downsample`);
    3. points inside ``BB[0] - patch`` .. ``BB[1] + 2 patch`` are kept (``data_in``); of those,
       the ones whose rounded voxel ``round((p - BB[0]) / Res)`` lies in the grid and is
       observed in ``ObsMask`` are the evaluated points (``data_in_obs``);
    4. accuracy: the mean of the distances from the evaluated points to the nearest
       ground-truth point, over the distances below ``max_dist``;
    5. completeness: the ground-truth points above the plane (``P · (x, 1) > 0``) → nearest
       point of ``data_in`` (the BB-cropped points, not only the observed ones, as in the
       script), mean over the distances below ``max_dist``;
    6. overall = (accuracy + completeness) / 2.

    The one deliberate difference: the shuffle of step 2 is seeded (the script's is not), so a
    run is repeatable; the script's own run-to-run spread is of the same size.

    Args:
        mesh: the evaluated mesh (``trimesh.Trimesh``, ``(vertices, faces)`` or a mesh file) or
            point cloud (``(N, 3)`` array, ``trimesh.PointCloud`` or a PLY of points), in DTU's
            world frame (mm).
        gt_points: DTU's ``Points/stl/stl{scan:03}_total.ply`` (a path, an ``(N, 3)`` array or
            anything with ``vertices``); its vertices are the reference points.
        protocol: the observation mask and plane files and the script's parameters.
        threshold: distance (mm) for precision / recall / F1 over the same point sets; None
            uses 0.5 % of the ground truth's bounding-box diagonal, as :func:`chamfer` does.
        seed: seed of the down-sampling shuffle.

    Returns:
        ``accuracy``, ``completeness``, ``overall`` (mm, DTU's names) and ``chamfer`` (=
        overall); ``precision`` (evaluated points within ``threshold`` of the ground truth),
        ``recall`` (ground-truth points above the plane within it of ``data_in``), ``f1``,
        ``threshold``; ``num_points`` (evaluated points), ``num_gt_points`` (ground-truth
        points above the plane), ``accuracy_outliers`` and ``completeness_outliers`` (the
        fractions at or beyond ``max_dist``, left out of the means).

    Raises:
        InputError: a missing or unreadable ``.mat`` / point file, a ``.mat`` without its keys,
            a mesh not in DTU's world frame (normalised, or no point in the observed box),
            no ground-truth point above the plane, or no distance below ``max_dist``.
    """
    from scipy.spatial import cKDTree

    if not isinstance(protocol, DtuProtocol):
        raise InputError(f"dtu: expected a gs2m.DtuProtocol(obs_mask=..., plane=...), got {type(protocol).__name__}")
    density, patch, max_dist = float(protocol.downsample_density), float(protocol.patch_size), float(protocol.max_dist)
    if not (density > 0 and patch >= 0 and max_dist > 0):
        raise InputError(
            f"dtu: downsample_density and max_dist must be > 0 and patch_size >= 0, got "
            f"{density}, {max_dist} and {patch}"
        )
    obs_mask, bb, res = _load_obs_mask(protocol.obs_mask)
    plane = _load_plane(protocol.plane)
    stl = _as_points(gt_points, "gt")

    verts, faces = _as_points_or_mesh(mesh, "mesh")
    extent = float(np.linalg.norm(verts.max(axis=0) - verts.min(axis=0)))
    bb_extent = float(np.linalg.norm(bb[1] - bb[0]))
    if extent < _DTU_MIN_EXTENT_FRACTION * bb_extent:
        raise InputError(
            f"mesh: its bounding box is {extent:.4g} across but the observation box BB of "
            f"{protocol.obs_mask} is {bb_extent:.4g} mm across; the mesh looks normalised: {_DTU_FRAME_FIX}"
        )
    data_pcd = verts if faces is None else dtu_sample_mesh(verts, faces, density)
    data_down = dtu_downsample(data_pcd, density, seed=seed)

    # Masking (eval.py "masking data pcd"): BB in float32 as the script casts it.
    inbound = ((data_down >= bb[:1] - patch) & (data_down < bb[1:] + patch * 2)).sum(axis=-1) == 3
    data_in = data_down[inbound]
    if len(data_in) == 0:
        raise InputError(
            f"mesh: none of its {len(data_down)} points lies in the observation box BB "
            f"{bb.tolist()} (± the {patch:g} mm patch) of {protocol.obs_mask}: {_DTU_FRAME_FIX}"
        )
    data_grid = np.around((data_in - bb[:1]) / res).astype(np.int32)
    grid_inbound = ((data_grid >= 0) & (data_grid < np.expand_dims(obs_mask.shape, 0))).sum(axis=-1) == 3
    data_grid_in = data_grid[grid_inbound]
    in_obs = obs_mask[data_grid_in[:, 0], data_grid_in[:, 1], data_grid_in[:, 2]].astype(np.bool_)
    data_in_obs = data_in[grid_inbound][in_obs]
    if len(data_in_obs) == 0:
        raise InputError(
            f"mesh: none of its points lies in an observed voxel of {protocol.obs_mask}; check that "
            f"the ObsMask file is the scan's and that {_DTU_FRAME_FIX}"
        )

    # Ground removal (eval.py "compute stl2data"): keep P · (x, 1) > 0.
    stl_hom = np.concatenate([stl, np.ones_like(stl[:, :1])], -1)
    above = (plane.reshape((1, 4)) * stl_hom).sum(-1) > 0
    stl_above = stl[above]
    if len(stl_above) == 0:
        raise InputError(
            f"{protocol.plane}: none of the {len(stl)} ground-truth points lies above its plane "
            f"P = {plane.ravel().tolist()}; check that the Plane file and stl*_total.ply are of one scan"
        )

    dist_d2s = cKDTree(stl).query(data_in_obs, k=1)[0]
    dist_s2d = cKDTree(data_in).query(stl_above, k=1)[0]
    acc_in, comp_in = dist_d2s < max_dist, dist_s2d < max_dist
    if not acc_in.any() or not comp_in.any():
        which = "evaluated point" if not acc_in.any() else "ground-truth point above the plane"
        raise InputError(
            f"dtu: no {which} is within max_dist = {max_dist:g} mm of the other set; check that the "
            f"mesh and the ground truth are of one scan and that {_DTU_FRAME_FIX}"
        )
    accuracy = float(dist_d2s[acc_in].mean())
    completeness = float(dist_s2d[comp_in].mean())
    if threshold is None:
        threshold = _DEFAULT_THRESHOLD_FRACTION * float(np.linalg.norm(stl.max(axis=0) - stl.min(axis=0)))
    if not threshold > 0:
        raise InputError(f"threshold must be > 0, got {threshold}")
    precision = float(np.mean(dist_d2s < threshold))
    recall = float(np.mean(dist_s2d < threshold))
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    overall = 0.5 * (accuracy + completeness)
    return {
        "accuracy": accuracy,
        "completeness": completeness,
        "overall": overall,
        "chamfer": overall,
        "precision": precision,
        "recall": recall,
        "f1": f1,
        "threshold": float(threshold),
        "num_points": int(len(data_in_obs)),
        "num_gt_points": int(len(stl_above)),
        "accuracy_outliers": float(1.0 - acc_in.mean()),
        "completeness_outliers": float(1.0 - comp_in.mean()),
    }


def dtu_sample_mesh(vertices: np.ndarray, faces: np.ndarray, density: float = 0.2) -> np.ndarray:
    """Dense samples of a mesh as DTUeval-python's mesh mode makes them (``sample_single_tri``).

    Each triangle (v0, v1, v2) of non-zero area with edges e1 = v1 - v0, e2 = v2 - v0 gets
    ``n_k = floor(|e_k| / t)`` steps, ``t = density * sqrt(|e1| |e2| / |e1 × e2|)``, and the
    points ``v0 + a e1 + b e2`` for a = (i + ½) / n1, b = (j + ½) / n2 (i ≤ n1, j ≤ n2) with
    a + b < 1; the mesh's vertices come first. Vectorised in chunks of triangles instead of the
    script's per-triangle process pool; the points are the same, in the same order.

    Args:
        vertices: (V, 3) vertex positions.
        faces: (F, 3) vertex indices.
        density: the sampling step (mm in DTU's frame).

    Returns:
        (V + samples, 3) float64 points.

    Raises:
        InputError: the mesh would give more than 100 million samples (wrong units).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    tri_vert = vertices[np.asarray(faces)]
    v1 = tri_vert[:, 1] - tri_vert[:, 0]
    v2 = tri_vert[:, 2] - tri_vert[:, 0]
    l1 = np.linalg.norm(v1, axis=-1)
    l2 = np.linalg.norm(v2, axis=-1)
    area2 = np.linalg.norm(np.cross(v1, v2), axis=-1)
    nz = area2 > 0
    v0, v1, v2, l1, l2, area2 = tri_vert[nz, 0], v1[nz], v2[nz], l1[nz], l2[nz], area2[nz]
    thr = density * np.sqrt(l1 * l2 / area2)
    n1 = np.floor(l1 / thr)
    n2 = np.floor(l2 / thr)
    counts = ((n1 + 1) * (n2 + 1)).astype(np.int64)
    total = int(counts.sum())
    if total > _DTU_MAX_SAMPLES:
        raise InputError(
            f"mesh: sampling it every {density:g} would make {total} points; DTU meshes are in "
            f"millimetres ({_DTU_FRAME_FIX})"
        )
    out = [vertices]
    ends = np.cumsum(counts)
    chunk = 1 << 22
    start = 0
    while start < len(counts):
        before = ends[start - 1] if start else 0
        stop = max(int(np.searchsorted(ends, before + chunk, side="right")), start + 1)
        c = counts[start:stop]
        owner = np.repeat(np.arange(stop - start), c)
        first = np.cumsum(c) - c
        local = np.arange(int(c.sum())) - np.repeat(first, c)
        cols = (n2[start:stop] + 1).astype(np.int64)[owner]
        a = (local // cols + 0.5) / np.maximum(n1[start:stop], 1e-7)[owner]
        b = (local % cols + 0.5) / np.maximum(n2[start:stop], 1e-7)[owner]
        keep = a + b < 1
        t = owner[keep] + start
        out.append(v1[t] * a[keep, None] + v2[t] * b[keep, None] + v0[t])
        start = stop
    return np.concatenate(out, axis=0)


def dtu_downsample(points: np.ndarray, radius: float = 0.2, *, seed: int = 0) -> np.ndarray:
    """DTUeval-python's down-sampling: shuffle, then keep points greedily ``radius`` apart.

    In the shuffled order, a point not yet removed is kept and removes every other point within
    ``radius`` of it (the script's ``radius_neighbors`` loop, here with ``cKDTree``, queried a
    chunk at a time for the points still kept).

    Args:
        points: (N, 3) points.
        radius: the minimum spacing of the kept points.
        seed: seed of the ``numpy.random.default_rng`` shuffle.

    Returns:
        The kept points, in the shuffled order.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.random.default_rng(seed).permutation(len(pts))]
    tree = cKDTree(pts)
    mask = np.ones(len(pts), dtype=np.bool_)
    chunk = 1 << 16
    for s in range(0, len(pts), chunk):
        cand = np.arange(s, min(len(pts), s + chunk))
        cand = cand[mask[cand]]
        if len(cand) == 0:
            continue
        for curr, idxs in zip(cand.tolist(), tree.query_ball_point(pts[cand], radius)):
            if mask[curr]:
                mask[idxs] = False
                mask[curr] = True
    return pts[mask]


def _load_mat(path: Union[str, Path], keys: Sequence[str], what: str) -> dict:
    """The arrays ``keys`` of a MATLAB file, or an InputError naming the file and the fix."""
    from scipy.io import loadmat

    p = Path(path)
    fix = (f"use {what} from the ObsMask folder of DTU's SampleSet (the MVS 2014 evaluation data), "
           "downloaded again if it is damaged")
    if not p.is_file():
        raise InputError(f"{p}: the DTU {what} file does not exist; {fix}")
    try:
        mat = loadmat(p)
    except Exception as err:  # scipy raises ValueError, TypeError, MatReadError, ... on bad files
        raise InputError(f"{p}: cannot read it as a MATLAB .mat file ({err}); {fix}") from err
    missing = [k for k in keys if k not in mat]
    if missing:
        found = sorted(k for k in mat if not k.startswith("__"))
        raise InputError(f"{p}: no {', '.join(missing)} in it (it has {found}); {fix}")
    return mat


def _load_obs_mask(path: Union[str, Path]) -> tuple[np.ndarray, np.ndarray, float]:
    """ObsMask (3-D grid), BB ((2, 3) float32, as eval.py casts it) and Res of ObsMask{scan}_10.mat."""
    mat = _load_mat(path, ("ObsMask", "BB", "Res"), "ObsMask{scan}_10.mat")
    obs, bb, res = np.asarray(mat["ObsMask"]), np.asarray(mat["BB"]), np.asarray(mat["Res"])
    if obs.ndim != 3 or obs.size == 0 or bb.shape != (2, 3) or res.size != 1:
        raise InputError(
            f"{path}: expected ObsMask a 3-D grid, BB (2, 3) and Res one number, got shapes "
            f"{obs.shape}, {bb.shape} and {res.shape}; use ObsMask{{scan}}_10.mat of DTU's SampleSet"
        )
    res_mm = float(res.ravel()[0])
    if not (res_mm > 0 and np.isfinite(bb).all() and (bb[1] > bb[0]).all()):
        raise InputError(f"{path}: Res must be > 0 and BB a finite box with min < max, got Res {res_mm}, BB {bb.tolist()}")
    return obs, bb.astype(np.float32), res_mm


def _load_plane(path: Union[str, Path]) -> np.ndarray:
    """The 4 plane coefficients P of Plane{scan}.mat."""
    mat = _load_mat(path, ("P",), "Plane{scan}.mat")
    plane = np.asarray(mat["P"], dtype=np.float64)
    if plane.size != 4 or not np.isfinite(plane).all():
        raise InputError(f"{path}: P must be 4 finite plane coefficients, got shape {plane.shape}; use Plane{{scan}}.mat of DTU's SampleSet")
    return plane.reshape(4)

