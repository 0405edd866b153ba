"""Geometry benchmark: median absolute depth error on the test views with GS-2M's geometric terms
on vs off at the same iteration count, and the iteration-time ratio (issue target: error halved,
time ≤ 2.2×). Ground truth: the scene's EXR ``Depth`` pass, which is z-depth like gs2m's depth.

    python benchmarks/geometry.py [--scene ../shared/scenes/shiny_courtyard_256] [--iterations 7000]
                                  [--downscale 1] [--ncc-scale S] [--adapter cpu] [--init-points 100000]
                                  [--set lambda_plane=0 ...] [--only on|off] [--materials] [--checkpoints DIR]

``--set`` overrides TrainConfig fields of the geometry-on run (ablations: ``lambda_dn=0``,
``lambda_mv=0``, ``lambda_plane=0``, ``geometry_from_iter=...`` after scaling); ``--only`` runs
one side. ``--materials`` runs both sides as the full model (PBR shading, L_ro) instead of
"w/o BRDF": a mirror's reflections, which w/o BRDF places behind its surface, are then shaded.

Needs ``pip install OpenEXR`` (benchmark only). Not a test.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

import gs2m
from timing import checkpoint_for, config_overrides, same_scene_ms, scene_parser, timed_training


def gt_depth(scene: Path, name: str, downscale: int) -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(str(scene / "test" / f"{name}.exr")) as f:
        part = next(p for p in f.parts if p.name() == "ViewLayer.Depth")
        z = np.asarray(part.channels["ViewLayer.Depth.Z"].pixels, np.float64)
    h, w = z.shape[0] // downscale, z.shape[1] // downscale
    z = z[: h * downscale, : w * downscale].reshape(h, downscale, w, downscale)
    # Nearest, not mean: averaging across a silhouette would invent depths.
    return z[:, downscale // 2, :, downscale // 2]


def depth_residuals(trainer: gs2m.Trainer, test: gs2m.Dataset, scene: Path,
                    downscale: int, first_surface: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rendered minus true z-depth over the test views' object pixels (mask ≈ 1, finite GT;
    positive = behind the true surface), and those pixels' true surface points in world space.
    The depth is the blend's unbiased depth, or with ``first_surface`` the mesh's (that opacity's)."""
    residuals, points = [], []
    for cam, mask in zip(test.cameras, test.masks):
        depth = trainer.render(cam, first_surface=first_surface)["depth"]
        gt = gt_depth(scene, Path(cam.name).stem, downscale)
        ok = (mask > 0.99) & (gt < 1e3) & (depth > 0)
        residuals.append(depth[ok] - gt[ok])
        v, u = np.nonzero(ok)
        k, view = np.asarray(cam.K, np.float64), np.asarray(cam.viewmat, np.float64)
        x_cam = np.stack([(u + 0.5 - k[0, 2]) / k[0, 0], (v + 0.5 - k[1, 2]) / k[1, 1], np.ones(len(u))], 1) * gt[ok][:, None]
        points.append((x_cam - view[:3, 3]) @ view[:3, :3])  # Rᵀ(x − t) as row vectors
    return np.concatenate(residuals), np.concatenate(points)


def depth_error(trainer: gs2m.Trainer, test: gs2m.Dataset, scene: Path, downscale: int) -> float:
    """Median absolute depth error over the test views' object pixels (mask ≈ 1, finite GT)."""
    return float(np.median(np.abs(depth_residuals(trainer, test, scene, downscale)[0])))


def run(train, test, scene, cfg, adapter, downscale, checkpoint=None, same_scene=False):
    trainer, times = timed_training(train, cfg, adapter, checkpoint)
    if same_scene:
        on, off, ratio = same_scene_ms(trainer, train, cfg, adapter, geometry=False)
        print(f"same scene ({trainer.num_gaussians} Gaussians), ms per step: on {on:.1f}, off {off:.1f} ({ratio:.2f}×)")
    late = times[len(times) // 2 :]  # the second half is in the geometry stage
    return depth_error(trainer, test, scene, downscale), 1e3 * float(np.median(late)), trainer.num_gaussians


def main() -> None:
    p = scene_parser(__doc__)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a TrainConfig field of the geometry-on run (after scaling)")
    p.add_argument("--only", choices=["on", "off"], default=None)
    p.add_argument("--materials", action="store_true", help="the full model on both sides (default: w/o BRDF)")
    a = p.parse_args()
    train = gs2m.load_dataset(a.scene, split="train", downscale=a.downscale, ncc_scale=a.ncc_scale)
    test = gs2m.load_dataset(a.scene, split="test", downscale=a.downscale)
    print(f"geometry benchmark — {a.scene.name} at {train.cameras[0].width}², {a.iterations} iterations, "
          f"adapter {gs2m.adapter_info(a.adapter)['name']}")
    # The same variant on both sides ("w/o BRDF" unless --materials): this measures the geometric terms.
    base = gs2m.TrainConfig(init_points=a.init_points, materials=a.materials).scaled(a.iterations)
    try:
        overrides = config_overrides(base, a.set)
    except ValueError as err:
        p.error(f"--set {err}")
    cfg_on = dataclasses.replace(base, **overrides)
    if overrides:
        print(f"geometry-on overrides: {overrides}")
    res = {}
    if a.only != "off":
        res["geometry_on"] = run(train, test, a.scene, cfg_on, a.adapter, a.downscale, checkpoint_for(a, "on"),
                                 same_scene=True)
    if a.only != "on":
        res["geometry_off"] = run(train, test, a.scene, dataclasses.replace(base, geometry=False), a.adapter,
                                  a.downscale, checkpoint_for(a, "off"))
    print(json.dumps({k: {"median_depth_error": v[0], "ms_per_it": v[1], "gaussians": v[2]} for k, v in res.items()},
                     indent=1))
    if len(res) == 2:
        on, off = res["geometry_on"], res["geometry_off"]
        print(f"depth error on/off = {on[0] / off[0]:.3f} (target ≤ 0.5); "
              f"iteration time on/off = {on[1] / off[1]:.2f} (target ≤ 2.2)")


if __name__ == "__main__":
    main()
