"""Benchmark: TSDF fusion + mesh extraction of gs2m against Open3D 0.19's ScalableTSDFVolume.

Fuses the ground-truth depth passes (EXR, z-depth, 1e10 on the background) and the PNG colours of
the training views of a scene made by the scene generator (default: shiny_courtyard_256) with both
tools at the same voxel size, truncation and depth cut-off (GS-2M's default preset: cut-off
2E, voxel 2E/1024, truncation 4 voxels, E = 1.1 × the largest camera distance from their mean),
keeps the largest connected component, and compares both meshes with gt_mesh.ply (Chamfer and F1
from gs2m.metrics.chamfer). Open3D gets cx − 0.5, cy − 0.5 (its pixel centres are integers) so both
see the same geometry. Open3D is optional (`pip install open3d-cpu==0.19.0`; 0.20 returns empty
meshes) and never a dependency of gs2m.

    python benchmarks/mesh.py [--scene DIR] [--adapter cpu] [--repeat 2]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

import gs2m
from gs2m import _core
from gs2m.metrics import chamfer


def load_scene(scene: Path, split: str = "train"):
    import OpenEXR

    cams = [c for c in json.loads((scene / "cameras.json").read_text())["cameras"] if c["split"] == split]
    depths, colors, ks, vms = [], [], [], []
    for c in cams:
        stem = scene / Path(c["image"]).with_suffix("")
        with OpenEXR.File(str(stem.with_suffix(".exr"))) as f:
            part = next(p for p in f.parts if p.name() == "ViewLayer.Depth")
            depths.append(np.ascontiguousarray(part.channels["ViewLayer.Depth.Z"].pixels, dtype=np.float32))
        colors.append(_core.read_image(stem.with_suffix(".png"))[..., :3])
        vm = np.eye(4)
        vm[:3, :3], vm[:3, 3] = np.array(c["R_w2c"]), np.array(c["t_w2c"])
        ks.append(np.array(c["K"], dtype=np.float64))
        vms.append(vm)
    return depths, colors, np.stack(ks), np.stack(vms)


def preset(vms: np.ndarray) -> tuple[float, float, float]:
    centres = np.stack([-vm[:3, :3].T @ vm[:3, 3] for vm in vms])
    extent = 1.1 * np.linalg.norm(centres - centres.mean(0), axis=1).max()
    depth_max = 2 * extent
    voxel = depth_max / 1024
    return depth_max, voxel, 4 * voxel


def run_open3d(depths, colors, ks, vms, depth_max, voxel, trunc):
    import open3d as o3d

    vol = o3d.pipelines.integration.ScalableTSDFVolume(
        voxel_length=voxel, sdf_trunc=trunc, color_type=o3d.pipelines.integration.TSDFVolumeColorType.RGB8
    )
    t0 = time.perf_counter()
    for d, c, k, vm in zip(depths, colors, ks, vms):
        h, w = d.shape
        dd = np.where(d <= depth_max, d, 0).astype(np.float32)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(np.ascontiguousarray(c)), o3d.geometry.Image(dd),
            depth_scale=1.0, depth_trunc=depth_max, convert_rgb_to_intensity=False,
        )
        intr = o3d.camera.PinholeCameraIntrinsic(w, h, k[0, 0], k[1, 1], k[0, 2] - 0.5, k[1, 2] - 0.5)
        vol.integrate(rgbd, intr, vm)
    t1 = time.perf_counter()
    mesh = vol.extract_triangle_mesh()
    labels, counts, _ = mesh.cluster_connected_triangles()
    labels = np.asarray(labels)
    mesh.remove_triangles_by_mask(labels != int(np.argmax(np.asarray(counts))))
    mesh.remove_unreferenced_vertices()
    t2 = time.perf_counter()
    return (np.asarray(mesh.vertices), np.asarray(mesh.triangles)), t1 - t0, t2 - t1


def run_gs2m(depths, colors, ks, vms, depth_max, voxel, trunc, adapter, free_space):
    # With free space the scene's separate objects are no longer joined by fins, so keeping only
    # the largest component would drop objects: keep every component of >= 100 faces instead.
    t0 = time.perf_counter()
    mesh = gs2m.extract_mesh(
        depths, {"K": ks, "viewmat": vms}, colors=colors, voxel_size=voxel, truncation=trunc,
        depth_max=depth_max, free_space=free_space, adapter=adapter, keep=100 if free_space else "largest",
    )
    wall = time.perf_counter() - t0
    st = mesh.metadata["gs2m"]["stats"]
    return mesh, st["fusion_seconds"], st["extraction_seconds"], wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", type=Path, default=Path("/work/shared/scenes/shiny_courtyard_256"))
    ap.add_argument("--adapter", default=None, help="gs2m adapter (default: GS2M_ADAPTER or auto)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per tool (the best is reported)")
    ap.add_argument("--samples", type=int, default=200_000)
    args = ap.parse_args()

    depths, colors, ks, vms = load_scene(args.scene)
    depth_max, voxel, trunc = preset(vms)
    gt = args.scene / "gt_mesh.ply"
    print(f"{len(depths)} views {depths[0].shape[1]}x{depths[0].shape[0]}; cut-off {depth_max:.4f}, voxel {voxel:.5f}, truncation {trunc:.5f}")
    print(f"gs2m adapter: {gs2m.adapter_info(args.adapter)['name']}")
    try:
        import open3d  # noqa: F401

        have_o3d = True
    except ImportError:
        have_o3d = False
        print("note: open3d is not importable (pip install open3d-cpu==0.19.0); only gs2m is measured")
    # Open3D runs first, before gs2m opens its device: once lavapipe's worker threads exist,
    # Open3D's OpenMP fusion measured 3-4x slower on a 2-core machine. The best of the runs is kept.
    best: dict = {}
    for _ in range(args.repeat if have_o3d else 0):
        r = run_open3d(depths, colors, ks, vms, depth_max, voxel, trunc)
        if "o3d" not in best or r[1] + r[2] < best["o3d"][1] + best["o3d"][2]:
            best["o3d"] = r
    for free_space in (False, True):  # warm-up: device, shader compilation
        run_gs2m(depths, colors, ks, vms, depth_max, voxel, trunc, args.adapter, free_space)
    for _ in range(args.repeat):
        for free_space in (False, True):
            r = run_gs2m(depths, colors, ks, vms, depth_max, voxel, trunc, args.adapter, free_space)
            if free_space not in best or r[1] + r[2] < best[free_space][1] + best[free_space][2]:
                best[free_space] = r
    rows = []
    if have_o3d:
        o = best["o3d"]
        rows.append(("open3d 0.19", o[1], o[2], len(o[0][1]), "-", chamfer(o[0], gt, samples=args.samples)))
    for free_space in (False, True):
        mesh, fus, ext, wall = best[free_space]
        print(mesh.metadata["gs2m"]["report"])
        wt = "yes" if mesh.metadata["gs2m"]["stats"]["watertight"] else "no"
        name = "gs2m free-space" if free_space else "gs2m"
        rows.append((name, fus, ext, len(mesh.faces), wt, chamfer(mesh, gt, samples=args.samples), wall))
    print(f"\n{'tool':<18}{'fusion s':>9}{'extract s':>10}{'total s':>9}{'faces':>9}{'closed':>7}{'chamfer':>10}{'acc':>9}{'comp':>9}{'F1':>7}{'speed-up':>9}")
    base = rows[0][1] + rows[0][2] if rows and rows[0][0].startswith("open3d") else None
    for r in rows:
        total = r[1] + r[2]
        up = f"{base / total:.2f}x" if base else "-"
        m = r[5]
        print(f"{r[0]:<18}{r[1]:>9.3f}{r[2]:>10.3f}{total:>9.3f}{r[3]:>9}{r[4]:>7}{m['chamfer']:>10.5f}{m['accuracy']:>9.5f}{m['completeness']:>9.5f}{m['f1']:>7.3f}{up:>9}")
    print(f"(F1 threshold {rows[-1][5]['threshold']:.5f}; gs2m's fusion includes planning, its extraction the clean-up; wall time of the call: "
          + ", ".join(f"{r[0]} {r[6]:.3f} s" for r in rows if len(r) > 6) + ")")


if __name__ == "__main__":
    main()
