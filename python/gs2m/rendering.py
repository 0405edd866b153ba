"""The differentiable splat renderer: ``render`` and ``render_backward``.

Names and conventions follow gsplat's ``rasterization``: OpenCV camera (x right, y down, z forward),
world-to-camera ``viewmat``, intrinsics ``K``, pixel centres at +0.5, quaternions (w, x, y, z).
"""

from __future__ import annotations

from typing import Mapping, Optional, Sequence

import numpy as np

from . import _core
from .cameras import core_camera

__all__ = ["render", "render_backward"]

def _array(name: str, value: object, shape: Sequence[Optional[int]]) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"{name}: expected a float array, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: contains NaN or Inf")
    return a


def _scene_and_view(means, quats, scales, opacities, colors, viewmat, K, width, height, sh_degree, features,
                    background, near, far) -> tuple[dict, dict]:
    """The arguments checked and converted, as the two dicts ``_core.render`` takes: the scene
    (the splats' arrays and how colours read) and the view (camera and render options)."""
    means = _array("means", means, (None, 3))
    n = means.shape[0]
    if n == 0:
        raise ValueError("means: the scene is empty (N = 0)")
    quats = _array("quats", quats, (n, 4))
    scales = _array("scales", scales, (n, 3))
    opacities = _array("opacities", opacities, (n,))
    if sh_degree is None:
        colors = _array("colors", colors, (n, 3))
    else:
        if not 0 <= int(sh_degree) <= 3:
            raise ValueError(f"sh_degree: must be 0..3 or None, got {sh_degree}")
        colors = _array("colors", colors, (n, None, 3))
        if colors.shape[1] < (int(sh_degree) + 1) ** 2:
            raise ValueError(f"colors: SH degree {sh_degree} needs {(int(sh_degree) + 1) ** 2} coefficients, "
                             f"got {colors.shape[1]}")
        sh_degree = int(sh_degree)
    if (scales <= 0).any():
        raise ValueError("scales: must be positive (they are linear, not log)")
    if ((opacities < 0) | (opacities > 1)).any():
        raise ValueError("opacities: must lie in [0, 1]")
    if features is not None:
        features = _array("features", features, (n, None))
        if features.shape[1] > 8:
            raise ValueError(f"features: at most 8 channels, got {features.shape[1]}")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"width/height: must be positive, got {width}x{height}")
    scene = {"means": means, "quats": quats, "scales": scales, "opacities": opacities, "colors": colors,
             "sh_degree": sh_degree, "features": features}
    view = {"camera": core_camera(_array("K", K, (3, 3)), _array("viewmat", viewmat, (4, 4)), width, height),
            "near": float(near), "far": float(far),
            "background": None if background is None else tuple(float(v) for v in _array("background", background, (3,)))}
    return scene, view


def render(
    means: np.ndarray,  # (N, 3)
    quats: np.ndarray,  # (N, 4)
    scales: np.ndarray,  # (N, 3)
    opacities: np.ndarray,  # (N,)
    colors: np.ndarray,  # (N, 3) or (N, K, 3)
    viewmat: np.ndarray,  # (4, 4)
    K: np.ndarray,  # (3, 3)
    width: int,
    height: int,
    *,
    sh_degree: Optional[int] = None,
    features: Optional[np.ndarray] = None,  # (N, F)
    background: Optional[Sequence[float]] = None,
    near: float = 0.01,
    far: float = 1e10,
    adapter: Optional[str] = None,
) -> dict:
    """Render N 3D Gaussians into an H×W G-buffer on the GPU.

    Each Gaussian is projected with the EWA approximation (a 0.3 px² low-pass filter added to the
    2D covariance), binned into 16×16 tiles, depth-sorted, and alpha-blended front to back
    (alpha = min(0.99, o·exp(−½dᵀΣ⁻¹d)), skipped below 1/255, stopped at T < 1e-4).

    .. note:: **Unbiased depth** (PGSR, GS-2M §3.2): every Gaussian is a plane whose normal is the
       axis of its smallest scale (facing the camera) at distance d from the camera centre; the
       blended normal N and distance D give the depth D / (−N·K⁻¹p̃) of the plane under each pixel.

    Args:
        means: (N, 3) float32 centres in world space.
        quats: (N, 4) float32 rotations (w, x, y, z); normalised inside.
        scales: (N, 3) float32 linear scales (> 0).
        opacities: (N,) float32 in [0, 1].
        colors: (N, 3) RGB, or (N, K, 3) SH coefficients when ``sh_degree`` is given.
        viewmat: (4, 4) world-to-camera matrix (OpenCV axes).
        K: (3, 3) intrinsics.
        width, height: image size in pixels.
        sh_degree: SH degree 0..3 evaluated from ``colors`` (view direction from the camera centre);
            None for plain RGB. Default None.
        features: optional (N, F) extra channels (F ≤ 8) blended like colours (no background).
        background: optional RGB composited into ``color`` only; None means black.
        near, far: Gaussians whose camera z is outside (near, far) are culled.
        adapter: "auto", "cpu" or part of an adapter name; default ``GS2M_ADAPTER`` or auto.

    Returns:
        dict of numpy arrays: **color** (H, W, 3), **alpha** (H, W), **depth** (H, W) unbiased
        z-depth (0 where undefined), **normal** (H, W, 3) blended camera-space normal (not
        normalised), **distance** (H, W) blended plane distance, **features** (H, W, F) when given,
        **radii** (N,) int32 screen radius (0 = culled), **visible** (N,) int32 pixels each Gaussian
        was blended into while the transmittance was above 0.5.

    Raises:
        ValueError: a wrong shape, dtype, non-finite value or empty scene (names the argument).
        AdapterError: no GPU adapter (the message says how to install the CPU fallback).
        GpuMemoryError: the scene does not fit the device (the message names the size).

    Example:
        >>> import numpy as np, gs2m
        >>> out = gs2m.render(np.array([[0, 0, 2.0]]), np.array([[1.0, 0, 0, 0]]),
        ...                   np.full((1, 3), 0.1), np.array([0.8]), np.array([[1.0, 0.5, 0.2]]),
        ...                   np.eye(4), np.array([[50.0, 0, 16.5], [0, 50, 16.5], [0, 0, 1]]), 32, 32)
        >>> out["color"].shape, round(float(out["alpha"][16, 16]), 2)
        ((32, 32, 3), 0.8)
    """
    scene, view = _scene_and_view(means, quats, scales, opacities, colors, viewmat, K, width, height, sh_degree,
                                  features, background, near, far)
    return _core.render(scene, view, adapter)


def render_backward(
    means: np.ndarray,
    quats: np.ndarray,
    scales: np.ndarray,
    opacities: np.ndarray,
    colors: np.ndarray,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    grad_outputs: Mapping[str, np.ndarray],
    sh_degree: Optional[int] = None,
    features: Optional[np.ndarray] = None,
    background: Optional[Sequence[float]] = None,
    near: float = 0.01,
    far: float = 1e10,
    adapter: Optional[str] = None,
) -> dict:
    """Gradients of L = Σ grad_outputs[k] ⊙ render(...)[k] w.r.t. every input.

    Takes the same inputs as :func:`render` plus ``grad_outputs``, a dict with any of the keys
    color, alpha, depth, normal, distance, features (each shaped like the map it differentiates;
    missing keys count as zero). Sums run in a fixed order, so the result is bit-reproducible.

    Returns:
        dict of numpy arrays: **means** (N, 3), **quats** (N, 4) (through the normalisation),
        **scales** (N, 3), **opacities** (N,), **colors** (N, 3) or (N, K, 3), **features** (N, F)
        when given, **means2d** (N, 2) dL/d(projected centre) in pixels, **means2d_abs** (N, 2)
        the per-pixel absolute values of that gradient, summed (AbsGS densification statistic).

    Raises:
        ValueError: as :func:`render`, or an unknown key / wrong shape in ``grad_outputs``.
    """
    scene, view = _scene_and_view(means, quats, scales, opacities, colors, viewmat, K, width, height, sh_degree,
                                  features, background, near, far)
    # The core checks each map's name and shape; here they become finite float32 arrays.
    grads = {key: None if value is None else _array(f"grad_outputs[{key!r}]", value, np.shape(value))
             for key, value in grad_outputs.items()}
    return _core.render_backward(scene, view, grads, adapter)
