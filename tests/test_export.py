"""The work directory's camera model (``cameras/``) as other tools read it: COLMAP's text format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from gs2m.cameras import Camera
from gs2m.datasets import Dataset
from gs2m.reconstruct import write_cameras


def _rotation(rng: np.random.Generator, angle: float | None = None) -> np.ndarray:
    """A random rotation, or one of ``angle`` radians about a random axis (near π: w ≈ 0)."""
    if angle is None:
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        return q * np.sign(np.linalg.det(q))
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def test_pycolmap_reads_the_exported_model_back_exactly(tmp_path: Path) -> None:
    """cameras.txt / images.txt / points3D.txt load in pycolmap (whose checks reject numpy reprs such
    as ``np.float64(160.4)``) and give back every camera, pose and point gs2m trained with."""
    rng = np.random.default_rng(7)
    angles = [None, None, np.pi - 1e-3, np.pi, 0.0]
    cameras = []
    for i, angle in enumerate(angles):
        K = np.array([[rng.uniform(80, 300), 0, rng.uniform(40, 60)], [0, rng.uniform(80, 300), rng.uniform(30, 50)],
                      [0, 0, 1]])
        cameras.append(Camera.from_rt(K, _rotation(rng, angle), rng.normal(size=3), 101, 79, f"view_{i}.png"))
    points = rng.normal(size=(9, 3)).astype(np.float32)
    colors = rng.uniform(size=(9, 3)).astype(np.float32)
    data = Dataset(cameras, [], [], None, points, colors, 1.0, "colmap")
    folder = write_cameras(tmp_path / "cameras", data)
    assert "np." not in "".join(p.read_text() for p in folder.iterdir())
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # written atomically: no temporaries left

    rec = pycolmap.Reconstruction(str(folder))
    assert rec.num_reg_images() == len(cameras) and rec.num_points3D() == len(points)
    by_name = {im.name: im for im in rec.images.values()}
    for cam in cameras:
        image = by_name[cam.name]
        read = rec.cameras[image.camera_id]
        assert (read.model.name, read.width, read.height) == ("PINHOLE", cam.width, cam.height)
        np.testing.assert_array_equal(read.calibration_matrix(), cam.K)
        pose = image.cam_from_world()
        np.testing.assert_allclose(pose.rotation.matrix(), cam.R, atol=1e-12)
        np.testing.assert_array_equal(np.asarray(pose.translation), cam.t)
    read_points = np.array([p.xyz for p in sorted(rec.points3D.values(), key=lambda p: tuple(p.xyz))])
    np.testing.assert_array_equal(read_points, np.array(sorted(map(tuple, points.astype(np.float64)))))
    read_colors = sorted(tuple(p.color) for p in rec.points3D.values())
    assert read_colors == sorted(map(tuple, (colors * 255).round().astype(int)))
