"""Stage 4, export: splats, the cameras as a COLMAP text model, the loss curve, the mesh at ``out``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Union

import numpy as np

from .datasets import Dataset
from .inputs import Inputs
from .training import Trainer
from .workdir import copy_atomic, write_atomic


def _rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """COLMAP's (w, x, y, z) quaternion of a rotation matrix (pycolmap's conversion, which keeps the
    axis signs of half turns)."""
    import pycolmap

    x, y, z, w = pycolmap.Rotation3d(np.asarray(R, np.float64)).quat
    return np.array([w, x, y, z])


def _num(value: float) -> str:
    """A number as COLMAP's text reader takes it: the shortest repr that round-trips, never
    numpy's ``np.float64(...)`` repr."""
    return repr(float(value))


def write_cameras(folder: Union[str, Path], dataset: Dataset) -> Path:
    """The cameras as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``).

    One PINHOLE camera per image at gs2m's working resolution, world-to-camera poses, and the
    dataset's sparse points (without tracks). COLMAP, pycolmap, nerfstudio and Brush read it; the
    numbers round-trip exactly (float64 repr). The files are written atomically.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cams = ["# Camera list: CAMERA_ID, MODEL, WIDTH, HEIGHT, fx, fy, cx, cy (gs2m working resolution)"]
    ims = ["# Image list: IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME (world-to-camera)"]
    for i, c in enumerate(dataset.cameras, start=1):
        K = c.K
        cams.append(f"{i} PINHOLE {c.width} {c.height} {' '.join(map(_num, (K[0, 0], K[1, 1], K[0, 2], K[1, 2])))}")
        pose = (*_rotmat_to_qvec(c.viewmat[:3, :3]), *c.viewmat[:3, 3])
        ims.append(f"{i} {' '.join(map(_num, pose))} {i} {c.name}")
        ims.append("")
    pts = ["# 3D point list: POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"]
    if dataset.points is not None and dataset.point_colors is not None:
        rgb = (np.clip(dataset.point_colors, 0, 1) * 255).round().astype(int)
        for j, (p, col) in enumerate(zip(dataset.points, rgb), start=1):
            pts.append(f"{j} {' '.join(map(_num, p))} {col[0]} {col[1]} {col[2]} 0")
    for name, lines in (("cameras.txt", cams), ("images.txt", ims), ("points3D.txt", pts)):
        write_atomic(folder / name, "\n".join(lines) + "\n")
    return folder


def export_stage(trainer: Trainer, inputs: Inputs, workdir: Union[str, Path], history: list[list[float]],
                 out: Optional[Union[str, Path]] = None) -> dict:
    """Stage 4: ``splats.ply``, ``cameras/``, ``loss.png``, ``envmap.png`` (the learned light, an
    equirectangular image, with materials) and the mesh copied to ``out`` (atomically), with the
    GLB, when the extract stage made one, beside it (``out`` with the suffix ``.glb``).

    Returns:
        dict of the output paths.
    """
    from .report import line_chart, to_uint8, write_png

    workdir = Path(workdir)
    outputs = {"work directory": str(workdir)}
    trainer.export_splats(workdir / "splats.ply")
    outputs["splats (INRIA 3DGS PLY: SuperSplat, Brush)"] = str(workdir / "splats.ply")
    write_cameras(workdir / "cameras", inputs.dataset)
    outputs["cameras (COLMAP text model)"] = str(workdir / "cameras")
    outputs["per-view maps"] = str(workdir / "maps")
    light = trainer.environment(512)
    if light is not None:
        # The reference compares the linear shading with the sRGB photos directly, so the light is
        # already in display units: clamp, no tone curve.
        write_png(workdir / "envmap.png", to_uint8(light))
        outputs["environment light (equirectangular)"] = str(workdir / "envmap.png")
    if len(history) >= 2:
        h = np.asarray(history, np.float64)
        write_png(workdir / "loss.png", line_chart(h[:, 0].tolist(), [h[:, 1].tolist(), h[:, 2].tolist()]))
        outputs["loss curve"] = str(workdir / "loss.png")
    mesh_path, glb_path = workdir / "mesh.ply", workdir / "mesh.glb"
    if out is not None:
        target = Path(out)
        copy_atomic(mesh_path, target)
        mesh_path = target
        if glb_path.is_file():
            copy_atomic(glb_path, target.with_suffix(".glb"))
            glb_path = target.with_suffix(".glb")
    outputs["mesh (PLY, vertex colours)"] = str(mesh_path)
    if glb_path.is_file():
        outputs["mesh (glTF 2.0 binary: UV atlas, base colour, metallic-roughness)"] = str(glb_path)
    outputs["report"] = str(workdir / "report.md")
    return outputs
