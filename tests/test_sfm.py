"""Tests of gs2m.sfm: pycolmap structure from motion and similarity alignment."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _png import read_png, scene_dir, write_png
from gs2m.datasets import load_dataset
from gs2m.errors import InputError, SfmError
from gs2m.sfm import align_similarity, run

SCENE = scene_dir("ground_checker_256")


@pytest.mark.skipif(SCENE is None, reason="shared/scenes/ground_checker_256 not found")
def test_sfm_registers_ground_checker_and_aligns(tmp_path: Path) -> None:
    """≥ 20 of 24 views register; similarity-aligned centres within 1 % of the extent.

    The RGBA images are passed to COLMAP as they are. The undistorted workspace
    loads with load_dataset; its centres are aligned (Umeyama) to the true
    centres of cameras.json and compared with the 3DGS extent of the latter.
    """
    result = run(SCENE / "train", tmp_path / "work", quiet=True)
    assert len(result.registered) >= 20
    assert sorted(result.registered + result.unregistered) == [f"r_{i:03d}.png" for i in range(24)]
    assert result.num_points > 100
    assert result.model_path == tmp_path / "work" / "undistorted"
    data = load_dataset(result.model_path, read_image=read_png)
    assert data.format == "colmap" and data.points is not None
    truth = {
        Path(c["image"]).name: np.array(c["c2w_opencv"])[:3, 3]
        for c in json.loads((SCENE / "cameras.json").read_text())["cameras"]
        if c["split"] == "train"
    }
    src = np.array([c.center for c in data.cameras])
    dst = np.array([truth[c.name] for c in data.cameras])
    scale, R, t = align_similarity(src, dst)
    errors = np.linalg.norm(scale * src @ R.T + t - dst, axis=1)
    extent = 1.1 * np.linalg.norm(dst - dst.mean(axis=0), axis=1).max()
    assert errors.max() < 0.01 * extent


def test_sfm_on_noise_raises(tmp_path: Path) -> None:
    """Two unrelated noise images register nothing: SfmError naming them."""
    rng = np.random.default_rng(0)
    images = tmp_path / "noise"
    images.mkdir()
    for name in ("a.png", "b.png"):
        write_png(images / name, rng.integers(0, 256, (96, 96, 3), dtype=np.uint8))
    with pytest.raises(SfmError) as info:
        run(images, tmp_path / "work", min_registered=2, quiet=True)
    message = str(info.value)
    assert str(images) in message and "overlap" in message


def test_sfm_input_errors(tmp_path: Path) -> None:
    """A missing/empty folder, a bad matcher and too few images raise InputError."""
    with pytest.raises(InputError, match="does not exist"):
        run(tmp_path / "missing", tmp_path / "work")
    with pytest.raises(InputError, match="no images"):
        run(tmp_path, tmp_path / "work")
    write_png(tmp_path / "a.png", np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InputError, match="matcher"):
        run(tmp_path, tmp_path / "work", matcher="vocab")
    with pytest.raises(SfmError, match="only 1 images"):
        run(tmp_path, tmp_path / "work")


def test_align_similarity_recovers_transform() -> None:
    """Umeyama recovers a known scale, rotation and translation exactly."""
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    src = rng.normal(size=(20, 3))
    dst = 2.5 * src @ R.T + np.array([1.0, -2.0, 0.5])
    scale, R_est, t_est = align_similarity(src, dst)
    assert scale == pytest.approx(2.5)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, [1.0, -2.0, 0.5], atol=1e-10)
    assert np.linalg.det(R_est) == pytest.approx(1.0)


def test_align_similarity_rejects_bad_input() -> None:
    """Mismatched shapes, too few or coincident points raise InputError."""
    with pytest.raises(InputError):
        align_similarity(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(InputError):
        align_similarity(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="coincide"):
        align_similarity(np.ones((4, 3)), np.zeros((4, 3)))
