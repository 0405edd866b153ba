"""Device memory of a training run, estimated before anything is allocated, the Gaussian cap, and
the process's peak host memory."""

from __future__ import annotations

import math
import os
import sys
from typing import Callable, Optional

from .datasets import Dataset
from .errors import GpuMemoryError
from .options import ReconstructOptions, preset_value

#: Bytes per Gaussian on the device: 59 raw parameters with gradient and two Adam moments, the
#: activated copies the renderer reads, densification statistics and projection / sorting scratch.
_BYTES_PER_GAUSSIAN = 59 * 4 * 4 + 52 * 4 + 16 + 256
#: The largest per-Gaussian buffer: the activated colours, 16 SH coefficients × 3 floats.
_LARGEST_PER_GAUSSIAN = 48 * 4
_BYTES_PER_PIXEL_SCRATCH = 24 * 4


def estimate_memory(dataset: Dataset, max_gaussians: int) -> dict:
    """Device memory a training run needs, before anything is allocated.

    Returns:
        dict with **total_bytes** (Gaussians at the cap + images + per-size scratch),
        **largest_buffer_bytes** (the biggest single buffer: the activated SH colours at the cap,
        or one view's image) and **images_bytes**.
    """
    pixels = [c.width * c.height for c in dataset.cameras]
    images = sum(pixels) * (4 * 4 + 4 * dataset.ncc_scale**2)  # image, mask, NCC gray
    scratch = max(pixels) * _BYTES_PER_PIXEL_SCRATCH
    return {
        "total_bytes": max_gaussians * _BYTES_PER_GAUSSIAN + images + scratch,
        "largest_buffer_bytes": max(max_gaussians * _LARGEST_PER_GAUSSIAN, max(pixels) * _BYTES_PER_PIXEL_SCRATCH),
        "images_bytes": images,
        "gaussian_bytes": _BYTES_PER_GAUSSIAN,
    }


def fit_memory(dataset: Dataset, opts: ReconstructOptions, adapter: dict, notice: Callable[[str], None]) -> int:
    """The Gaussian cap, checked against the adapter's buffer limits (GpuMemoryError if it cannot fit)."""
    limits = adapter.get("limits", {})
    per_buffer = min(int(limits.get("max_storage_buffer_binding_size", 1 << 62)), int(limits.get("max_buffer_size", 1 << 62)))
    mib = 1 << 20
    cap = preset_value(opts, "max_gaussians")
    fit = per_buffer // _LARGEST_PER_GAUSSIAN
    view = max(c.width * c.height for c in dataset.cameras) * _BYTES_PER_PIXEL_SCRATCH
    if view > per_buffer:
        c = dataset.cameras[0]
        raise GpuMemoryError(
            f"one {c.width}x{c.height} view needs a {view / mib:.0f} MiB buffer, over {adapter.get('name')}'s "
            f"{per_buffer / mib:.0f} MiB per-buffer limit; lower the working resolution with --resolution "
            f"{int(max(c.width, c.height) * math.sqrt(per_buffer / view) * 0.9)}"
        )
    if cap > fit:
        if opts.max_gaussians is not None:
            raise GpuMemoryError(
                f"--max-gaussians {cap:,} needs a {cap * _LARGEST_PER_GAUSSIAN / mib:.0f} MiB buffer, over "
                f"{adapter.get('name')}'s {per_buffer / mib:.0f} MiB per-buffer limit; use --max-gaussians {fit:,} or less"
            )
        notice(f"Gaussian cap lowered from {cap:,} to {fit:,}: the {adapter.get('name')} adapter holds at most "
               f"{per_buffer / mib:.0f} MiB per buffer (set --max-gaussians to choose)")
        cap = fit
    est = estimate_memory(dataset, cap)
    if adapter.get("device_type") == "Cpu":
        try:
            host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            host = 0
        if host and est["total_bytes"] > 0.8 * host:
            raise GpuMemoryError(
                f"the scene would need about {est['total_bytes'] / mib:,.0f} MiB with {cap:,} Gaussians, over 80 % of "
                f"this machine's {host / mib:,.0f} MiB (the CPU adapter uses host memory); lower --max-gaussians "
                "or --resolution"
            )
    return cap


def peak_rss_mib() -> Optional[float]:
    """The process's peak resident memory in MiB (None where the platform does not say).

    ``resource`` exists on POSIX only, so it is imported here, not when gs2m is (Windows).
    """
    try:
        import resource
    except ImportError:
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024  # bytes on macOS, KiB on Linux
