"""Image metrics (PSNR, SSIM as 3DGS computes them) and their use on a trained scene's renders."""

from __future__ import annotations

import math
from typing import Any, Optional, Sequence

import numpy as np

from ..errors import InputError

_SSIM_WINDOW = 11
_SSIM_SIGMA = 1.5
_SSIM_C1 = 0.01**2
_SSIM_C2 = 0.03**2


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Peak signal-to-noise ratio for images in [0, 1].

    Args:
        a: (H, W) or (H, W, C) image, any float/int dtype (values in [0, 1]).
        b: same shape as ``a``.
        mask: optional (H, W) weights in [0, 1]; the MSE is the mask-weighted
            mean over the pixels (all channels).

    Returns:
        ``-10 log10(MSE)`` in dB; ``inf`` when the images are identical
        (no cap).

    Raises:
        InputError: shapes differ, or the mask is the wrong shape or all zero.
    """
    x, y = _pair(a, b)
    err = (x - y) ** 2
    if err.ndim == 3:
        err = err.mean(axis=2)
    if mask is None:
        mse = float(err.mean())
    else:
        w = np.asarray(mask, dtype=np.float64)
        if w.shape != err.shape:
            raise InputError(f"mask shape {w.shape} does not match the image's {err.shape}")
        if not w.sum() > 0:
            raise InputError("mask is all zero; PSNR is undefined")
        mse = float((err * w).sum() / w.sum())
    return math.inf if mse == 0.0 else -10.0 * math.log10(mse)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Structural similarity as in 3DGS (Gaussian 11×11, σ = 1.5, zero padding).

    Args:
        a: (H, W) or (H, W, C) image with values in [0, 1]; channels are
            filtered separately.
        b: same shape as ``a``.

    Returns:
        The mean of the SSIM map over pixels and channels (1 for identical
        images).

    Raises:
        InputError: shapes differ.
    """
    from scipy.ndimage import correlate1d

    x, y = _pair(a, b)
    offsets = np.arange(_SSIM_WINDOW) - _SSIM_WINDOW // 2
    g = np.exp(-(offsets**2) / (2 * _SSIM_SIGMA**2))
    g /= g.sum()

    def blur(img: np.ndarray) -> np.ndarray:
        out = correlate1d(img, g, axis=0, mode="constant", cval=0.0)
        return correlate1d(out, g, axis=1, mode="constant", cval=0.0)

    mu_x, mu_y = blur(x), blur(y)
    var_x = blur(x * x) - mu_x**2
    var_y = blur(y * y) - mu_y**2
    cov = blur(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + _SSIM_C1) * (2 * cov + _SSIM_C2)
    den = (mu_x**2 + mu_y**2 + _SSIM_C1) * (var_x + var_y + _SSIM_C2)
    return float((num / den).mean())


def evaluate_views(trainer: Any, dataset: Any, *, background: Optional[Sequence[float]] = None) -> dict:
    """PSNR and SSIM of a trained scene's renders against a dataset's images.

    Each view is rendered from its camera (colours clipped to [0, 1]) and compared with its
    image. Where the dataset has masks the image is first composited over the background, as
    the training target is, so an object-only scene is scored on the object and its silhouette.
    The means are over views (3DGS's ``metrics.py``), not the PSNR of the pooled error.

    Args:
        trainer: a :class:`gs2m.Trainer` (anything with ``render(camera, background)`` returning
            a dict with ``"color"`` (H, W, 3) and, when ``background`` is None, a ``config``
            with a ``background`` field).
        dataset: a :class:`gs2m.Dataset` of the views to score, usually the held-out split:
            ``gs2m.load_dataset(path, split="test")`` at the training resolution.
        background: RGB in [0, 1] rendered behind the scene and composited behind masked
            images; None takes the training background (white for ``"white"``, black for
            ``"black"`` and ``"random"``).

    Returns:
        dict with **psnr** (dB) and **ssim**, the means over views; **num_views**; and
        **views**, one ``{"name", "psnr", "ssim"}`` per view in the dataset's order. A view
        rendered exactly has PSNR ``inf`` (and so then has the mean).

    Raises:
        InputError: the dataset has no views, or a render's size differs from its image.
    """
    if not dataset.cameras:
        raise InputError("evaluate_views: the dataset has no views")
    masks = dataset.masks if dataset.masks is not None else [None] * len(dataset.cameras)
    views = []
    for cam, image, mask in zip(dataset.cameras, dataset.images, masks):
        color, target = _render_and_target(trainer, cam, image, mask, background)
        views.append({"name": cam.name, "psnr": psnr(color, target), "ssim": ssim(color, target)})
    return {
        "psnr": float(np.mean([v["psnr"] for v in views])),
        "ssim": float(np.mean([v["ssim"] for v in views])),
        "num_views": len(views),
        "views": views,
    }


def view_psnr(trainer: Any, camera: Any, image: np.ndarray, mask: Optional[np.ndarray] = None,
              background: Optional[Sequence[float]] = None) -> float:
    """PSNR of one view's render against its image, composited as :func:`evaluate_views` does
    (the training bar's running PSNR, one training view at a time)."""
    return psnr(*_render_and_target(trainer, camera, image, mask, background))


def _render_and_target(trainer: Any, camera: Any, image: np.ndarray, mask: Optional[np.ndarray],
                       background: Optional[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """The render (the PBR image once the material stage ran) clipped to [0, 1], and the image
    composited over the background where it has a mask."""
    if background is None:
        background = (1.0, 1.0, 1.0) if getattr(trainer.config, "background", "black") == "white" else (0.0, 0.0, 0.0)
    bg = tuple(float(v) for v in background)
    target = np.asarray(image, np.float64)
    if mask is not None:
        m = np.asarray(mask, np.float64)[..., None]
        target = target * m + np.asarray(bg) * (1.0 - m)
    out = trainer.render(camera, bg)
    color = np.clip(np.asarray(out["pbr" if getattr(trainer, "shaded", False) else "color"], np.float64), 0.0, 1.0)
    return color, target


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two images as float64 arrays of one (H, W) or (H, W, C) shape."""
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim not in (2, 3):
        raise InputError(f"images must have one (H, W[, C]) shape, got {x.shape} and {y.shape}")
    return x, y

