"""The DTU MVS 2014 protocol of gs2m.evaluate on a synthetic scan (sphere + ground, small .mat files).

The scene: ground truth = points on a sphere of radius R = 15 mm about the origin plus a ground
plane 5 mm below it; ``Plane.mat`` keeps z > -(R + 3), so it removes the ground. ``ObsMask.mat``
is a 25³ grid of 5 mm voxels over BB = [-60, 60]³ whose voxels at x >= 22.5 mm are unobserved.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.io import savemat

import gs2m
from gs2m.cli import main
from gs2m.errors import InputError
from gs2m.metrics import DtuProtocol, dtu_downsample, dtu_sample_mesh

R = 15.0


def _fibonacci_sphere(radius: float, spacing: float) -> np.ndarray:
    n = int(4 * np.pi * radius**2 / spacing**2)
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    rho = np.sqrt(1 - z * z)
    return radius * np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


def _sphere(radius: float = R, center=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=5 if radius > 5 else 3, radius=radius)
    mesh.apply_translation(center)
    return mesh


def _join(*meshes: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.util.concatenate(list(meshes))


@pytest.fixture(scope="module")
def scan(tmp_path_factory) -> dict:
    d = tmp_path_factory.mktemp("dtu")
    obs = np.ones((25, 25, 25), dtype=np.uint8)
    obs[17:] = 0  # voxel i covers x in [-60 + 5 (i - 1/2), -60 + 5 (i + 1/2)): x >= 22.5 unobserved
    savemat(d / "ObsMask1_10.mat", {"ObsMask": obs, "BB": np.array([[-60.0] * 3, [60.0] * 3]), "Res": np.array([[5.0]])})
    savemat(d / "Plane1.mat", {"P": np.array([[0.0], [0.0], [1.0], [R + 3]])})
    savemat(d / "PlaneAll1.mat", {"P": np.array([[0.0], [0.0], [1.0], [1000.0]])})  # keeps everything
    g = np.arange(-45.0, 45.0 + 1e-9, 0.5)
    gx, gy = np.meshgrid(g, g)
    ground = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, -R - 5)], axis=1)
    stl = np.concatenate([_fibonacci_sphere(R, 0.3), ground])
    trimesh.PointCloud(stl).export(d / "stl001_total.ply")
    return {
        "dir": d,
        "stl": d / "stl001_total.ply",
        "dtu": DtuProtocol(obs_mask=d / "ObsMask1_10.mat", plane=d / "Plane1.mat"),
        "sphere": _sphere(),
    }


def test_mesh_equal_to_the_gt_surface_scores_near_zero(scan):
    r = gs2m.evaluate(scan["sphere"], scan["stl"], dtu=scan["dtu"])
    assert r["accuracy"] < 0.3 and r["completeness"] < 0.3
    assert r["overall"] == pytest.approx(0.5 * (r["accuracy"] + r["completeness"])) == r["chamfer"]
    assert r["accuracy_outliers"] == 0.0 and r["completeness_outliers"] == 0.0
    assert r["f1"] > 0.99 and r["num_points"] > 10_000
    # the down-sampled points are 0.2 mm apart: about the sphere's area / (0.2² ...) of them
    assert r["num_points"] < 4 * np.pi * R**2 / 0.2**2
    assert gs2m.DtuProtocol is DtuProtocol


def test_a_surface_offset_by_2mm_scores_2mm(scan):
    r = gs2m.evaluate(_sphere(R + 2), scan["stl"], dtu=scan["dtu"])
    assert r["accuracy"] == pytest.approx(2.0, abs=0.1)
    assert r["completeness"] == pytest.approx(2.0, abs=0.1)
    assert r["overall"] == pytest.approx(2.0, abs=0.1)


def test_points_outside_the_observation_mask_do_not_count(scan):
    base = gs2m.evaluate(scan["sphere"], scan["stl"], dtu=scan["dtu"])
    unobserved = _sphere(3, (28, 0, 0))  # inside BB, in the unobserved voxels; 10-16 mm from the GT
    outside_bb = _sphere(3, (0, 0, 100))  # beyond BB (within the completeness patch)
    r = gs2m.evaluate(_join(scan["sphere"], unobserved, outside_bb), scan["stl"], dtu=scan["dtu"])
    assert r["accuracy"] == pytest.approx(base["accuracy"], abs=0.01)
    assert r["completeness"] == pytest.approx(base["completeness"], abs=0.01)
    assert r["num_points"] == pytest.approx(base["num_points"], rel=0.01)
    # the same blob in observed space does count
    observed = gs2m.evaluate(_join(scan["sphere"], _sphere(3, (-28, 0, 0))), scan["stl"], dtu=scan["dtu"])
    assert observed["accuracy"] > base["accuracy"] + 0.3


def test_ground_points_below_the_plane_do_not_count_toward_completeness(scan):
    r = gs2m.evaluate(scan["sphere"], scan["stl"], dtu=scan["dtu"])
    keep_all = DtuProtocol(scan["dtu"].obs_mask, scan["dir"] / "PlaneAll1.mat")
    with_ground = gs2m.evaluate(scan["sphere"], scan["stl"], dtu=keep_all)
    assert r["completeness"] < 0.3 and with_ground["completeness"] > 1.0
    assert with_ground["num_gt_points"] > r["num_gt_points"]
    assert with_ground["accuracy"] == pytest.approx(r["accuracy"])  # the plane only affects completeness


def test_the_20mm_cut_off_leaves_outliers_out_of_the_mean(scan):
    outlier = _sphere(3, (0, 0, 50))  # observed, 32 mm or more from the GT
    r = gs2m.evaluate(_join(scan["sphere"], outlier), scan["stl"], dtu=scan["dtu"])
    assert r["accuracy"] < 0.3 and r["accuracy_outliers"] > 0.005
    wide = DtuProtocol(scan["dtu"].obs_mask, scan["dtu"].plane, max_dist=100.0)
    assert gs2m.evaluate(_join(scan["sphere"], outlier), scan["stl"], dtu=wide)["accuracy"] > 0.5


def test_sampling_and_downsampling_follow_the_script():
    # right triangle with unit legs: t = 0.2, n1 = n2 = 5, (i + ½)/5 + (j + ½)/5 < 1 -> i + j <= 3
    pts = dtu_sample_mesh(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2], [0, 0, 1]]), 0.2)
    expect = [[(i + 0.5) / 5, (j + 0.5) / 5, 0.0] for i in range(4) for j in range(4 - i)]
    assert len(pts) == 3 + 10  # vertices first; the zero-area triangle adds nothing
    np.testing.assert_allclose(pts[3:], expect, atol=1e-12)
    cloud = np.random.default_rng(0).random((5000, 3))
    down = dtu_downsample(cloud, 0.05, seed=1)
    from scipy.spatial import cKDTree

    assert cKDTree(down).query(down, k=2)[0][:, 1].min() > 0.05  # kept points are radius apart
    assert cKDTree(down).query(cloud)[0].max() <= 0.05  # every removed point is near a kept one
    np.testing.assert_array_equal(down, dtu_downsample(cloud, 0.05, seed=1))


def test_bad_dtu_inputs_are_clear_errors(scan, tmp_path):
    d, stl, sphere = scan["dir"], scan["stl"], scan["sphere"]
    plane = scan["dtu"].plane
    with pytest.raises(InputError, match=r"ObsMask9_10\.mat: the DTU ObsMask.*does not exist"):
        gs2m.evaluate(sphere, stl, dtu=DtuProtocol(tmp_path / "ObsMask9_10.mat", plane))
    (tmp_path / "bad.mat").write_bytes(b"not a mat file at all" * 10)
    with pytest.raises(InputError, match=r"bad\.mat: cannot read it as a MATLAB \.mat file.*SampleSet"):
        gs2m.evaluate(sphere, stl, dtu=DtuProtocol(tmp_path / "bad.mat", plane))
    savemat(tmp_path / "nokeys.mat", {"Foo": np.ones(3)})
    with pytest.raises(InputError, match=r"nokeys\.mat: no ObsMask, BB, Res in it"):
        gs2m.evaluate(sphere, stl, dtu=DtuProtocol(tmp_path / "nokeys.mat", plane))
    with pytest.raises(InputError, match=r"nokeys\.mat: no P in it"):
        gs2m.evaluate(sphere, stl, dtu=DtuProtocol(scan["dtu"].obs_mask, tmp_path / "nokeys.mat"))
    with pytest.raises(InputError, match=r"looks normalised.*scale_mat"):
        gs2m.evaluate(_sphere(1.0), stl, dtu=scan["dtu"])
    far = sphere.copy()
    far.apply_translation([1000.0, 0, 0])
    with pytest.raises(InputError, match=r"none of its .* points lies in the observation box.*world frame.*scale_mat"):
        gs2m.evaluate(far, stl, dtu=scan["dtu"])
    savemat(tmp_path / "PlaneNone.mat", {"P": np.array([0.0, 0.0, -1.0, -1000.0])})
    with pytest.raises(InputError, match=r"PlaneNone\.mat: none of the .* ground-truth points lies above"):
        gs2m.evaluate(sphere, stl, dtu=DtuProtocol(scan["dtu"].obs_mask, tmp_path / "PlaneNone.mat"))
    with pytest.raises(InputError, match="DtuProtocol"):
        gs2m.evaluate(sphere, stl, dtu={"obs_mask": "x"})


def test_point_cloud_input_and_cli(scan, tmp_path, capsys):
    points = dtu_sample_mesh(scan["sphere"].vertices, scan["sphere"].faces)
    r = gs2m.evaluate(points, scan["stl"], dtu=scan["dtu"])  # the script's pcd mode
    assert r["accuracy"] < 0.3 and r["completeness"] < 0.3
    mesh_path = tmp_path / "mesh.ply"
    _sphere(R + 2).export(mesh_path)
    dtu = scan["dtu"]
    argv = ["evaluate", str(mesh_path), "--gt", str(scan["stl"]), "--dtu-obs-mask", str(dtu.obs_mask)]
    assert main(argv + ["--dtu-plane", str(dtu.plane)]) == 0
    out = capsys.readouterr().out
    overall = float(next(line.split()[1] for line in out.splitlines() if line.startswith("overall")))
    assert overall == pytest.approx(2.0, abs=0.1) and "num_gt_points" in out
    assert main(argv) == 2
    assert "needs both --dtu-obs-mask" in capsys.readouterr().err
    assert main(argv + ["--dtu-plane", str(tmp_path / "Plane7.mat")]) == 2
    assert "Plane7.mat: the DTU Plane" in capsys.readouterr().err
