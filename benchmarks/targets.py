"""The numeric targets of the training, geometry and materials issues from three training runs:
what train.py, geometry.py and materials.py measure, without training a configuration twice (for
a device whose time is short).

    python benchmarks/targets.py [--scene ../shared/scenes/shiny_courtyard_256] [--iterations 7000]
                                 [--downscale 1] [--ncc-scale S] [--init-points 100000] [--adapter A]
                                 [--lambda-ref 0.7] [--checkpoints DIR]

Runs (GS-2M's schedule compressed to --iterations):
- "w/o BRDF": geometric terms on, materials off: train.py's run, geometry.py's "on" side and
  materials.py's "w/o BRDF" side;
- "RGB only": geometric terms and materials off: the training engine alone (issue 3's PSNR) and
  geometry.py's "off" side;
- "full": the full model (geometric terms and materials).

Prints, per run: PSNR on the train and test views, the median depth error on the test views, the
Gaussians, the median ms per iteration of the run's second half (and the first run's host peak RSS);
the sphere Chamfer (w/o BRDF and full) and the per-object roughness (full); the per-stage split of
20 profiled w/o-BRDF and full steps; and the issues' ratios, each against its target (the time
ratios from the runs' medians and from steps resumed from one trained scene). ``--checkpoints DIR``
checkpoints each run every 250 iterations and continues it when the same command runs again (three
256² runs take about 6 hours on two CPU cores). Needs OpenEXR, trimesh and scipy (benchmark only).
Not a test.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

import gs2m
from gs2m.memory import peak_rss_mib
from geometry import depth_error
from materials import LAMBDA_REF, objects, per_object_chamfer, per_object_depth, per_object_materials
from timing import checkpoint_for, commit, resumed_steps, same_scene_ms, scene_parser, stage_table, timed_training
from train import psnr


# The runs timed against a variant on their own trained scene: what each issue's time target compares.
SAME_SCENE = {"full": {"materials": False}, "w/o BRDF": {"geometry": False}}


def main() -> None:
    p = scene_parser(__doc__)
    p.add_argument("--lambda-ref", type=float, default=LAMBDA_REF)
    a = p.parse_args()
    train = gs2m.load_dataset(a.scene, split="train", downscale=a.downscale, ncc_scale=a.ncc_scale)
    test = gs2m.load_dataset(a.scene, split="test", downscale=a.downscale)
    objs = objects(trimesh.load(a.scene / "gt_mesh.ply", process=False))
    info = gs2m.adapter_info(a.adapter)
    print(f"gs2m targets — {a.scene.name} at {train.cameras[0].width}×{train.cameras[0].height}, {a.iterations} "
          f"iterations, adapter {info['name']} ({info['backend']}), commit {commit()}", flush=True)
    base = gs2m.TrainConfig(init_points=a.init_points, lambda_ref=a.lambda_ref).scaled(a.iterations)
    runs = {"w/o BRDF": dataclasses.replace(base, materials=False),
            "RGB only": dataclasses.replace(base, materials=False, geometry=False),
            "full": base}
    rows: dict[str, dict[str, float]] = {}
    for name, cfg in runs.items():
        trainer, times = timed_training(train, cfg, a.adapter, checkpoint_for(a, name))
        row = {"psnr_train": psnr(trainer, train), "psnr_test": psnr(trainer, test),
               "depth_error": depth_error(trainer, test, a.scene, a.downscale), "gaussians": trainer.num_gaussians,
               "ms_per_it": 1e3 * float(np.median(times[len(times) // 2:]))}
        if not rows:  # later runs' peaks would include the mesh extractions before them
            row["peak_rss_mib"] = peak_rss_mib()
        for k, (abs_e, e) in per_object_depth(trainer, test, a.scene, a.downscale, objs).items():
            row[f"depth_{k}"], row[f"depth_signed_{k}"] = abs_e, e
        if name != "RGB only":
            row["sphere_chamfer"] = per_object_chamfer(trainer, objs)["sphere"]
        if name == "full":
            row.update({f"roughness_{k}": v["roughness"] for k, v in per_object_materials(trainer, objs).items()
                        if "roughness" in v})
        if name in SAME_SCENE:
            row["same_scene_ratio"] = same_scene_ms(trainer, train, cfg, a.adapter, **SAME_SCENE[name])[2]
            _, per_stage = resumed_steps(trainer, train, cfg, a.adapter, profile=True)
            print(f"per stage, 20 profiled steps from the trained {name} scene:\n{stage_table(per_stage)}")
        rows[name] = row
        print(f"{name:9s}: " + ", ".join(f"{k} {v:.4g}" for k, v in row.items()), flush=True)

    geo, rgb, full = rows["w/o BRDF"], rows["RGB only"], rows["full"]
    checks = [
        # Issue 3 is the engine alone (RGB only); with issue 4's terms (w/o BRDF) for comparison.
        ("issue 3: PSNR train ≥ 30 dB (RGB only)", rgb["psnr_train"], rgb["psnr_train"] >= 30),
        ("issue 3: PSNR test ≥ 26 dB (RGB only)", rgb["psnr_test"], rgb["psnr_test"] >= 26),
        ("issue 3: PSNR train ≥ 30 dB (w/o BRDF)", geo["psnr_train"], geo["psnr_train"] >= 30),
        ("issue 3: PSNR test ≥ 26 dB (w/o BRDF)", geo["psnr_test"], geo["psnr_test"] >= 26),
        ("issue 4: depth error on/off ≤ 0.5", geo["depth_error"] / rgb["depth_error"],
         geo["depth_error"] <= 0.5 * rgb["depth_error"]),
        ("issue 4: iteration time on/off ≤ 2.2 (runs)", geo["ms_per_it"] / rgb["ms_per_it"],
         geo["ms_per_it"] <= 2.2 * rgb["ms_per_it"]),
        ("issue 4: iteration time on/off ≤ 2.2 (same scene)", geo["same_scene_ratio"], geo["same_scene_ratio"] <= 2.2),
        ("issue 5: sphere roughness < 0.3", full["roughness_sphere"], full["roughness_sphere"] < 0.3),
        ("issue 5: cube roughness > 0.5", full["roughness_cube"], full["roughness_cube"] > 0.5),
        ("issue 5: sphere Chamfer full / w/o BRDF < 1", full["sphere_chamfer"] / geo["sphere_chamfer"],
         full["sphere_chamfer"] < geo["sphere_chamfer"]),
        ("issue 5: iteration time full / w/o BRDF ≤ 1.6 (runs)", full["ms_per_it"] / geo["ms_per_it"],
         full["ms_per_it"] <= 1.6 * geo["ms_per_it"]),
        ("issue 5: iteration time full / w/o BRDF ≤ 1.6 (same scene)", full["same_scene_ratio"],
         full["same_scene_ratio"] <= 1.6),
    ]
    for what, value, ok in checks:
        print(f"  {'✓' if ok else '✗'} {what}: {value:.3f}")


if __name__ == "__main__":
    main()
