"""The ``gs2m`` command line."""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from .errors import AdapterError

__all__ = ["main"]


def _devices(args: argparse.Namespace) -> int:
    from .devices import adapter_info, list_adapters

    adapters = list_adapters()
    if not adapters:
        print(
            "no GPU adapter found on Vulkan/Metal/DX12. For the CPU fallback install Mesa's lavapipe: "
            "apt-get install mesa-vulkan-drivers libvulkan1",
            file=sys.stderr,
        )
        return 1
    for a in adapters:
        print(f"{a['name']}  [{a['backend']}, {a['device_type']}]  driver: {a['driver'] or '-'}")
        if a["features_available"]:
            print(f"    optional features: {', '.join(a['features_available'])}")
    chosen = adapter_info(args.adapter)
    print(f"gs2m uses: {chosen['name']} ({chosen['backend']})")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .mesh import evaluate

    for what, path in (("mesh", args.mesh), ("--gt", args.gt)):
        if not Path(path).is_file():
            print(f"gs2m: error: {what} file {path} does not exist; check the path", file=sys.stderr)
            return 2
    r = evaluate(args.mesh, args.gt, threshold=args.threshold, samples=args.samples)
    print(f"{'metric':<14}{'value':>12}")
    for key in ("accuracy", "completeness", "chamfer", "precision", "recall", "f1", "threshold"):
        print(f"{key:<14}{r[key]:>12.6f}")
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``gs2m`` command; returns the exit code."""
    parser = argparse.ArgumentParser(prog="gs2m", description="Photos of an object to a mesh with materials (GS-2M).")
    sub = parser.add_subparsers(dest="command", required=True)
    devices = sub.add_parser("devices", help="list the GPU adapters gs2m can use")
    devices.add_argument("--adapter", default=None, help="auto, cpu or part of an adapter name (default: $GS2M_ADAPTER or auto)")
    devices.set_defaults(run=_devices)
    ev = sub.add_parser("evaluate", help="Chamfer distance and F1 of a mesh against a reference mesh")
    ev.add_argument("mesh", help="the evaluated mesh (PLY, OBJ, ...)")
    ev.add_argument("--gt", required=True, help="the reference mesh")
    ev.add_argument("--threshold", type=float, default=None, help="F1 distance (default: 0.5%% of the reference's bounding-box diagonal)")
    ev.add_argument("--samples", type=int, default=200_000, help="points sampled on each mesh (default 200000)")
    ev.set_defaults(run=_evaluate)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (AdapterError, ValueError, MemoryError, RuntimeError) as e:
        print(f"gs2m: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
