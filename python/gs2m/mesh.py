"""Mesh extraction (TSDF fusion of depth maps on the GPU → marching cubes → clean-up) and evaluation.

``extract_mesh`` is also a stand-alone RGB-D fusion tool: it takes z-depth maps, optional colours
and masks, and pinhole cameras (OpenCV axes, world-to-camera ``viewmat``, pixel centres at +0.5).
``evaluate`` compares a mesh with a reference by symmetric Chamfer distance and F1, or with DTU's
ground-truth points by the DTU MVS 2014 protocol (``dtu=gs2m.DtuProtocol(...)``).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Optional, Sequence, Union

import numpy as np

from . import _core
from .cameras import core_camera
from .errors import InputError
from .metrics import DtuProtocol

__all__ = ["extract_mesh", "export_textured", "evaluate"]

_log = logging.getLogger("gs2m.mesh")

#: The accumulated opacity at which a trained scene's depth maps take each pixel's surface for
#: fusion. A mirror's or a metal's reflections are fitted by opaque Gaussians behind its surface
#: (near the focal surface of its virtual image) under a translucent skin on it: the unbiased depth
#: of the whole blend (PGSR/GS-2M, ``0``) lands between the two, the first surface on the skin.
#: ``fast`` on the sample: the objects' Chamfer 1.83 → 1.61 % (gold sphere 2.67 → 2.23, cube
#: 0.94 → 0.97, Suzanne 1.73 → 1.52); on shiny_courtyard_256 1.40 → 1.06 % (2.51 → 1.85, 0.69 →
#: 0.48, 0.48 → 0.42). 0.5 (2DGS's median depth) gives 1.77 and 1.27 %, 0.15 gives 1.52 and 0.94 %
#: but moves the sample's cube 14 % out (a Gaussian layer's thickness in front of the surface).
SURFACE_OPACITY = 0.3


def _camera_arrays(cameras: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3, 3) K and (N, 4, 4) viewmat float64 arrays from camera objects or a dict."""
    if isinstance(cameras, Mapping):
        if "K" not in cameras or "viewmat" not in cameras:
            raise InputError("cameras: a dict needs 'K' (N, 3, 3) and 'viewmat' (N, 4, 4) arrays")
        ks, vms = np.asarray(cameras["K"], np.float64), np.asarray(cameras["viewmat"], np.float64)
        if ks.ndim == 2:
            ks = np.broadcast_to(ks, (n, 3, 3))
    else:
        cams = list(cameras)
        try:
            ks = np.stack([np.asarray(c["K"] if isinstance(c, Mapping) else c.K, np.float64) for c in cams]) if cams else np.zeros((0, 3, 3))
            vms = np.stack([np.asarray(c["viewmat"] if isinstance(c, Mapping) else c.viewmat, np.float64) for c in cams]) if cams else np.zeros((0, 4, 4))
        except (AttributeError, KeyError, ValueError) as err:
            raise InputError(f"cameras: each camera needs .K (3, 3) and .viewmat (4, 4) ({err})") from err
    if ks.shape != (n, 3, 3) or vms.shape != (n, 4, 4):
        raise InputError(f"cameras: expected {n} cameras with K (3, 3) and viewmat (4, 4), got K {ks.shape} and viewmat {vms.shape}")
    if not (np.isfinite(ks).all() and np.isfinite(vms).all()):
        raise InputError("cameras: K and viewmat must be finite")
    return np.ascontiguousarray(ks), np.ascontiguousarray(vms)


def _per_view(name: str, value: Any, n: int) -> list[np.ndarray]:
    arrays = list(value) if not isinstance(value, np.ndarray) else [value[i] for i in range(value.shape[0])]
    if len(arrays) != n:
        raise InputError(f"{name}: expected {n} arrays (one per depth map), got {len(arrays)}")
    return arrays


#: With masks the silhouettes carve free space, so every component of at least this many faces is
#: kept (a scene is often several objects); without masks only the largest one (floaters).
MASKED_MIN_FACES = 500


def default_keep(masked: bool) -> Union[str, int]:
    """The components :func:`extract_mesh` keeps by default: see :data:`MASKED_MIN_FACES`."""
    return MASKED_MIN_FACES if masked else "largest"


def _is_trainer(obj: Any) -> bool:
    """A trained scene (``gs2m.Trainer``) rather than depth arrays or views."""
    return hasattr(obj, "render") and hasattr(obj, "dataset")


def first_surface(surface_opacity: float, what: str = "surface_opacity") -> Optional[float]:
    """The render's ``first_surface`` for an extraction's ``surface_opacity`` (0: the blend's
    depth); an :class:`InputError` naming ``what`` unless it is in [0, 0.5].

    At most 0.5: the fused pixels are those whose alpha exceeds 0.5, which all reach it."""
    if isinstance(surface_opacity, bool) or not isinstance(surface_opacity, (int, float)) \
            or not 0 <= surface_opacity <= 0.5:
        raise InputError(f"{what} must be a number in [0, 0.5] (0: GS-2M's unbiased depth of the whole blend), "
                         f"got {surface_opacity!r}")
    return float(surface_opacity) or None


def _renders(trainer: Any, masks: Any, surface_opacity: float) -> Iterator[tuple[Any, dict, np.ndarray]]:
    """``(camera, render, opaque)`` of every training view, one at a time: opaque where the
    render's alpha is above 0.5 and, with masks (given, else the dataset's), inside the mask; the
    depth is the first surface at ``surface_opacity``."""
    cams = trainer.dataset.cameras
    given = trainer.dataset.masks if masks is None else _per_view("masks", masks, len(cams))
    surface = first_surface(surface_opacity)
    for i, cam in enumerate(cams):
        out = trainer.render(cam, first_surface=surface)
        ok = out["alpha"] > 0.5
        if given is not None:
            ok &= np.asarray(given[i]) > 0.5
        yield cam, out, ok


def _render_views(trainer: Any, masks: Any, surface_opacity: float) -> tuple[list, list, list, list]:
    """Depth, colour and validity of every training view of a trained scene."""
    depths, cams, colors, valid = [], [], [], []
    for cam, out, ok in _renders(trainer, masks, surface_opacity):
        depths.append(out["depth"])
        cams.append(cam)
        colors.append(np.clip(out["pbr" if trainer.shaded else "color"], 0.0, 1.0))
        valid.append(ok)
    return depths, cams, colors, valid


def _material_views(trainer: Any, masks: Any, surface_opacity: float
                    ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, dict]]:
    """What the GLB baker reads from each training view: the opaque depth and the learned albedo,
    roughness and metallic once the material stage has run, else the colour render."""
    for cam, out, ok in _renders(trainer, masks, surface_opacity):
        maps = ({k: out[k] for k in ("albedo", "roughness", "metallic")} if trainer.shaded
                else {"color": np.clip(out["color"], 0.0, 1.0)})
        yield cam.K, cam.viewmat, np.where(ok, out["depth"], 0.0), maps


def export_textured(mesh: Any, path: Union[str, Path], source: Any, *, masks: Any = None,
                    surface_opacity: float = SURFACE_OPACITY) -> dict:
    """Write ``mesh`` as a textured glTF 2.0 asset (``.glb``, metallic-roughness; :mod:`gs2m.glb`):
    decimated to 200k faces, a UV atlas, 1024² textures baked from the views, +Y up.

    Args:
        mesh: the fused mesh (``trimesh.Trimesh`` with vertex colours).
        path: the ``.glb`` (written atomically).
        source: a ``gs2m.Trainer``, whose training views are rendered again (albedo, roughness
            and metallic after the material stage, else the colour), or ``(K, viewmat, depth,
            {"color": (H, W, 3)})`` per view.
        masks: with a trainer, the views' masks (default: the dataset's).
        surface_opacity: with a trainer, the views' depth (as :func:`extract_mesh`'s), which
            decides where a view sees the mesh.

    Returns:
        :func:`gs2m.glb.export_glb`'s statistics.
    """
    from .glb import export_glb, up_direction

    if _is_trainer(source):
        viewmats = [cam.viewmat for cam in source.dataset.cameras]
        views: Any = _material_views(source, masks, surface_opacity)
    else:
        views = list(source)
        viewmats = [view[1] for view in views]
    return export_glb(mesh, path, views, up=up_direction(viewmats))


def extract_mesh(
    depths: Any,
    cameras: Any = None,
    *,
    colors: Optional[Union[np.ndarray, Sequence[np.ndarray]]] = None,
    masks: Optional[Union[np.ndarray, Sequence[np.ndarray]]] = None,
    voxel_size: Optional[float] = None,
    truncation: Optional[float] = None,
    depth_max: Optional[float] = None,
    bounds: Optional[Sequence[Sequence[float]]] = None,
    free_space: Optional[bool] = None,
    keep: Optional[Union[str, int]] = None,
    out: Optional[Union[str, Path]] = None,
    adapter: Optional[str] = None,
    surface_opacity: float = SURFACE_OPACITY,
) -> Any:
    """Fuse depth maps into a TSDF on the GPU and extract a cleaned, coloured triangle mesh.

    The depth maps are integrated with Open3D's ``ScalableTSDFVolume`` rule (weight 1 per
    observation, nearest pixel, ``tsdf = min(1, (d − z) / truncation)``, skipped below
    −truncation) into a sparse volume: only the 2³-voxel bricks a depth pixel can put surface
    into are integrated (a batch at a time) and stored, so memory stays bounded (the plan and its
    memory are logged on the ``gs2m.mesh`` logger before fusion starts). Marching cubes then runs
    per 32³ chunk, the chunks are joined into one indexed mesh, and the connected components are
    cleaned up.

    .. note:: **From a trained scene** (``extract_mesh(trainer)``): every training view is rendered
       (depth and colour) and fused; pixels whose rendered alpha is below 0.5 (or outside the
       dataset's masks, when it has them) carry no depth, as GS-2M's extraction does, and
       ``free_space`` defaults to True then, since the depth is object-only. The depth is each
       pixel's first surface (``surface_opacity``), not GS-2M's unbiased depth of the whole blend.

    Args:
        depths: a ``gs2m.Trainer`` (its scene is rendered from its training cameras), or
            (N, H, W) array or N (H, W) arrays of z-depth (not ray length) in world units;
            0, negative, NaN or infinite means no depth.
        cameras: (arrays only) N objects with ``.K`` (3, 3) and ``.viewmat`` (4, 4) world-to-camera (OpenCV
            axes; ``gs2m.cameras.Camera`` works), N dicts with those keys, or one dict of arrays
            ``{"K": (N, 3, 3) or (3, 3), "viewmat": (N, 4, 4)}``.
        colors: optional (N, H, W, 3) images, uint8 or float in [0, 1]; quantised to 8 bits.
        masks: optional (N, H, W) bools, True where the depth may be used.
        voxel_size: voxel edge; default the larger of one pixel's footprint at the median depth
            (finer voxels add faces, not detail) and the volume's longest side / 512
            (``stats["voxel_rule"]`` says which).
        truncation: TSDF truncation in world units; default 4 voxels (Open3D's and GS-2M's).
        depth_max: depth cut-off (depth beyond it counts as no depth); default twice the cameras'
            extent (GS-2M's ``2E``, E = 1.1 × the largest camera distance from their mean centre),
            none for a single camera. Pass ``float("inf")`` for no cut-off.
        bounds: ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``; default the box of the back-projected
            valid depth, grown by 1.5 truncations + 2 voxels.
        free_space: (default: True for a trained scene, False for arrays) observe pixels without depth (masked out, 0, beyond the cut-off) as free space
            up to the cut-off. Off by default (Open3D's rule); turn it on for object-only depth
            (masked renders), where otherwise free space beside the silhouettes is never observed
            and fins and holes remain. Never use it with sensor depth that has dropouts on surfaces.
        keep: "largest" keeps the largest connected component; an int keeps every component with
            at least that many faces (0 keeps all). Default: 500 faces for a trained scene whose
            dataset has masks (masked scenes often hold several objects), else "largest".
        out: optional path, written atomically: a binary PLY (vertex colours and normals), or a
            ``.glb`` (glTF 2.0 with a UV atlas and baked base colour and metallic-roughness
            textures: :func:`export_textured`; needs ``colors`` or a trainer).
        adapter: "auto", "cpu" or part of an adapter name; default ``GS2M_ADAPTER`` or auto.
        surface_opacity: (trained scene only) each pixel's depth is the plane depth of the
            Gaussian at which the accumulated opacity reaches this (:data:`SURFACE_OPACITY`; 0.5
            is 2DGS's median depth); 0 fuses GS-2M's unbiased depth of the whole blend.

    Returns:
        ``trimesh.Trimesh`` with vertex colours and normals; ``mesh.metadata["gs2m"]`` holds
        ``stats`` (vertices, faces, components, watertight, boundary edges, times, the voxel
        size, truncation, cut-off and volume used) and the text ``report``.

    Raises:
        InputError: bad shapes or cameras, or an empty volume (no valid depth, the volume away
            from the depth, or no surface); the message says what to check. No file is written.
        AdapterError: no GPU adapter (the message says how to install the CPU fallback).
        GpuMemoryError: a batch or the views do not fit the device.

    Example:
        >>> mesh = gs2m.extract_mesh(depths, cameras, colors=images, out="mesh.ply")  # doctest: +SKIP
        >>> mesh.is_watertight  # doctest: +SKIP
        True
    """
    import trimesh

    trainer = depths if _is_trainer(depths) else None
    glb = out is not None and Path(out).suffix.lower() == ".glb"
    if glb and trainer is None and colors is None:
        raise InputError(f"out={out}: a .glb is textured from the views' colours; pass colors= (or a trainer)")
    if trainer is not None:
        if keep is None:
            keep = default_keep(depths.dataset.masks is not None)
        depths, cameras, colors, masks = _render_views(depths, masks, surface_opacity)
        free_space = True if free_space is None else free_space
    keep = "largest" if keep is None else keep
    free_space = bool(free_space)
    depth_list = [np.ascontiguousarray(d, dtype=np.float32) for d in _per_view("depths", depths, len(depths))]
    n = len(depth_list)
    if n == 0:
        raise InputError("depths: no depth map was given")
    for i, d in enumerate(depth_list):
        if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0:
            raise InputError(f"depths[{i}]: expected an (H, W) array, got shape {d.shape}")
    ks, vms = _camera_arrays(cameras, n)
    color_list = None
    if colors is not None:
        color_list = []
        for i, c in enumerate(_per_view("colors", colors, n)):
            c = np.asarray(c)
            if c.shape != depth_list[i].shape + (3,):
                raise InputError(f"colors[{i}]: expected shape {depth_list[i].shape + (3,)}, got {c.shape}")
            c = c.astype(np.float32) / 255.0 if c.dtype == np.uint8 else c.astype(np.float32)
            color_list.append(np.ascontiguousarray(c))
    mask_list = None
    if masks is not None:
        mask_list = []
        for i, m in enumerate(_per_view("masks", masks, n)):
            m = np.ascontiguousarray(np.asarray(m).astype(bool))
            if m.shape != depth_list[i].shape:
                raise InputError(f"masks[{i}]: expected shape {depth_list[i].shape}, got {m.shape}")
            mask_list.append(m)
    if isinstance(keep, str):
        if keep not in ("largest", "all"):
            raise InputError(f"keep: expected 'largest', 'all' or a minimum face count, got {keep!r}")
        keep_min = None if keep == "largest" else 0
    else:
        keep_min = int(keep)
        if keep_min < 0:
            raise InputError(f"keep: the minimum face count must be >= 0, got {keep}")
    box = None
    if bounds is not None:
        b = np.asarray(bounds, dtype=np.float64)
        if b.shape != (2, 3):
            raise InputError(f"bounds: expected [[xmin, ymin, zmin], [xmax, ymax, zmax]], got shape {b.shape}")
        box = (tuple(b[0]), tuple(b[1]))
    path = None if out is None or glb else os.fspath(out)
    views = [{"camera": core_camera(ks[i], vms[i], d.shape[1], d.shape[0]), "depth": d,
              "color": None if color_list is None else color_list[i], "mask": None if mask_list is None else mask_list[i]}
             for i, d in enumerate(depth_list)]
    options = {"voxel_size": None if voxel_size is None else float(voxel_size),
               "truncation": None if truncation is None else float(truncation),
               "depth_max": None if depth_max is None else float(depth_max),
               "bounds": box, "free_space": bool(free_space), "keep_min_faces": keep_min}
    result = _core.fuse_depth(views, options, path, adapter, _log.info)
    _log.info(result["report"])
    mesh = trimesh.Trimesh(
        vertices=result["vertices"],
        faces=result["faces"].astype(np.int64),
        vertex_normals=result.get("normals"),
        vertex_colors=result.get("colors"),
        process=False,
    )
    mesh.metadata["gs2m"] = {"stats": result["stats"], "report": result["report"]}
    if glb:
        source = trainer if trainer is not None else [
            (k, v, d if m is None else np.where(m, d, 0.0), {"color": c})
            for k, v, d, c, m in zip(ks, vms, depth_list, color_list, mask_list or [None] * n)]
        mesh.metadata["gs2m"]["glb"] = export_textured(mesh, out, source, masks=masks, surface_opacity=surface_opacity)
    return mesh


def evaluate(
    mesh: Any,
    gt: Any,
    *,
    threshold: Optional[float] = None,
    samples: int = 200_000,
    seed: int = 0,
    dtu: Optional[DtuProtocol] = None,
) -> dict[str, float]:
    """Symmetric Chamfer distance and F1 of a mesh against a reference, or DTU's protocol.

    Plain mode (``dtu=None``, ``gs2m.metrics.chamfer``): ``samples`` points are sampled on each
    mesh and compared nearest to nearest.

    DTU mode (``dtu=gs2m.DtuProtocol(obs_mask="ObsMask24_10.mat", plane="Plane24.mat")``,
    ``gs2m.metrics.dtu_chamfer``): the DTU MVS 2014 evaluation as jzhangbs's DTUeval-python
    ``eval.py`` runs it (the ``eval_dtu`` of NeuS / 2DGS / PGSR): the mesh is sampled densely
    and thinned to 0.2 mm spacing, the points outside the observation mask are dropped,
    accuracy is the mean distance to ``gt`` (``stl{scan:03}_total.ply``) below 20 mm,
    completeness the mean distance of ``gt``'s points above the ground plane to the mesh's
    points below 20 mm, and overall their mean. The mesh must be in DTU's world frame (mm): map
    a mesh from the normalised frame of ``cameras_sphere.npz`` back with its ``scale_mat``
    first. ``samples`` is not used there.

    Example:
        >>> gs2m.evaluate("mesh_world.ply", "Points/stl/stl024_total.ply",  # doctest: +SKIP
        ...               dtu=gs2m.DtuProtocol("ObsMask/ObsMask24_10.mat", "ObsMask/Plane24.mat"))["overall"]

    Args:
        mesh: the evaluated mesh: a ``trimesh.Trimesh``, a ``(vertices, faces)`` tuple or a path;
            with ``dtu`` also a point cloud (``(N, 3)`` array, ``trimesh.PointCloud``, PLY of points).
        gt: the reference mesh, same kinds; with ``dtu``, DTU's ground-truth points (a path, an
            ``(N, 3)`` array or anything with ``vertices``).
        threshold: distance for precision / recall / F1; None uses 0.5 % of ``gt``'s bounding-box
            diagonal.
        samples: points sampled on each mesh (area-weighted; plain mode only).
        seed: sampling seed (a mesh against itself gives exactly 0); in DTU mode the seed of the
            down-sampling shuffle.
        dtu: a ``gs2m.DtuProtocol`` (the ``ObsMask{scan}_10.mat`` and ``Plane{scan}.mat`` files,
            and the script's ``downsample_density`` 0.2, ``patch_size`` 60, ``max_dist`` 20).

    Returns:
        dict of floats: ``accuracy`` (mean distance mesh → gt), ``completeness`` (gt → mesh),
        ``chamfer`` (their mean), ``precision``, ``recall``, ``f1`` and the ``threshold`` used.
        DTU mode adds ``overall`` (= ``chamfer``; all distances in mm), ``num_points``,
        ``num_gt_points``, ``accuracy_outliers`` and ``completeness_outliers`` (the fractions at
        or beyond ``max_dist``, left out of the means).

    Raises:
        InputError: a missing or unreadable file, a mesh without faces, ``samples`` < 1 or
            ``threshold`` <= 0; in DTU mode a missing or damaged ``.mat`` file (the message names
            it) or a mesh not in DTU's world frame.
    """
    from .metrics import chamfer, dtu_chamfer

    for what, m in (("mesh", mesh), ("gt", gt)):
        if isinstance(m, (str, Path)) and not Path(m).is_file():
            raise InputError(f"{what}: mesh file {m} does not exist; check the path")
    if dtu is not None:
        return dtu_chamfer(mesh, gt, dtu, threshold=threshold, seed=seed)
    return chamfer(mesh, gt, samples=samples, threshold=threshold, seed=seed)
