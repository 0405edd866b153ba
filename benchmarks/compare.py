"""Speed of two builds of gs2m side by side (issue 20's yardstick): a profiled training step of
each variant, old and new alternating round by round so that machine noise falls on both.

    python benchmarks/compare.py OLD [--new NEW] [--rounds 2] [--steps 20] [--downscale 1]
                                 [--init-points 30000] [--scene DIR] [--adapter cpu]

OLD and NEW are each a wheel file or a git commit (built into a wheel with maturin, in a worktree
of its own under --work); NEW defaults to the working tree. Each wheel is installed into a folder
of its own and run by this interpreter with that folder first on PYTHONPATH. A run trains each
variant (RGB only, w/o BRDF, full, every step in its last stage) from the same seed for --steps
steps and reports the median per-stage milliseconds of the second half. Prints, per round, the
per-stage table of both builds and new / old, and whether the two builds' losses were the same
bits at every step. `--portable` runs the new build on the core-WGSL path (GS2M_PORTABLE=1), where
its losses must equal those of an old build without optional features. Not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
VARIANTS = {"RGB only": {"geometry": False, "materials": False}, "w/o BRDF": {"materials": False}, "full": {}}


def build(spec: str, work: Path) -> Path:
    """The wheel of ``spec``: a wheel file as it is, else a commit ("worktree": the checkout)."""
    if spec.endswith(".whl"):
        return Path(spec).resolve()
    out = work / f"wheel-{spec}"
    if spec != "worktree" and out.exists() and any(out.glob("*.whl")):
        return next(out.glob("*.whl"))  # a commit's wheel does not change; the working tree's may
    shutil.rmtree(out, ignore_errors=True)
    src = REPO
    if spec != "worktree":
        src = work / f"tree-{spec}"
        if not src.exists():
            subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(src), spec], check=True)
    # A target folder per build: with one shared, cargo took the other tree's gs2m-core as fresh
    # (its fingerprint does not see the checkout move) and both wheels held the same code.
    env = dict(os.environ, CARGO_TARGET_DIR=str(work / f"target-{spec}"))
    subprocess.run([sys.executable, "-m", "maturin", "build", "--release", "--quiet", "--out", str(out),
                    "--manifest-path", str(src / "crates/gs2m-py/Cargo.toml")], check=True, cwd=src, env=env)
    return next(out.glob("*.whl"))


def install(wheel: Path, work: Path, side: str) -> Path:
    """A folder holding ``wheel`` alone (its dependencies come from this interpreter)."""
    target = work / f"site-{side}"
    shutil.rmtree(target, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True)
    return target


def measure(args: argparse.Namespace) -> dict:
    """In the child process: per variant, the median per-stage ms of the second half of the steps."""
    import numpy as np

    import gs2m
    from timing import stages

    data = gs2m.load_dataset(args.scene, split="train", downscale=args.downscale)
    out = {}
    for name, changes in VARIANTS.items():
        cfg = gs2m.TrainConfig(iterations=args.steps, init_points=args.init_points, geometry_from_iter=0,
                               plane_from_iter=0, material_from_iter=0, densify_until=0, trim_every=0,
                               opacity_reset_every=0, **changes)
        trainer = gs2m.Trainer(data, cfg, adapter=args.adapter, profile=True)
        rows, losses = [], []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            losses.append(trainer.step()["loss"].hex())
            rows.append(stages(trainer.last_profile(), 1e3 * (time.perf_counter() - t0)))
        late = rows[len(rows) // 2:]
        out[name] = {k: float(np.median([r[k] for r in late])) for k in late[0]}
        out[name]["loss bits"] = losses
    return out


def table(old: dict, new: dict) -> str:
    lines = []
    for variant in VARIANTS:
        lines.append(f"{variant}:")
        lines.append(f"  {'stage':22s} {'old ms':>9s} {'new ms':>9s} {'new/old':>8s}")
        o, n = dict(old[variant]), dict(new[variant])
        same = o.pop("loss bits") == n.pop("loss bits")
        for stage in o:
            ratio = n.get(stage, float("nan")) / o[stage] if o[stage] > 0 else float("nan")
            lines.append(f"  {stage:22s} {o[stage]:9.1f} {n.get(stage, float('nan')):9.1f} {ratio:8.2f}")
        total_o, total_n = sum(o.values()), sum(n.values())
        lines.append(f"  {'step':22s} {total_o:9.1f} {total_n:9.1f} {total_n / total_o:8.2f}")
        lines.append(f"  losses bit-identical at every step: {'yes' if same else 'no'}")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("old", help="a wheel file or a git commit")
    p.add_argument("--new", default="worktree", help="a wheel file or a git commit (default: the working tree)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--downscale", type=int, default=1)
    p.add_argument("--init-points", type=int, default=30_000)
    p.add_argument("--scene", type=Path, default=REPO.parent / "shared" / "scenes" / "shiny_courtyard_256")
    p.add_argument("--adapter", default=None)
    p.add_argument("--portable", action="store_true", help="the new build without optional features")
    p.add_argument("--work", type=Path, default=Path("/tmp/gs2m-compare"))
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        print(json.dumps(measure(a)))
        return
    a.work.mkdir(parents=True, exist_ok=True)
    sites = {side: install(build(spec, a.work), a.work, side) for side, spec in (("old", a.old), ("new", a.new))}
    child = [sys.executable, str(HERE / "compare.py"), a.old, "--child", "--steps", str(a.steps), "--downscale",
             str(a.downscale), "--init-points", str(a.init_points), "--scene", str(a.scene)]
    if a.adapter:
        child += ["--adapter", a.adapter]
    for r in range(a.rounds):
        results = {}
        for side in ("old", "new") if r % 2 == 0 else ("new", "old"):
            env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(sites[side]), str(HERE)]))
            if a.portable and side == "new":
                env["GS2M_PORTABLE"] = "1"
            done = subprocess.run(child, env=env, capture_output=True, text=True, check=True, cwd=HERE)
            results[side] = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"round {r + 1} of {a.rounds} ({a.old} → {a.new}, {a.steps} steps, downscale {a.downscale}):")
        print(table(results["old"], results["new"]), flush=True)


if __name__ == "__main__":
    main()
