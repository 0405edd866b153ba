"""The GPU adapters gs2m can use."""

from __future__ import annotations

from typing import Optional

from . import _core

__all__ = ["adapter_info", "list_adapters"]


def adapter_info(adapter: Optional[str] = None) -> dict:
    """Describe the adapter gs2m computes on, opening it if it is not open yet.

    Args:
        adapter: "auto" (a real GPU if present, else the CPU adapter), "cpu" (Mesa lavapipe or
            another software adapter), "gpu:N" (the N-th hardware GPU, counted from 0 in PCI bus
            order, as ``nvidia-smi`` does) or part of an adapter's name. Default: the
            ``GS2M_ADAPTER`` environment variable, else "auto".

    Returns:
        dict with **name**, **backend** ("Vulkan", "Metal", "Dx12"), **device_type** ("DiscreteGpu",
        "IntegratedGpu", "Cpu", ...), **driver**, **features_available** and **features_enabled**
        (optional wgpu features: subgroup, shader-float32-atomic, timestamp-query, shader-f16;
        gs2m enables ``subgroup`` where the adapter has subgroups of 8 or more, for the rasterizer
        backward, and none with ``GS2M_PORTABLE=1``, the core-WGSL path) and **limits** (dict of
        the device's key limits).

    Raises:
        AdapterError: no adapter found or none matches; the message lists what was tried.
    """
    return _core.adapter_info(adapter)


def list_adapters() -> list:
    """Every adapter found on the native backends (Vulkan, Metal, DX12), as :func:`adapter_info` dicts."""
    return _core.list_adapters()
