"""The timings of the device check (``benchmarks/device.sh``), as one JSON: the adapter, the
renderer forward and backward, training steps of the three variants on the development scene,
the per-stage split of a full-model step, and a full-model step on a DTU-size synthetic scene.

    python benchmarks/device_bench.py --scene DIR --out device.json [--adapter nvidia] [--quick]

``--quick`` (lavapipe, to know the script works before a GPU is at hand): 64² instead of 256²,
10 steps instead of 100, 10k instead of 100k splats in the render bench, the DTU-size scene at
200×150 with 9 views instead of 800×600 with 49. Not a test.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import gs2m
from gs2m.cameras import Camera
from gs2m.memory import peak_rss_mib
from timing import stages

# The variants of issue 19's table, each timed from its first step in its own stage.
VARIANTS = {"RGB only": {"geometry": False, "materials": False}, "w/o BRDF": {"materials": False}, "full": {}}


def median_ms(fn, repeats: int) -> float:
    """Median wall milliseconds of ``fn()`` over ``repeats`` calls after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def random_splats(n: int, rng: np.random.Generator) -> dict:
    """``n`` Gaussians in the unit ball with random colours, as ``gs2m.render`` takes them."""
    q = rng.normal(size=(n, 4))
    return {"means": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
            "quats": (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
            "scales": np.exp(rng.uniform(-4.5, -3, (n, 3))).astype(np.float32),
            "opacities": rng.uniform(0.3, 0.9, n).astype(np.float32),
            "colors": rng.uniform(0, 1, (n, 3)).astype(np.float32)}


def orbit(count: int, width: int, height: int, radius: float = 3.0) -> list[Camera]:
    """``count`` cameras on a sphere around the origin (a Fibonacci spiral), looking at it."""
    cams = []
    for i in range(count):
        z = 1 - 2 * (i + 0.5) / count
        phi = i * np.pi * (3 - np.sqrt(5))
        eye = radius * np.array([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z])
        forward = -eye / np.linalg.norm(eye)
        right = np.cross(forward, [0.0, 0.0, 1.0] if abs(z) < 0.99 else [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        rot = np.stack([right, down, forward])
        k = np.array([[0.9 * width, 0, width / 2], [0, 0.9 * width, height / 2], [0, 0, 1]])
        cams.append(Camera.from_rt(k, rot, -rot @ eye, width, height, f"view_{i:03d}"))
    return cams


def bench_render(n: int, size: tuple[int, int], adapter: str | None) -> dict:
    splats = random_splats(n, np.random.default_rng(0))
    cam = orbit(1, *size)[0]
    args = dict(viewmat=cam.viewmat, K=cam.K, width=size[0], height=size[1], adapter=adapter)
    out = gs2m.render(**splats, **args)
    grads = {"color": np.ones_like(out["color"]), "depth": np.ones_like(out["depth"])}
    return {"splats": n, "size": list(size),
            "forward_ms": median_ms(lambda: gs2m.render(**splats, **args), 10),
            "backward_ms": median_ms(lambda: gs2m.render_backward(**splats, **args, grad_outputs=grads), 10)}


def bench_render_portable(n: int, size: tuple[int, int], adapter: str | None) -> dict:
    """``bench_render`` on the core-WGSL path (``GS2M_PORTABLE=1``: no subgroups), in a child
    process, since a process opens one device per adapter."""
    args = [sys.executable, __file__, "--render-only", str(n), str(size[0]), str(size[1])]
    args += ["--adapter", adapter] if adapter else []
    env = {**os.environ, "GS2M_PORTABLE": "1"}
    out = subprocess.run(args, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def bench_training(data: gs2m.Dataset, steps: int, adapter: str | None, init_points: int) -> dict:
    """Milliseconds per step of each variant, every step in the variant's last stage (the geometry
    and material stages start at iteration 1), and the full model's per-stage split."""
    out = {}
    for name, changes in VARIANTS.items():
        cfg = gs2m.TrainConfig(iterations=steps + 1, init_points=init_points, geometry_from_iter=0, plane_from_iter=0,
                               material_from_iter=0, densify_until=0, trim_every=0, opacity_reset_every=0, **changes)
        trainer = gs2m.Trainer(data, cfg, adapter=adapter)
        ms = median_ms(trainer.step, steps)
        out[name] = {"ms_per_step": ms, "gaussians": trainer.num_gaussians}
    cfg = dataclasses.replace(cfg, iterations=6)
    try:
        trainer = gs2m.Trainer(data, cfg, adapter=adapter, profile=True)
        per_step = []
        for _ in range(5):
            t0 = time.perf_counter()
            trainer.step()
            per_step.append(stages(trainer.last_profile(), 1e3 * (time.perf_counter() - t0)))
        out["full stages (ms, median of 5)"] = {k: float(np.median([s[k] for s in per_step])) for k in per_step[0]}
    except gs2m.errors.AdapterError as err:  # no timestamp queries on this adapter
        out["full stages (ms, median of 5)"] = f"not profiled: {err}"
    return out


def bench_dtu_size(views: int, size: tuple[int, int], splats: int, adapter: str | None) -> dict:
    """A full-model step on a synthetic scene of DTU's size: ``views`` renders of random splats."""
    scene = random_splats(splats, np.random.default_rng(1))
    cams = orbit(views, *size)
    images = [np.clip(gs2m.render(**scene, viewmat=c.viewmat, K=c.K, width=size[0], height=size[1],
                                  background=(0.5, 0.5, 0.5), adapter=adapter)["color"], 0, 1) for c in cams]
    centres = np.stack([c.center for c in cams])
    data = gs2m.Dataset(cameras=cams, image_paths=[Path(c.name) for c in cams], images=images, masks=None,
                        points=scene["means"], point_colors=scene["colors"],
                        extent=1.1 * float(np.linalg.norm(centres - centres.mean(0), axis=1).max()), format="nerf")
    cfg = gs2m.TrainConfig(iterations=10, geometry_from_iter=0, plane_from_iter=0, material_from_iter=0,
                           densify_until=0, trim_every=0, opacity_reset_every=0)
    trainer = gs2m.Trainer(data, cfg, adapter=adapter)
    return {"views": views, "size": list(size), "gaussians": trainer.num_gaussians,
            "full_ms_per_step": median_ms(trainer.step, 5)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", type=Path, help="a NeRF-format scene (the kit's shiny_courtyard_256)")
    p.add_argument("--out", type=Path)
    p.add_argument("--adapter", default=None)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--render-only", nargs=3, type=int, metavar=("N", "W", "H"),
                   help="print only the render bench's JSON (for the portable path's child process)")
    a = p.parse_args()
    if a.render_only:
        n, w, h = a.render_only
        print(json.dumps(bench_render(n, (w, h), a.adapter)))
        return
    if a.scene is None or a.out is None:
        p.error("--scene and --out are required")
    q = a.quick
    started = time.perf_counter()
    result = {"adapter": gs2m.adapter_info(a.adapter), "quick": q}
    print(f"adapter: {result['adapter']['name']} ({result['adapter']['backend']})", flush=True)
    result["render"] = bench_render(10_000 if q else 100_000, (256, 256) if q else (800, 600), a.adapter)
    print(f"render: {result['render']}", flush=True)
    result["render_portable"] = bench_render_portable(result["render"]["splats"], result["render"]["size"], a.adapter)
    print(f"render, portable path: {result['render_portable']}", flush=True)
    data = gs2m.load_dataset(a.scene, split="train", downscale=4 if q else 1)
    result["train"] = bench_training(data, 10 if q else 100, a.adapter, 5_000 if q else 30_000)
    print(f"train: {json.dumps(result['train'])}", flush=True)
    result["dtu_size"] = bench_dtu_size(9 if q else 49, (200, 150) if q else (800, 600), 10_000 if q else 100_000,
                                        a.adapter)
    print(f"DTU size: {result['dtu_size']}", flush=True)
    result["seconds"] = time.perf_counter() - started
    result["peak_host_mib"] = peak_rss_mib()
    a.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
