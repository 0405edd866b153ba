"""gs2m — photos of an object to an accurate triangle mesh with physically based materials.

GS-2M (3D Gaussian splatting optimised jointly for geometry and materials) on any GPU wgpu
reaches, or on the CPU through Mesa's lavapipe. Importing gs2m opens no device: the first call
that needs one does.
"""

from __future__ import annotations

from ._core import __version__
from .batch import Failure, ObjectResult, batch
from .cameras import Camera
from .datasets import Dataset, load_dataset
from .devices import adapter_info, list_adapters
from .errors import AdapterError, DeviceLostError, GpuError, GpuMemoryError, InputError, MissingDependencyError, SfmError
from .mesh import evaluate, extract_mesh
from .metrics import DtuProtocol, evaluate_views
from .reconstruct import Result, reconstruct
from .rendering import render, render_backward
from .training import TrainConfig, Trainer

__all__ = [
    "__version__",
    "adapter_info",
    "list_adapters",
    "render",
    "render_backward",
    "Camera",
    "Dataset",
    "load_dataset",
    "TrainConfig",
    "Trainer",
    "extract_mesh",
    "evaluate",
    "DtuProtocol",
    "evaluate_views",
    "reconstruct",
    "Result",
    "batch",
    "ObjectResult",
    "Failure",
    "InputError",
    "SfmError",
    "AdapterError",
    "GpuMemoryError",
    "DeviceLostError",
    "GpuError",
    "MissingDependencyError",
]
