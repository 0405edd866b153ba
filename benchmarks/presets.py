"""Time to quality of the `reconstruct` presets on the bundled sample: train-view PSNR and the objects'
Chamfer distance against wall time. Not a test.

Each preset runs as `gs2m reconstruct examples/sample --preset P` does (SfM on the photos, the preset's
schedule), and at --points evenly spaced iterations the mesh is extracted and scored:

- the SfM camera centres are fitted to the true ones (`cameras.json`) by a similarity, which maps the
  mesh into the ground truth's frame;
- the mesh is cropped to the objects' box (`gt_mesh.ply`'s bounds with 5 % of its diagonal around
  it, the bottom raised 2 % above the ground the objects stand on, so the ground disk is left out),
  the ground truth cut at the same height (the objects' bases on the ground are seen by no
  camera), and their Chamfer distance is given as a percentage of that diagonal (issue 18's
  target: ≤ 1.5 %, with the train-view PSNR ≥ 24 dB); per object (sphere, cube, Suzanne) over the
  mesh's faces nearest to it.

Wall time is SfM + training up to that iteration; the extraction's own time is printed beside it.
`--surface-opacity Q …` extracts each scored iteration once per Q (the depth fused: each pixel's
first surface at accumulated opacity Q, 0 = the unbiased depth of the whole blend), the training
shared.

    python benchmarks/presets.py --presets fast            # a few minutes on 2 CPU cores
    python benchmarks/presets.py --presets fast default    # default: hours on a CPU
    python benchmarks/presets.py --presets fast --set iterations=600 --set resolution=256
    python benchmarks/presets.py --presets fast --points 1 --surface-opacity 0 0.15 0.3 0.5
    python benchmarks/presets.py --points 1 --input ../shared/scenes/shiny_courtyard_256 \
        --scene ../shared/scenes/shiny_courtyard_256   # its NeRF cameras: no SfM
"""

from __future__ import annotations

import argparse
import ast
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

import gs2m
from gs2m.extract_stage import extract_stage
from gs2m.inputs import prepare_inputs
from gs2m.memory import fit_memory
from gs2m.mesh import SURFACE_OPACITY
from gs2m.options import PRESETS, resolve_options, train_config
from gs2m.sfm import align_similarity
from materials import object_chamfers, objects
from timing import commit

HERE = Path(__file__).resolve().parent
SAMPLE = HERE.parent / "examples" / "sample"
SCENE = HERE.parent.parent / "shared" / "scenes" / "ground_checker_256"


def objects_score(mesh: trimesh.Trimesh, cameras: list[gs2m.Camera], scene: Path) -> dict:
    """Chamfer (and F1) of the mesh and of the ground truth, both cropped to the objects' box, in % of
    the objects' diagonal; per object over the mesh's faces nearest to it."""
    truth = {Path(c["image"]).name: np.array(c["c2w_opencv"])[:3, 3]
             for c in json.loads((scene / "cameras.json").read_text())["cameras"] if c["split"] == "train"}
    src = np.array([c.center for c in cameras])
    dst = np.array([truth[Path(c.name).name] for c in cameras])
    s, R, t = align_similarity(src, dst)
    gt = trimesh.load(scene / "gt_mesh.ply", process=False)
    diag = float(np.linalg.norm(gt.bounds[1] - gt.bounds[0]))
    lo, hi = gt.bounds[0] - 0.05 * diag, gt.bounds[1] + 0.05 * diag
    lo[2] = gt.bounds[0][2] + 0.02 * diag  # the objects stand on the ground (z = 0): leave it out
    verts = s * mesh.vertices @ R.T + t
    inside = np.all((verts >= lo) & (verts <= hi), axis=1)
    faces = mesh.faces[inside[mesh.faces].all(axis=1)]
    if len(faces) == 0:
        return {"chamfer_pct": float("inf"), "f1": 0.0, "faces": 0}
    cropped = trimesh.Trimesh(verts, faces, process=False)
    # The truth is cut at the same height: the bases on the ground (the cube's bottom face, the
    # sphere's contact cap) are seen by no camera, as DTU's protocol drops what is below its plane.
    objs = objects(gt, floor=float(lo[2]))
    r = gs2m.evaluate(cropped, trimesh.util.concatenate(list(objs.meshes.values())), samples=100_000)
    each = {name: 100 * c / diag for name, c in object_chamfers(cropped, objs).items()}
    return {"chamfer_pct": 100 * r["chamfer"] / diag, "f1": r["f1"], "faces": len(faces), "objects_pct": each}


def curve(preset: str, overrides: dict, points: int, adapter: str | None, surfaces: list[float],
          source: Path = SAMPLE, scene: Path = SCENE) -> list[dict]:
    """Train one preset on ``source`` (the sample); score the mesh at ``points`` iterations of its
    schedule against ``scene``'s truth."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        opts = resolve_options({"preset": preset, "quiet": True, "adapter": adapter, **overrides})
        start = time.perf_counter()
        inputs = prepare_inputs(source, Path(tmp), opts)
        sfm_s = time.perf_counter() - start
        config = train_config(opts, fit_memory(inputs.dataset, opts, gs2m.adapter_info(adapter), lambda m: None))
        trainer = gs2m.Trainer(inputs.dataset, config, adapter)
        marks = sorted({round(config.iterations * (k + 1) / points) for k in range(points)})
        train_s = 0.0
        for mark in marks:
            t0 = time.perf_counter()
            while trainer.iteration < mark:
                trainer.step()
            train_s += time.perf_counter() - t0
            for q in surfaces:
                t0 = time.perf_counter()
                mesh, info = extract_stage(trainer, inputs, Path(tmp) / f"it{mark}-{q}", adapter=adapter,
                                           surface_opacity=q)
                rows.append({"preset": preset, "iteration": mark, "surface_opacity": q, "wall_s": sfm_s + train_s,
                             "extract_s": time.perf_counter() - t0, "psnr": info["psnr_train"],
                             "gaussians": trainer.num_gaussians,
                             **objects_score(mesh, inputs.dataset.cameras, scene)})
                r = rows[-1]
                each = " / ".join(f"{v:.2f}" for v in r["objects_pct"].values())
                print(f"{preset:8} {mark:6d} {q:5.2f} {r['wall_s']:8.1f} {r['extract_s']:8.1f} {r['psnr']:7.2f} "
                      f"{r['chamfer_pct']:9.3f} {each:>20} {r['f1']:6.3f} {r['gaussians']:9,d}", flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", nargs="+", default=["fast"], choices=sorted(PRESETS))
    p.add_argument("--points", type=int, default=4, help="iterations scored per preset (evenly spaced)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a reconstruct option (iterations=600, resolution=256, train={'init_points': 5000})")
    p.add_argument("--surface-opacity", type=float, nargs="+", default=[SURFACE_OPACITY],
                   help="the extractions' depth (gs2m.mesh.SURFACE_OPACITY; 0: the blend's unbiased depth)")
    p.add_argument("--input", type=Path, default=SAMPLE, help="what to reconstruct (default: the sample's photos)")
    p.add_argument("--scene", type=Path, default=SCENE, help="its truth: cameras.json and gt_mesh.ply")
    p.add_argument("--adapter", default=None)
    a = p.parse_args()
    overrides = {k: ast.literal_eval(v) for k, v in (s.split("=", 1) for s in a.set)}
    info = gs2m.adapter_info(a.adapter)
    print(f"commit {commit()}, adapter {info['name']}, overrides {overrides or 'none'}")
    print(f"{'preset':8} {'iter':>6} {'q':>5} {'wall s':>8} {'mesh s':>8} {'PSNR':>7} {'Chamfer%':>9} "
          f"{'sphere/cube/suzanne%':>20} {'F1':>6} {'Gaussians':>9}")
    for preset in a.presets:
        curve(preset, overrides, a.points, a.adapter, a.surface_opacity, a.input, a.scene)


if __name__ == "__main__":
    main()
