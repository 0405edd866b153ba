"""What the training benchmarks share: their common arguments, a run with the wall time of every
iteration, and the per-stage split of a profiled step."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import gs2m
from gs2m.workdir import fingerprint, write_atomic

def commit() -> str:
    """The checkout's short commit hash, or "unknown" (a copy without git or .git)."""
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"


def scene_parser(doc: str | None) -> argparse.ArgumentParser:
    """--scene, --iterations, --downscale, --ncc-scale, --init-points and --adapter."""
    p = argparse.ArgumentParser(description=doc)
    here = Path(__file__).resolve().parent
    p.add_argument("--scene", type=Path, default=here.parent.parent / "shared" / "scenes" / "shiny_courtyard_256")
    p.add_argument("--iterations", type=int, default=7000)
    p.add_argument("--downscale", type=int, default=1)
    p.add_argument("--ncc-scale", type=int, default=None, help="NCC gray images' scale (default: load_dataset's)")
    p.add_argument("--init-points", type=int, default=100_000)
    p.add_argument("--adapter", default=None)
    p.add_argument("--checkpoints", type=Path, default=None,
                   help="folder where each run checkpoints every 250 iterations and continues from (a run longer "
                        "than a session; re-run the same command)")
    return p


def config_overrides(base: gs2m.TrainConfig, pairs: list[str]) -> dict:
    """``FIELD=VALUE`` strings as TrainConfig field values of ``base``'s types; ValueError names a
    field TrainConfig does not have."""
    out = {}
    for kv in pairs:
        k, v = kv.split("=", 1)
        if not hasattr(base, k):
            raise ValueError(f"{kv}: TrainConfig has no field {k!r}")
        old = getattr(base, k)
        out[k] = (v.lower() in ("1", "true", "yes")) if isinstance(old, bool) else type(old)(float(v)) \
            if isinstance(old, (int, float)) else v
    return out


def checkpoint_for(args: argparse.Namespace, run: str, overrides: dict | None = None) -> Path | None:
    """Where ``--checkpoints`` keeps the run named ``run`` of these arguments (None without it);
    the name carries a digest of the arguments and of the run's config ``overrides``, so a changed
    command starts afresh. The adapter, ``--only``, ``--variant`` and ``--surface-opacity`` are left
    out: a run may continue on another device, in a run of more variants, or be re-evaluated."""
    if args.checkpoints is None:
        return None
    skip = ("checkpoints", "adapter", "only", "variant", "surface_opacity")
    digest = fingerprint({**{k: v for k, v in vars(args).items() if k not in skip}, "overrides": overrides or {}})
    args.checkpoints.mkdir(parents=True, exist_ok=True)
    return args.checkpoints / f"{re.sub(r'[^a-z0-9]+', '-', run.lower()).strip('-')}-{digest}.ckpt"


# Kernel name prefixes of each stage of a step (Trainer.last_profile labels), first match wins.
STAGES: dict[str, tuple[str, ...]] = {
    "project": ("project",),
    "sort+bin": ("bin_", "sort_pairs", "exclusive_scan"),
    "rasterize": ("rasterize",),
    "rasterize backward": ("rasterize_backward",),
    "losses": ("ssim_", "bce", "loss_reduce", "composite_target", "plane_", "geo_reduce", "dn_"),
    "multiview": ("mv_", "to_gray"),
    "materials/shading": ("shade", "env_", "ro_", "normal_tv", "brdf_", "sm_reduce", "activate_materials",
                          "split_material_grads"),
    "activate+gather": ("activate", "split_", "accumulate_stats"),
    "adam": ("adam_step",),
    "densify": ("refine",),
}
OTHER_GPU = "other GPU passes"
HOST = "host, copies, waits"


def stage_of(label: str) -> str:
    """The stage a pass label belongs to (the longest matching prefix decides)."""
    best = max(((len(p), s) for s, ps in STAGES.items() for p in ps if label.startswith(p)), default=(0, OTHER_GPU))
    return best[1]


def stages(profile: dict[str, float], wall_ms: float) -> dict[str, float]:
    """A step's milliseconds per stage; what the passes do not cover is the host's share."""
    out = dict.fromkeys([*STAGES, OTHER_GPU], 0.0)
    for label, ms in profile.items():
        out[stage_of(label)] += ms
    out[HOST] = wall_ms - sum(out.values())
    return out


def stage_table(per_step: list[dict[str, float]]) -> str:
    """Median and mean milliseconds per stage over steps, as printable lines."""
    lines = [f"  {'stage':22s} {'median ms':>10s} {'mean ms':>10s}"]
    for stage in per_step[0]:
        v = np.array([s[stage] for s in per_step])
        if v.any():
            lines.append(f"  {stage:22s} {np.median(v):10.1f} {v.mean():10.1f}")
    total = np.array([sum(s.values()) for s in per_step])
    lines.append(f"  {'step (wall)':22s} {np.median(total):10.1f} {total.mean():10.1f}")
    return "\n".join(lines)


def timed_training(data: gs2m.Dataset, cfg: gs2m.TrainConfig, adapter: str | None,
                   checkpoint: Path | None = None, every: int = 250) -> tuple[gs2m.Trainer, list[float]]:
    """Trains ``cfg.iterations`` iterations; returns the trainer and each iteration's seconds. With
    ``checkpoint``, saves the state and the times there every ``every`` iterations and at the end,
    and continues from them when they exist (resuming is bit-identical)."""
    times_path = None if checkpoint is None else checkpoint.with_suffix(".times.json")
    if checkpoint is not None and checkpoint.exists():
        trainer = gs2m.Trainer.resume(checkpoint, data, cfg, adapter=adapter)
        times = json.loads(times_path.read_text())[: trainer.iteration]
    else:
        trainer, times = gs2m.Trainer(data, cfg, adapter=adapter), []
    while trainer.iteration < cfg.iterations:
        t0 = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - t0)
        if checkpoint is not None and (trainer.iteration % every == 0 or trainer.iteration == cfg.iterations):
            # Times first: a crash between the two leaves times ahead of the checkpoint, which resuming trims.
            write_atomic(times_path, json.dumps(times))
            trainer.save_checkpoint(checkpoint)
    return trainer, times


def resumed_steps(trainer: gs2m.Trainer, data: gs2m.Dataset, cfg: gs2m.TrainConfig, adapter: str | None,
                  steps: int = 20, profile: bool = False) -> tuple[float, list[dict[str, float]]]:
    """``steps`` more iterations of ``cfg`` from ``trainer``'s state (a checkpoint; densification,
    trim and opacity reset off, so every variant times the same scene). Returns the median ms per
    step (the first two skipped: pipelines) and, when profiling, each step's per-stage split."""
    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "scene.ckpt"
        trainer.save_checkpoint(ckpt)
        more = dataclasses.replace(cfg, iterations=trainer.iteration + steps, densify_until=0, trim_every=0,
                                   opacity_reset_every=0)
        t = gs2m.Trainer.resume(ckpt, data, more, adapter=adapter, profile=profile)
        times, per_stage = [], []
        for _ in range(steps):
            t0 = time.perf_counter()
            t.step()
            times.append(time.perf_counter() - t0)
            if profile:
                per_stage.append(stages(t.last_profile(), 1e3 * times[-1]))
    return 1e3 * float(np.median(times[2:])), per_stage[2:]


def same_scene_ms(trainer: gs2m.Trainer, data: gs2m.Dataset, cfg: gs2m.TrainConfig, adapter: str | None,
                  rounds: int = 3, **change) -> tuple[float, float, float]:
    """Median ms of a step of ``cfg`` and of ``cfg`` with ``change`` (``geometry=False``, say), both
    resumed from ``trainer``'s scene (the runs' own timings also differ by their Gaussian counts),
    and the median of their ratio. The two alternate for ``rounds`` rounds and each ratio pairs
    neighbours in time: a shared machine's speed drifts by more than the difference measured."""
    other = dataclasses.replace(cfg, **change)
    a, b = [], []
    for _ in range(rounds):
        a.append(resumed_steps(trainer, data, cfg, adapter)[0])
        b.append(resumed_steps(trainer, data, other, adapter)[0])
    return float(np.median(a)), float(np.median(b)), float(np.median(np.array(a) / np.array(b)))
