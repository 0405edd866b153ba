"""Tests of gs2m.metrics: Chamfer / F-score on meshes, PSNR and SSIM on images."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _png import scene_dir
from gs2m.cameras import Camera
from gs2m.datasets import Dataset
from gs2m.errors import InputError
from gs2m.metrics import chamfer, evaluate_views, psnr, sample_surface, ssim

SCENE = scene_dir("ground_checker_256")


def _sphere() -> tuple[np.ndarray, np.ndarray]:
    """A unit icosphere as (vertices, faces)."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_chamfer_of_mesh_with_itself_is_zero() -> None:
    """Tuple and Trimesh inputs; identical meshes give 0 distance and F1 = 1."""
    import trimesh

    verts, faces = _sphere()
    result = chamfer((verts, faces), trimesh.Trimesh(verts, faces), samples=50_000)
    assert result["chamfer"] == 0.0 and result["f1"] == 1.0


@pytest.mark.skipif(SCENE is None, reason="shared/scenes/ground_checker_256 not found")
def test_chamfer_gt_mesh_from_path() -> None:
    """The dev scene's gt_mesh.ply loads from a path; with itself the Chamfer is ~0."""
    path = SCENE / "gt_mesh.ply"
    assert chamfer(path, str(path))["chamfer"] == pytest.approx(0.0, abs=1e-12)


def _grid(n: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """The unit square z = 0 as an n×n grid of triangle pairs."""
    u = np.linspace(0.0, 1.0, n + 1)
    x, y = np.meshgrid(u, u, indexing="ij")
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[1:, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, 1:].ravel(),
    )
    return verts, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


@pytest.mark.parametrize("delta", [0.01, 0.05])
def test_chamfer_of_shifted_copy_is_the_shift(delta: float) -> None:
    """A plane shifted by δ along its normal: Chamfer ≈ δ (3 %); F1 = 1 above δ, < 1 below."""
    verts, faces = _grid()
    shifted = (verts + np.array([0.0, 0.0, delta]), faces)
    result = chamfer((verts, faces), shifted, samples=100_000)
    assert result["chamfer"] == pytest.approx(delta, rel=0.03)
    assert result["accuracy"] == pytest.approx(result["completeness"], rel=0.03)
    assert chamfer((verts, faces), shifted, samples=100_000, threshold=1.2 * delta)["f1"] == 1.0
    below = chamfer((verts, faces), shifted, samples=100_000, threshold=0.8 * delta)
    assert below["f1"] < 1.0 and below["precision"] < 1.0 and below["recall"] < 1.0


def test_chamfer_of_concentric_spheres() -> None:
    """Unit sphere vs its copy scaled by 1 + δ: Chamfer ≈ δ (5 %), a curved case."""
    verts, faces = _sphere()
    delta = 0.05
    result = chamfer((verts, faces), (verts * (1.0 + delta), faces), samples=100_000, seed=4)
    assert result["chamfer"] == pytest.approx(delta, rel=0.05)


def test_chamfer_default_threshold_and_errors() -> None:
    """threshold=None uses 0.5 % of the reference's bbox diagonal; bad inputs raise."""
    verts, faces = _sphere()
    result = chamfer((verts, faces), (verts * 2.0, faces), samples=1000)
    assert result["threshold"] == pytest.approx(0.005 * 4.0 * math.sqrt(3.0), rel=1e-2)
    with pytest.raises(InputError, match="does not exist"):
        chamfer("missing.ply", (verts, faces))
    with pytest.raises(InputError, match="out of range"):
        chamfer((verts, faces + len(verts)), (verts, faces))
    with pytest.raises(InputError, match="zero surface area"):
        chamfer((np.zeros((3, 3)), np.array([[0, 1, 2]])), (verts, faces))


def test_sample_surface_is_area_weighted() -> None:
    """Two triangles of area ratio 3:1 receive samples in that ratio, on the triangles."""
    verts = np.array([[0, 0, 0], [3, 0, 0], [0, 2, 0], [10, 0, 0], [11, 0, 0], [10, 2, 0]], float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    pts = sample_surface(verts, faces, 40_000, seed=1)
    share = np.mean(pts[:, 0] < 5.0)
    assert share == pytest.approx(0.75, abs=0.01)
    left = pts[pts[:, 0] < 5.0]
    assert np.all(left[:, 0] / 3.0 + left[:, 1] / 2.0 <= 1.0 + 1e-12)
    np.testing.assert_array_equal(pts, sample_surface(verts, faces, 40_000, seed=1))


def test_psnr() -> None:
    """Identical images give inf; a uniform 0.1 error gives 20 dB; masks weight pixels."""
    rng = np.random.default_rng(0)
    a = rng.random((32, 48, 3))
    assert psnr(a, a) == math.inf
    assert psnr(np.zeros((8, 8)), np.full((8, 8), 0.1)) == pytest.approx(20.0)
    b = a.copy()
    b[:, :24] += 0.1
    mask = np.zeros((32, 48))
    mask[:, 24:] = 1.0
    assert psnr(a, b, mask=mask) == math.inf
    assert psnr(a, b) == pytest.approx(-10 * math.log10(0.005))
    with pytest.raises(InputError):
        psnr(a, a[:, :10])
    with pytest.raises(InputError, match="all zero"):
        psnr(a, b, mask=np.zeros((32, 48)))


def _ssim_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Direct 2D-convolution SSIM (zero padding) for one channel, as 3DGS."""
    from scipy.signal import convolve2d

    x = np.arange(11) - 5
    g = np.exp(-(x**2) / (2 * 1.5**2))
    w = np.outer(g, g) / g.sum() ** 2

    def f(img: np.ndarray) -> np.ndarray:
        return convolve2d(img, w, mode="same", boundary="fill")

    mu_a, mu_b = f(a), f(b)
    va, vb, cov = f(a * a) - mu_a**2, f(b * b) - mu_b**2, f(a * b) - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    return float((num / ((mu_a**2 + mu_b**2 + c1) * (va + vb + c2))).mean())


def test_ssim() -> None:
    """SSIM = 1 for identical images and matches a direct 2D-convolution reference."""
    rng = np.random.default_rng(1)
    a = rng.random((40, 30, 3))
    b = np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)
    assert ssim(a, a) == pytest.approx(1.0, abs=1e-12)
    value = ssim(a, b)
    assert value < 0.99
    expected = np.mean([_ssim_reference(a[..., c], b[..., c]) for c in range(3)])
    assert value == pytest.approx(expected, abs=1e-10)
    assert ssim(a[..., 0], b[..., 0]) == pytest.approx(
        _ssim_reference(a[..., 0], b[..., 0]), abs=1e-10
    )
    with pytest.raises(InputError):
        ssim(a, b[..., 0])


class _Echo:
    """A stand-in trainer whose render is a known function of the view's image."""

    def __init__(self, images: list, render, background: str = "black") -> None:
        self.images, self._render = images, render
        self.config = SimpleNamespace(background=background)
        self.backgrounds: list = []

    def render(self, camera: Camera, background: tuple) -> dict:
        self.backgrounds.append(background)
        return {"color": self._render(self.images[int(camera.name[1:])], background)}


def _views(count: int, masks: bool) -> Dataset:
    rng = np.random.default_rng(2)
    K = np.array([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
    cams = [Camera.from_rt(K, np.eye(3), [0, 0, 4.0], 16, 12, f"v{i}") for i in range(count)]
    images = [rng.uniform(0.2, 0.8, (12, 16, 3)).astype(np.float32) for _ in cams]
    mask_list = None
    if masks:
        mask_list = [np.zeros((12, 16), np.float32) for _ in cams]
        for m in mask_list:
            m[3:9, 4:12] = 1.0
    return Dataset(cams, [Path(f"v{i}.png") for i in range(count)], images, mask_list, None, None, 1.0, "nerf")


def test_evaluate_views_known_answers() -> None:
    """A render off by 0.1 everywhere is 20 dB per view; an exact one is inf dB and SSIM 1."""
    data = _views(3, masks=False)
    off = evaluate_views(_Echo(data.images, lambda im, bg: im + 0.1), data)
    assert off["num_views"] == 3 and [v["name"] for v in off["views"]] == ["v0", "v1", "v2"]
    assert off["psnr"] == pytest.approx(20.0) and all(v["psnr"] == pytest.approx(20.0) for v in off["views"])
    assert 0.0 < off["ssim"] < 1.0
    exact = evaluate_views(_Echo(data.images, lambda im, bg: im), data)
    assert exact["psnr"] == math.inf and exact["ssim"] == pytest.approx(1.0, abs=1e-12)


def test_evaluate_views_composites_masked_images_over_the_background() -> None:
    """With masks the target is the image over the training background (or the one given)."""
    data = _views(2, masks=True)

    def over(im: np.ndarray, bg: tuple) -> np.ndarray:
        m = data.masks[0][..., None]  # every view has the same mask
        return im * m + np.asarray(bg) * (1 - m)

    white = _Echo(data.images, over, background="white")
    assert evaluate_views(white, data)["psnr"] == math.inf and white.backgrounds == [(1.0, 1.0, 1.0)] * 2
    black = _Echo(data.images, over, background="random")
    assert evaluate_views(black, data)["psnr"] == math.inf and black.backgrounds == [(0.0, 0.0, 0.0)] * 2
    grey = _Echo(data.images, over)
    assert evaluate_views(grey, data, background=(0.5, 0.5, 0.5))["ssim"] == pytest.approx(1.0, abs=1e-12)
    unmasked = _Echo(data.images, lambda im, bg: im)  # the raw image is not the target
    assert evaluate_views(unmasked, data)["psnr"] < 20.0
    with pytest.raises(InputError, match="no views"):
        evaluate_views(unmasked, dataclasses.replace(data, cameras=[], images=[], masks=None))
