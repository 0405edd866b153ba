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


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``gs2m`` command; returns the exit code."""
    parser = argparse.ArgumentParser(prog="gs2m", description="Photos of an object to a mesh with materials (GS-2M).")
    sub = parser.add_subparsers(dest="command", required=True)
    devices = sub.add_parser("devices", help="list the GPU adapters gs2m can use")
    devices.add_argument("--adapter", default=None, help="auto, cpu or part of an adapter name (default: $GS2M_ADAPTER or auto)")
    devices.set_defaults(run=_devices)
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (AdapterError, ValueError, MemoryError, RuntimeError) as e:
        print(f"gs2m: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
