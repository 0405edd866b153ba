"""gs2m.extract_mesh, gs2m.evaluate, _core.marching_cubes and `gs2m evaluate` through the wheel."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from skimage.measure import marching_cubes as sk_marching_cubes

import gs2m
from gs2m import _core
from gs2m.cameras import Camera
from gs2m.cli import main


def _look_at(eye, target=(0.0, 0.0, 0.0), size=128, focal=150.0, name="v"):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    f = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(f, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    R = np.stack([right, down, f])
    viewmat = np.eye(4)
    viewmat[:3, :3], viewmat[:3, 3] = R, -R @ eye
    K = np.array([[focal, 0, size / 2], [0, focal, size / 2], [0, 0, 1.0]])
    return Camera(K, viewmat, size, size, name)


def _cameras(n=14, dist=2.0, **kw):
    # Fibonacci sphere of viewpoints.
    i = np.arange(n) + 0.5
    phi, z = np.pi * (3 - np.sqrt(5)) * i, 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    return [_look_at(dist * np.array([r[k] * np.cos(phi[k]), r[k] * np.sin(phi[k]), z[k]]), name=f"v{k}", **kw) for k in range(n)]


def _sphere_depth(cam, center, radius, background=6.0):
    """Z-depth of a sphere by ray casting, with a distant background sphere (0 = none)."""
    h, w = cam.height, cam.width
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    dc = np.stack([(px - cam.K[0, 2]) / cam.K[0, 0], (py - cam.K[1, 2]) / cam.K[1, 1], np.ones_like(px)], -1)
    R, t = cam.viewmat[:3, :3], cam.viewmat[:3, 3]
    eye, dw = -R.T @ t, dc @ R  # world ray directions with camera z = 1
    oc = eye - np.asarray(center)
    a, b, c = (dw * dw).sum(-1), 2 * dw @ oc, oc @ oc - radius**2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    depth = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)
    if background:
        bb, cc = 2 * dw @ eye, eye @ eye - background**2
        far = (-bb + np.sqrt(bb * bb - 4 * a * cc)) / (2 * a)
        depth = np.where(hit, depth, far)
    color = np.where(hit[..., None], np.array([230, 50, 25], np.uint8), np.array([128, 128, 128], np.uint8))
    return depth.astype(np.float32), color.astype(np.uint8), hit


@pytest.fixture(scope="module")
def sphere_views():
    cams = _cameras()
    center, radius = np.array([0.03, -0.02, 0.01]), 0.5
    data = [_sphere_depth(c, center, radius) for c in cams]
    return cams, center, radius, data


def test_sphere_fusion_is_watertight_within_half_a_voxel(sphere_views, tmp_path):
    cams, center, radius, data = sphere_views
    v = 1.4 / 64
    out = tmp_path / "sphere.ply"
    mesh = gs2m.extract_mesh(
        [d for d, _, _ in data], cams, colors=np.stack([c for _, c, _ in data]),
        voxel_size=v, truncation=2.5 * v, depth_max=float("inf"), bounds=[[-0.7] * 3, [0.7] * 3], out=out,
    )
    assert isinstance(mesh, trimesh.Trimesh)
    err = np.abs(np.linalg.norm(mesh.vertices - center, axis=1) - radius).max() / v
    assert err < 0.5, f"max vertex error {err:.3f} voxels"
    assert mesh.is_watertight
    stats = mesh.metadata["gs2m"]["stats"]
    assert stats["watertight"] and stats["components"] == 1 and stats["faces"] == len(mesh.faces)
    assert "TSDF volume" in mesh.metadata["gs2m"]["report"]
    colors = mesh.visual.vertex_colors[:, :3].astype(int)
    # Red from the images (Open3D's rule mixes in some grey from views that see the background
    # just beside the silhouette, within the truncation band).
    assert ((colors[:, 0] > 190) & (colors[:, 1] < 90)).mean() > 0.95
    back = trimesh.load(out, process=False)
    assert len(back.faces) == len(mesh.faces) and np.allclose(back.vertices, mesh.vertices)
    assert list(tmp_path.iterdir()) == [out]


def test_a_glb_out_is_textured_from_the_colours(sphere_views, tmp_path):
    """extract_mesh(out="….glb"): a glTF asset whose base colour (the views' red, seen only where the
    depth test passes) agrees with the vertex colours; no PLY is written, and a .glb without colours is refused."""
    cams, center, radius, data = sphere_views
    v = 1.4 / 48
    args = dict(voxel_size=v, depth_max=float("inf"), bounds=[[-0.7] * 3, [0.7] * 3])
    depths = [np.where(hit, d, 0.0) for d, _, hit in data]
    mesh = gs2m.extract_mesh(depths, cams, colors=np.stack([c for _, c, _ in data]), out=tmp_path / "s.glb", **args)
    glb = mesh.metadata["gs2m"]["glb"]
    assert glb["views"] == len(cams) and glb["texels_covered"] > 0.95 and glb["vertex_color_error"] < 0.05, glb
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.glb"]
    loaded = next(iter(trimesh.load(tmp_path / "s.glb").geometry.values()))
    texture = np.asarray(loaded.visual.material.baseColorTexture.convert("RGB"), np.float64)
    assert texture[..., 0].mean() > 150 and texture[..., 1].mean() < 100  # the sphere's (230, 50, 25) everywhere
    with pytest.raises(gs2m.InputError, match="colors="):
        gs2m.extract_mesh(depths, cams, out=tmp_path / "t.glb", **args)


def test_camera_dict_and_default_volume(sphere_views):
    cams, center, radius, data = sphere_views
    cams_dict = {"K": np.stack([c.K for c in cams]), "viewmat": np.stack([c.viewmat for c in cams])}
    # Default volume (box of the back-projected depth) and voxel size (longest side / 512 is
    # slow on lavapipe, so give one), the default cut-off (2 × camera extent ≈ 4.45) drops the
    # background at 4–8; object-only depth then needs free space for a clean mesh.
    mesh = gs2m.extract_mesh([d for d, _, _ in data], cams_dict, voxel_size=0.03, free_space=True)
    stats = mesh.metadata["gs2m"]["stats"]
    centres = np.stack([c.center for c in cams])
    extent = 1.1 * np.linalg.norm(centres - centres.mean(0), axis=1).max()
    assert abs(stats["depth_max"] - 2 * extent) < 1e-4
    assert np.all(np.asarray(stats["origin"]) < center - radius)
    assert mesh.is_watertight
    assert np.abs(np.linalg.norm(mesh.vertices - center, axis=1) - radius).max() < 0.03


def test_default_voxel_size_is_a_pixel_at_the_median_depth_at_least_the_volume_over_512(sphere_views):
    cams, center, radius, data = sphere_views
    depths = [d for d, _, _ in data]
    bounds = [list(center - radius - 0.1), list(center + radius + 0.1)]
    mesh = gs2m.extract_mesh(depths, cams, depth_max=4.0, bounds=bounds, free_space=True)
    stats = mesh.metadata["gs2m"]["stats"]
    footprint = np.median([np.median(d[(d > 0) & (d <= 4.0)]) / c.K[0, 0] for d, c in zip(depths, cams)])
    assert stats["voxel_rule"] == "one pixel at the median depth"
    assert abs(stats["voxel_size"] - footprint) < 0.02 * footprint  # the core subsamples ~2000 pixels a view
    # A box so large that 512 voxels across it are coarser than a pixel: the volume rule wins.
    side = 600 * footprint
    wide = [list(center - side / 2), list(center + side / 2)]
    stats = gs2m.extract_mesh(depths, cams, depth_max=4.0, bounds=wide, free_space=True).metadata["gs2m"]["stats"]
    assert stats["voxel_rule"] == "the volume's longest side / 512" and abs(stats["voxel_size"] - side / 512) < 1e-9
    mesh = gs2m.extract_mesh(depths, cams, depth_max=4.0, bounds=bounds, voxel_size=0.05)
    assert mesh.metadata["gs2m"]["stats"]["voxel_rule"] == "given"


def test_masked_fusion_ignores_masked_out_depth(sphere_views):
    cams, center, radius, data = sphere_views
    depths, masks = [], []
    for cam, (d, _, hit) in zip(cams, data):
        h, w = d.shape
        px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
        cam_pts = np.stack([(px - cam.K[0, 2]) / cam.K[0, 0] * d, (py - cam.K[1, 2]) / cam.K[1, 1] * d, d], -1)
        world = (cam_pts - cam.viewmat[:3, 3]) @ cam.viewmat[:3, :3]
        depths.append(d)
        masks.append(~hit | (world[..., 0] < center[0]))  # the sphere's +x half is masked out
    v = 0.03
    mesh = gs2m.extract_mesh(depths, cams, masks=masks, voxel_size=v, depth_max=float("inf"), bounds=[[-0.7] * 3, [0.7] * 3], keep=0)
    assert mesh.vertices[:, 0].max() < center[0] + 4 * v, "masked-out depth leaked into the mesh"
    assert mesh.vertices[:, 0].min() < center[0] - radius + v


def test_empty_volume_is_a_clear_error_and_writes_nothing(sphere_views, tmp_path):
    cams, _, _, data = sphere_views
    out = tmp_path / "empty.ply"
    with pytest.raises(gs2m.InputError, match="empty volume.*depth cut-off"):
        gs2m.extract_mesh([d for d, _, _ in data], cams, depth_max=0.5, out=out)
    with pytest.raises(gs2m.InputError, match="empty volume.*world-to-camera"):
        gs2m.extract_mesh([d for d, _, _ in data], cams, bounds=[[5, 5, 5], [6, 6, 6]], out=out)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(gs2m.InputError, match="cameras"):
        gs2m.extract_mesh([d for d, _, _ in data], cams[:3])


def test_marching_cubes_matches_scikit_image():
    n, v = 40, 0.05
    origin = np.array([-1.0, -0.9, -0.95])
    x, y, z = np.meshgrid(*[origin[a] + v * np.arange(n) for a in range(3)], indexing="ij")
    sdf = (np.sqrt((x - 0.03) ** 2 + (y + 0.02) ** 2 + (z - 0.01) ** 2) - 0.7 + 0.05 * np.sin(5 * x) * np.cos(4 * y)).astype(np.float32)
    ours = _core.marching_cubes(np.ascontiguousarray(sdf), tuple(origin), v)
    verts, faces, _, _ = sk_marching_cubes(sdf, level=0.0, spacing=(v, v, v), method="lorensen")
    theirs = np.unique((verts + origin) / v, axis=0)
    mine = np.unique(ours["vertices"].astype(np.float64) / v, axis=0)
    assert mine.shape == theirs.shape
    # The same vertex set (in voxels, after sorting both): each vertex has its twin within 1e-4
    # voxel (our edge parameter is clamped to [1e-4, 1 - 1e-4], float32 positions).
    from scipy.spatial import cKDTree

    d_mine, idx = cKDTree(theirs).query(mine)
    assert d_mine.max() <= 1e-4 + 1e-5 and len(np.unique(idx)) == len(theirs)
    assert len(ours["faces"]) == len(faces)


def test_evaluate_chamfer_of_self_and_shift(tmp_path):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    same = gs2m.evaluate(sphere, sphere, samples=20_000)
    assert same["chamfer"] == 0.0 and same["f1"] == 1.0
    shifted = sphere.copy()
    shifted.apply_translation([0.02, 0, 0])
    r = gs2m.evaluate(shifted, sphere, samples=20_000, threshold=0.05)
    assert 0.005 < r["chamfer"] < 0.02 and r["f1"] == 1.0
    path = tmp_path / "s.ply"
    sphere.export(path)
    assert main(["evaluate", str(path), "--gt", str(path), "--samples", "5000"]) == 0


def test_cli_evaluate_on_a_missing_file(tmp_path, capsys):
    assert main(["evaluate", str(tmp_path / "nope.ply"), "--gt", str(tmp_path / "gt.ply")]) == 2
    assert "does not exist" in capsys.readouterr().err
