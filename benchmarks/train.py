"""Training benchmark on a development scene: PSNR on the train and test views, #Gaussians,
iteration time (median and percentiles, and the median per stage of a step from the GPU pass
timings), host peak memory, and the wall time of the run.

    python benchmarks/train.py [--scene ../shared/scenes/shiny_courtyard_256] [--iterations 7000]
                               [--downscale 1] [--ncc-scale S] [--init-points 100000] [--adapter cpu]

The schedule is GS-2M's compressed to --iterations (TrainConfig.scaled). Not a test.
"""

from __future__ import annotations

import time

import numpy as np

import gs2m
from gs2m.memory import peak_rss_mib
import gs2m.metrics
from timing import commit, scene_parser, stage_table, stages


def psnr(trainer: gs2m.Trainer, data) -> float:
    """Mean PSNR over ``data``'s views of what the run fits: the PBR image once the material stage
    has run (the SH colour no longer trains then), else the colour."""
    key = "pbr" if trainer.shaded else "color"
    values = []
    for cam, image, mask in zip(data.cameras, data.images, data.masks or [None] * len(data.cameras)):
        target = image if mask is None else image * mask[..., None]
        out = np.clip(trainer.render(cam)[key], 0, 1)
        values.append(gs2m.metrics.psnr(out, target))
    return float(np.mean(values))


def main() -> None:
    args = scene_parser(__doc__).parse_args()

    train = gs2m.load_dataset(args.scene, split="train", downscale=args.downscale, ncc_scale=args.ncc_scale)
    test = gs2m.load_dataset(args.scene, split="test", downscale=args.downscale)
    info = gs2m.adapter_info(args.adapter)
    print(f"gs2m training benchmark — {args.scene.name}, {len(train.cameras)} train / {len(test.cameras)} test views, "
          f"{train.cameras[0].width}x{train.cameras[0].height}, adapter {info['name']} ({info['backend']}), commit {commit()}")
    cfg = gs2m.TrainConfig(init_points=args.init_points, materials=False).scaled(args.iterations)  # PSNR of the SH colour (issue 3)
    # Timestamp queries cost a little per pass; the ms/it below include them.
    trainer = gs2m.Trainer(train, cfg, adapter=args.adapter, profile=True)
    times, per_stage = [], []
    start = time.perf_counter()
    while trainer.iteration < cfg.iterations:
        t0 = time.perf_counter()
        last = trainer.step()
        times.append(time.perf_counter() - t0)
        per_stage.append(stages(trainer.last_profile(), 1e3 * times[-1]))
        if trainer.iteration % max(1, cfg.iterations // 10) == 0:
            print(f"  it {trainer.iteration:6d}  loss {last['loss']:.4f}  gaussians {last['num_gaussians']:8d}  "
                  f"{1e3 * np.median(times[-50:]):7.1f} ms/it")
    wall = time.perf_counter() - start
    ms = 1e3 * np.array(times)
    peak = peak_rss_mib()
    print(f"iterations {cfg.iterations}, wall {wall:.1f} s; ms/it median {np.median(ms):.1f}, p10 {np.percentile(ms, 10):.1f}, "
          f"p90 {np.percentile(ms, 90):.1f} (densification iterations included)")
    print("iteration time (median, per stage; GPU pass time, the host's share is the rest)")
    print(stage_table(per_stage))
    print(f"Gaussians {trainer.num_gaussians}; host peak RSS {peak:.0f} MiB; GPU parameters+moments "
          f"≈ {trainer.num_gaussians * 59 * 4 * 4 / 2**20:.1f} MiB")
    print(f"PSNR train {psnr(trainer, train):.2f} dB, test {psnr(trainer, test):.2f} dB "
          f"(targets after 7000 iterations at 256²: train ≥ 30, test ≥ 26)")


if __name__ == "__main__":
    main()
