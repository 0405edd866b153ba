"""Training a Gaussian scene from posed images: ``TrainConfig`` and ``Trainer``.

Everything runs on the GPU except scheduling and densification (a read-back every
``densify_every`` iterations). Defaults are GS-2M's (3DGS learning rates, Adam ε = 1e-15,
L1 + 0.2·D-SSIM, AbsGS densification, multi-view trim).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional, Union

import numpy as np

from . import _core
from .cameras import Camera, core_camera
from .datasets import Dataset

__all__ = ["TrainConfig", "Trainer"]

_DEFAULTS = _core.train_config_defaults()


@dataclass
class TrainConfig:
    """Hyper-parameters and schedule of a training run (iterations are 1-based).

    Every schedule iteration is a field, so short runs can scale the schedule. The fields, their
    defaults and their documentation are the core's (``crates/gs2m-core/src/train/config.rs``);
    the defaults follow GS-2M's public code (``shared/reference/gs2m-method.md`` §1–2).
    """

    iterations: int = _DEFAULTS["iterations"]
    seed: int = _DEFAULTS["seed"]
    max_gaussians: int = _DEFAULTS["max_gaussians"]
    init_points: int = _DEFAULTS["init_points"]
    lr_means: float = _DEFAULTS["lr_means"]
    lr_means_final: float = _DEFAULTS["lr_means_final"]
    lr_means_steps: int = _DEFAULTS["lr_means_steps"]
    lr_sh_dc: float = _DEFAULTS["lr_sh_dc"]
    lr_sh_rest: float = _DEFAULTS["lr_sh_rest"]
    lr_opacity: float = _DEFAULTS["lr_opacity"]
    lr_scales: float = _DEFAULTS["lr_scales"]
    lr_quats: float = _DEFAULTS["lr_quats"]
    adam_eps: float = _DEFAULTS["adam_eps"]
    lambda_dssim: float = _DEFAULTS["lambda_dssim"]
    lambda_alpha: float = _DEFAULTS["lambda_alpha"]
    sh_degree: int = _DEFAULTS["sh_degree"]
    sh_up_every: int = _DEFAULTS["sh_up_every"]
    densify_from: int = _DEFAULTS["densify_from"]
    densify_until: int = _DEFAULTS["densify_until"]
    densify_every: int = _DEFAULTS["densify_every"]
    densify_grad: float = _DEFAULTS["densify_grad"]
    densify_grad_abs: float = _DEFAULTS["densify_grad_abs"]
    percent_dense: float = _DEFAULTS["percent_dense"]
    prune_opacity: float = _DEFAULTS["prune_opacity"]
    prune_big_from: int = _DEFAULTS["prune_big_from"]
    prune_radius: float = _DEFAULTS["prune_radius"]
    prune_scale: float = _DEFAULTS["prune_scale"]
    opacity_reset_every: int = _DEFAULTS["opacity_reset_every"]
    opacity_reset_value: float = _DEFAULTS["opacity_reset_value"]
    # 3DGS-DR's opacity raise (0 = off, GS-2M): an opaque first surface hides what lies behind it.
    opacity_raise_every: int = _DEFAULTS["opacity_raise_every"]
    opacity_raise_from: int = _DEFAULTS["opacity_raise_from"]
    opacity_raise_value: float = _DEFAULTS["opacity_raise_value"]
    propagate_scale: float = _DEFAULTS["propagate_scale"]  # 3DGS-DR's normal propagation (1 = off)
    propagate_max_roughness: float = _DEFAULTS["propagate_max_roughness"]
    opacity_raise_max_roughness: float = _DEFAULTS["opacity_raise_max_roughness"]
    opacity_raise_hold: int = _DEFAULTS["opacity_raise_hold"]
    opacity_raise_densify_every: int = _DEFAULTS["opacity_raise_densify_every"]
    trim_every: int = _DEFAULTS["trim_every"]
    trim_min_views: int = _DEFAULTS["trim_min_views"]
    background: str = _DEFAULTS["background"]  # "black", "white" or "random" (new every iteration)
    # GS-2M / PGSR geometry after the bootstrap: L_plane, depth–normal consistency and the
    # multi-view geometric + NCC terms (occlusion-filtered, with normal consistency).
    geometry: bool = _DEFAULTS["geometry"]
    geometry_from_iter: int = _DEFAULTS["geometry_from_iter"]
    plane_from_iter: int = _DEFAULTS["plane_from_iter"]  # the reference: 0 (locks isotropic normals)
    lambda_plane: float = _DEFAULTS["lambda_plane"]
    lambda_dn: float = _DEFAULTS["lambda_dn"]  # 0.015 for DTU-like data
    lambda_mv: float = _DEFAULTS["lambda_mv"]  # a factor on the next two
    mv_geo_weight: float = _DEFAULTS["mv_geo_weight"]
    mv_ncc_weight: float = _DEFAULTS["mv_ncc_weight"]
    # GS-2M materials: per-Gaussian albedo and roughness shaded by a deferred Cook–Torrance pass
    # under a learnable environment cubemap; L_pbr replaces L_rgb after ``material_from_iter``,
    # with L_ro (multi-view roughness supervision), L_tv and L_sm. False: the "w/o BRDF" variant.
    materials: bool = _DEFAULTS["materials"]
    material_from_iter: int = _DEFAULTS["material_from_iter"]
    lambda_ref: float = _DEFAULTS["lambda_ref"]  # 0.9–1.1 mirror-like, 0.6–0.9 semi-glossy; ≥ 1: diffuse
    lambda_ro: float = _DEFAULTS["lambda_ro"]
    pbr_normal_grad: bool = _DEFAULTS["pbr_normal_grad"]  # L_pbr reaches the normals (the method: no)
    pbr_roughness_grad: bool = _DEFAULTS["pbr_roughness_grad"]  # the method: only L_ro and L_sm do
    lambda_normal_tv: float = _DEFAULTS["lambda_normal_tv"]
    lambda_smooth: float = _DEFAULTS["lambda_smooth"]
    lambda_albedo_tv: float = _DEFAULTS["lambda_albedo_tv"]
    # A learned per-Gaussian metallic (the paper's future work) instead of GS-2M's 1 − roughness,
    # taught by L_pbr and smoothed by its own TV²; needs ``materials``.
    learn_metallic: bool = _DEFAULTS["learn_metallic"]
    lambda_metallic_tv: float = _DEFAULTS["lambda_metallic_tv"]
    lr_albedo: float = _DEFAULTS["lr_albedo"]
    lr_roughness: float = _DEFAULTS["lr_roughness"]
    lr_metallic: float = _DEFAULTS["lr_metallic"]
    lr_envmap: float = _DEFAULTS["lr_envmap"]
    envmap_resolution: int = _DEFAULTS["envmap_resolution"]  # face size 16·2^k; the paper: 512 (GPU)

    def scaled(self, iterations: int) -> "TrainConfig":
        """The same schedule compressed (or stretched) to ``iterations`` iterations.

        Intervals keep a floor (densify and trim every ≥ 10 iterations, SH steps ≥ 1) so that a
        short run is not dominated by read-backs.
        """
        f = iterations / self.iterations
        floors = {"lr_means_steps": 1, "sh_up_every": 1, "densify_from": 1, "densify_until": 1, "geometry_from_iter": 1,
                  "plane_from_iter": 0, "material_from_iter": 1,
                  "densify_every": 10, "prune_big_from": 1, "opacity_reset_every": 10, "trim_every": 10,
                  "opacity_raise_every": 10, "opacity_raise_from": 1, "opacity_raise_hold": 1,
                  "opacity_raise_densify_every": 10}
        changes = {k: max(low, round(getattr(self, k) * f)) if getattr(self, k) else 0 for k, low in floors.items()}
        return dataclasses.replace(self, iterations=iterations, **changes)


def _views(dataset: Dataset) -> list:
    views = []
    masks = dataset.masks or [None] * len(dataset.cameras)
    grays = dataset.ncc_images or [None] * len(dataset.cameras)
    for cam, image, mask, gray in zip(dataset.cameras, dataset.images, masks, grays):
        views.append({
            "camera": core_camera(cam.K, cam.viewmat, cam.width, cam.height),
            "name": cam.name,
            "image": np.ascontiguousarray(image, np.float32),
            "mask": None if mask is None else np.ascontiguousarray(mask, np.float32),
            "gray": None if gray is None else np.ascontiguousarray(gray, np.float32),
        })
    return views


def _points(dataset: Dataset):
    if dataset.points is None or dataset.point_colors is None or len(dataset.points) == 0:
        return None, None
    return (np.ascontiguousarray(dataset.points, np.float32), np.ascontiguousarray(dataset.point_colors, np.float32))


class Trainer:
    """Optimises 3D Gaussians so their renders match a dataset's images.

    Args:
        dataset: posed images (``gs2m.load_dataset``); masks, when present, add the alpha loss
            and composite the target over the background.
        config: a :class:`TrainConfig` (default: GS-2M's defaults).
        adapter: "auto", "cpu" or part of an adapter name (default ``GS2M_ADAPTER`` or auto).
        profile: time every GPU pass of a step (see :meth:`last_profile`). The run then opens a
            device of its own with timestamp queries (the adapter must offer them), which costs a
            little per pass; off, nothing is timed.

    Raises:
        InputError: inconsistent images, masks or cameras (the message names the view).
        AdapterError: no GPU adapter.

    Example:
        >>> trainer = gs2m.Trainer(gs2m.load_dataset("scene/"), gs2m.TrainConfig(iterations=7000))  # doctest: +SKIP
        >>> trainer.train()  # doctest: +SKIP
        >>> trainer.export_splats("splats.ply")  # doctest: +SKIP
    """

    def __init__(self, dataset: Dataset, config: Optional[TrainConfig] = None, adapter: Optional[str] = None,
                 profile: bool = False, *, _checkpoint: Optional[Path] = None) -> None:
        self.dataset = dataset
        self.config = config or TrainConfig()
        points, colors = _points(dataset)
        self._core = _core.Trainer(_views(dataset), points, colors, dataclasses.asdict(self.config), adapter,
                                   None if _checkpoint is None else Path(_checkpoint), dataset.ncc_scale, profile)

    @classmethod
    def resume(cls, path: Union[str, Path], dataset: Dataset, config: Optional[TrainConfig] = None,
               adapter: Optional[str] = None, profile: bool = False) -> "Trainer":
        """Continue a run from a checkpoint; bit-identical to the uninterrupted run on the same device
        (``profile`` as for a new run)."""
        return cls(dataset, config, adapter, profile, _checkpoint=Path(path))

    @property
    def iteration(self) -> int:
        """Iterations completed."""
        return self._core.iteration

    @property
    def num_gaussians(self) -> int:
        """Gaussians in the scene now."""
        return self._core.num_gaussians

    @property
    def shaded(self) -> bool:
        """Whether the material stage has run: from then on the PBR image (``render(...)["pbr"]``)
        is what the training fits, and the SH colour no longer trains."""
        return bool(self.config.materials and self.iteration > self.config.material_from_iter)

    def step(self) -> dict:
        """Run one iteration.

        Returns:
            dict with **iteration**, **loss** (total, weighted), the unweighted terms **l1**,
            **ssim**, **alpha_bce** (0 without masks), **plane**, **depth_normal** (0 before the
            geometry stage), the weighted **multiview** term, the unweighted **roughness** (L_ro)
            and the weighted **smoothness** (L_tv + L_sm; both 0 outside the material stage), and
            **num_gaussians** (after this iteration's densification). In the material stage
            **l1** and **ssim** are those of the PBR image.
        """
        return self._core.step()

    def last_profile(self) -> dict[str, float]:
        """Where the last :meth:`step` spent its time, in milliseconds, for a run made with
        ``profile=True`` (empty otherwise).

        Returns:
            dict from kernel name (``"project"``, ``"sort_pairs"``, ``"rasterize"``,
            ``"rasterize_backward"``, ``"ssim_map"``, ``"adam_step"``, …) to the GPU time of that
            step's passes of the kernel, summed, in recording order; and **refine**, the wall time
            of the step's densification / opacity reset / trim (host and GPU), when one ran.
            Host work, copies, clears and waits are not in it: their share is the step's wall
            time minus the sum.
        """
        return self._core.last_profile()

    def train(self, callback: Optional[Callable[[dict], None]] = None, *, progress: bool = True,
              checkpoint: Optional[Union[str, Path]] = None, checkpoint_every: int = 0) -> dict:
        """Run to ``config.iterations`` with a progress bar (rate, ETA, loss, #Gaussians).

        Args:
            callback: called with each step's dict.
            progress: show a tqdm bar.
            checkpoint: where to write checkpoints (atomically), every ``checkpoint_every``
                iterations (0: only at the end) — nothing is written when None.

        Returns:
            The last step's dict.
        """
        from tqdm import tqdm

        last: dict = {}
        bar = tqdm(total=self.config.iterations, initial=self.iteration, disable=not progress, unit="it", dynamic_ncols=True)
        try:
            while self.iteration < self.config.iterations:
                last = self.step()
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.4f}", gaussians=last["num_gaussians"], refresh=False)
                if callback is not None:
                    callback(last)
                if checkpoint is not None and checkpoint_every and self.iteration % checkpoint_every == 0:
                    self.save_checkpoint(checkpoint)
        finally:
            bar.close()
        if checkpoint is not None:
            self.save_checkpoint(checkpoint)
        return last

    def render(self, camera: Camera, background: Optional[tuple] = None, first_surface: Optional[float] = None) -> dict:
        """Render the current scene from ``camera``: the same dict as :func:`gs2m.render`.

        With ``config.materials`` it also holds the material maps: **albedo** ``[H, W, 3]``,
        **roughness** and **metallic** ``[H, W]``, and the **diffuse**, **specular** and shaded
        **pbr** images ``[H, W, 3]`` under the learned environment.

        ``first_surface`` (0 < q < 1) makes **depth** each pixel's first surface: the plane depth
        of the Gaussian whose blend takes the accumulated opacity to q, instead of the unbiased
        depth of the whole blend (what training fits), which stays where the pixel never reaches
        q or that plane is edge-on; the mesh extraction fuses it (:data:`gs2m.mesh.SURFACE_OPACITY`).
        """
        cam = core_camera(camera.K, camera.viewmat, camera.width, camera.height)
        return self._core.render(cam, background, first_surface)

    def environment(self, width: int = 512) -> Optional[np.ndarray]:
        """The learned environment light as an equirectangular ``[width/2, width, 3]`` float32
        image of linear radiance (+Y up in the top row), or None without materials."""
        return self._core.environment(int(width))

    def save_checkpoint(self, path: Union[str, Path]) -> None:
        """Write parameters, Adam moments, statistics, iteration and RNG state atomically."""
        self._core.save_checkpoint(Path(path))

    def export_splats(self, path: Union[str, Path]) -> None:
        """Write the scene in the INRIA 3DGS ``.ply`` layout (SuperSplat and other viewers open it)."""
        self._core.export_splats(Path(path))

    def gaussians(self) -> dict[str, np.ndarray]:
        """The Gaussians' raw (pre-activation) parameters now, read back from the GPU: what
        :meth:`export_splats` writes, without the SH rest and the materials. Reading changes
        nothing in the run (``gs2m reconstruct --viewer`` reads them while training).

        Returns:
            dict of float32 arrays: **means** ``(N, 3)``, **quats** ``(N, 4)`` (w, x, y, z, not
            normalised), **log_scales** ``(N, 3)``, **logits** ``(N,)`` (opacity = sigmoid) and
            **sh_dc** ``(N, 3)`` (colour = 0.5 + C0 · DC).
        """
        return self._core.gaussians()
