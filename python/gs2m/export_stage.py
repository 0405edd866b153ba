"""Stage 4, export: splats, the cameras as a COLMAP text model, the loss curve, the mesh at ``out``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Union

import numpy as np

from .datasets import Dataset
from .inputs import Inputs
from .training import Trainer
from .workdir import copy_atomic


def _rotmat_to_qvec(R: np.ndarray) -> np.ndarray:
    """COLMAP (w, x, y, z) quaternion of a rotation matrix."""
    m = np.asarray(R, np.float64)
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def write_cameras(folder: Union[str, Path], dataset: Dataset) -> Path:
    """The cameras as a COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt``)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    cams = ["# Camera list: CAMERA_ID, MODEL, WIDTH, HEIGHT, fx, fy, cx, cy (gs2m working resolution)"]
    ims = ["# Image list: IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME (world-to-camera)"]
    for i, c in enumerate(dataset.cameras, start=1):
        K = c.K
        cams.append(f"{i} PINHOLE {c.width} {c.height} {K[0, 0]!r} {K[1, 1]!r} {K[0, 2]!r} {K[1, 2]!r}")
        q, t = _rotmat_to_qvec(c.viewmat[:3, :3]), c.viewmat[:3, 3]
        ims.append(f"{i} {' '.join(repr(float(v)) for v in q)} {' '.join(repr(float(v)) for v in t)} {i} {c.name}")
        ims.append("")
    pts = ["# 3D point list: POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"]
    if dataset.points is not None and dataset.point_colors is not None:
        rgb = (np.clip(dataset.point_colors, 0, 1) * 255).round().astype(int)
        for j, (p, col) in enumerate(zip(dataset.points, rgb), start=1):
            pts.append(f"{j} {p[0]!r} {p[1]!r} {p[2]!r} {col[0]} {col[1]} {col[2]} 0")
    for name, lines in (("cameras.txt", cams), ("images.txt", ims), ("points3D.txt", pts)):
        (folder / name).write_text("\n".join(lines) + "\n")
    return folder


def export_stage(trainer: Trainer, inputs: Inputs, workdir: Union[str, Path], history: list[list[float]],
                 out: Optional[Union[str, Path]] = None) -> dict:
    """Stage 4: ``splats.ply``, ``cameras/``, ``loss.png``, ``envmap.png`` (the learned light, an
    equirectangular image, with materials) and the mesh copied to ``out`` (atomically).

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
    mesh_path = workdir / "mesh.ply"
    if out is not None:
        target = Path(out)
        copy_atomic(mesh_path, target)
        mesh_path = target
    outputs["mesh (PLY, vertex colours)"] = str(mesh_path)
    outputs["report"] = str(workdir / "report.md")
    return outputs
