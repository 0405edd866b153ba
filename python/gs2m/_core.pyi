"""Type stubs of the native module ``gs2m._core`` (thin wrappers; see the public modules for docs)."""

from pathlib import Path
from typing import Callable, Optional, final

import numpy as np

__version__: str

def adapter_info(adapter: Optional[str] = None) -> dict:
    """Report of the adapter ``adapter`` resolves to (see ``gs2m.adapter_info``)."""

def list_adapters() -> list[dict]:
    """Reports of every adapter on the native backends."""

def read_image(path: Path) -> np.ndarray:
    """Decode a PNG/JPEG file to a (H, W, C) uint8 array."""

def render(scene: dict, view: dict, adapter: Optional[str] = None) -> dict:
    """Render the G-buffer of ``scene`` (means, quats, scales, opacities, colors, sh_degree,
    features: contiguous float32 arrays) from ``view`` (K, viewmat, width, height, background,
    near, far); see ``gs2m.render``."""

def render_backward(scene: dict, view: dict, grad_outputs: dict, adapter: Optional[str] = None) -> dict:
    """Gradients of Σ grad_outputs ⊙ outputs (see ``gs2m.render_backward``)."""

def train_config_defaults() -> dict[str, int | float | bool | str]:
    """TrainConfig's fields and defaults in declaration order (the core's)."""

@final
class Trainer:
    """A training run (see ``gs2m.Trainer``)."""

    def __new__(
        cls,
        views: list[dict],
        points: Optional[np.ndarray],
        point_colors: Optional[np.ndarray],
        config: dict,
        adapter: Optional[str] = None,
        checkpoint: Optional[Path] = None,
        ncc_scale: int = 1,
        profile: bool = False,
    ) -> "Trainer": ...
    def step(self) -> dict:
        """One iteration; a dict of loss terms."""
    def last_profile(self) -> dict[str, float]:
        """The last step's milliseconds per pass label; empty unless the run profiles."""
    def render(self, camera: dict, background: Optional[tuple[float, float, float]] = None,
               first_surface: Optional[float] = None) -> dict:
        """Render the current scene from ``camera`` (``gs2m.cameras.core_camera``); ``first_surface``:
        the depth of each pixel's first surface at that accumulated opacity."""
    def environment(self, width: int = 512) -> Optional[np.ndarray]:
        """The learned environment as an equirectangular image, or None without materials."""
    def save_checkpoint(self, path: Path) -> None:
        """Write a checkpoint atomically."""
    def export_splats(self, path: Path) -> None:
        """Write the INRIA splat PLY."""
    def gaussians(self) -> dict[str, np.ndarray]:
        """The raw means, quats, log_scales, logits and sh_dc, read back."""
    @property
    def iteration(self) -> int:
        """Iterations completed."""
    @property
    def num_gaussians(self) -> int:
        """Gaussians in the scene."""
    @property
    def extent(self) -> float:
        """Scene extent."""

def fuse_depth(
    views: list[dict],
    options: dict,
    out: Optional[str] = None,
    adapter: Optional[str] = None,
    log: Optional[Callable[[str], object]] = None,
) -> dict:
    """Fuse depth views (camera, depth, color, mask) into a TSDF and extract the cleaned mesh
    with ``options`` (voxel_size, truncation, depth_max, bounds, free_space, keep_min_faces);
    see ``gs2m.extract_mesh``."""

def marching_cubes(sdf: np.ndarray, origin: tuple[float, float, float], voxel_size: float) -> dict:
    """Marching cubes of a dense float32 field sdf[x, y, z] sampled at origin + index * voxel_size."""
