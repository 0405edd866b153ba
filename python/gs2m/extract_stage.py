"""Stage 3, mesh extraction: render every training view, write its maps, fuse the depths (TSDF)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Union

import numpy as np

from .cameras import Camera
from .errors import InputError
from .inputs import Inputs
from .progress import Run
from .training import Trainer


def extract_stage(trainer: Trainer, inputs: Inputs, workdir: Union[str, Path], *, voxel_size: Optional[float] = None,
                  adapter: Optional[str] = None, run: Optional[Run] = None, glb: bool = True,
                  surface_opacity: Optional[float] = None) -> tuple[Any, dict]:
    """Stage 3: render every training view, write its maps, fuse the depths into a mesh.

    Each view's depth (the first surface at ``surface_opacity``, default
    :data:`gs2m.mesh.SURFACE_OPACITY`) is used where the render's alpha is above 0.5 (and, with
    masks, inside the mask). With masks the pixels outside them are observed as free space (``free_space=True``),
    which carves the silhouettes, and every component of at least 500 faces is kept; without
    masks only the largest connected component is kept (the rest are floaters).

    In a material run the colour (of the maps, the PSNR and the mesh) is the PBR image once the
    material stage has run, as in GS-2M; the SH colour stops training when that stage starts.

    Writes ``workdir/maps/<view>/{render,depth,normal}.png`` (plus ``albedo``, ``roughness``,
    ``metallic``, ``diffuse`` and ``specular`` with materials), ``workdir/mesh.ply``,
    ``workdir/preview.png`` and, with ``glb``, ``workdir/mesh.glb`` (:func:`gs2m.mesh.export_textured`).

    Returns:
        ``(mesh, info)``: the ``trimesh.Trimesh`` and a dict with ``psnr_train``, ``preview``, the
        mesh statistics and (with ``glb``) the GLB's.
    """
    from .mesh import SURFACE_OPACITY, default_keep, export_textured, extract_mesh, first_surface
    from .report import depth_to_uint8, image_grid, normal_to_uint8, to_uint8, write_png

    run = run or Run(quiet=True)
    surface_opacity = SURFACE_OPACITY if surface_opacity is None else surface_opacity
    surface = first_surface(surface_opacity)
    workdir = Path(workdir)
    data = inputs.dataset
    n = len(data.cameras)
    depths, colors, valid = [], [], []
    preview_rows, picks = [], set(np.linspace(0, n - 1, min(4, n)).round().astype(int).tolist())
    mse = []
    maps = workdir / "maps"
    bar = run.bar(n, "extract: render", unit="view")
    for i, cam in enumerate(data.cameras):
        out = trainer.render(cam, first_surface=surface)
        ok = out["alpha"] > 0.5
        target = data.images[i]
        if data.masks is not None:
            ok &= data.masks[i] > 0.5
            target = target * data.masks[i][..., None]  # composited over the black training background
        color = np.clip(out["pbr" if trainer.shaded else "color"], 0.0, 1.0)
        mse.append(float(np.mean((color - target) ** 2)))
        depths.append(np.where(ok, out["depth"], 0.0).astype(np.float32))
        colors.append(to_uint8(color))
        valid.append(ok)
        vdir = maps / Path(cam.name).stem
        vdir.mkdir(parents=True, exist_ok=True)
        dimg, _, _ = depth_to_uint8(out["depth"], out["alpha"] > 0.5)
        nimg = normal_to_uint8(out["normal"], out["alpha"] > 0.5)
        write_png(vdir / "render.png", colors[-1])
        write_png(vdir / "depth.png", dimg)
        write_png(vdir / "normal.png", nimg)
        for name in ("albedo", "roughness", "metallic", "diffuse", "specular"):
            if name in out:
                write_png(vdir / f"{name}.png", to_uint8(out[name]))
        if i in picks:
            preview_rows.append([to_uint8(target), colors[-1], dimg, nimg])
        bar.update(1)
    bar.close()
    write_png(workdir / "preview.png", image_grid(preview_rows))
    has_masks = data.masks is not None
    if not any(v.any() for v in valid):
        raise InputError("extract: no view has depth where the render is opaque; the training did not converge — "
                         "train longer (--iterations) or check the inputs")
    fbar = run.bar(1, "extract: fuse", unit="mesh")
    mesh = extract_mesh(depths, data.cameras, colors=colors, masks=valid, voxel_size=voxel_size,
                        free_space=has_masks, keep=default_keep(has_masks),
                        out=workdir / "mesh.ply", adapter=adapter)
    fbar.update(1)
    fbar.close()
    stats = dict(mesh.metadata["gs2m"]["stats"])
    if voxel_size is None:
        run.notice(f"TSDF voxel size {stats['voxel_size']:.4g} ({stats['voxel_rule']}); set --voxel-size to choose")
    psnr = float(-10 * np.log10(max(float(np.mean(mse)), 1e-12)))
    info = {"psnr_train": psnr, "preview": "preview.png", "stats": stats, "free_space": has_masks,
            "surface_opacity": surface_opacity}
    if glb:
        # The baker needs the mesh's atlas before it reads a view, so the views are rendered again
        # (one at a time) rather than all kept from the loop above: a second render pass costs less
        # than the baking, and memory stays at one view's maps.
        gbar = run.bar(1, "extract: glb", unit="asset")
        info["glb"] = export_textured(mesh, workdir / "mesh.glb", trainer, surface_opacity=surface_opacity)
        gbar.update(1)
        gbar.close()
    return mesh, info
