"""Tests of gs2m.datasets and gs2m.cameras on the ground_checker_256 dev scene."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
from _png import read_png, read_png_cached, scene_dir, write_png
from gs2m.cameras import Camera
from gs2m.datasets import camera_extent, decompose_projection, detect_format, load_dataset
from gs2m.errors import InputError

SCENE = scene_dir("ground_checker_256")
needs_scene = pytest.mark.skipif(SCENE is None, reason="shared/scenes/ground_checker_256 not found")


def _truth() -> list[dict]:
    """cameras.json entries (train then test), as in cameras_sphere.npz."""
    return json.loads((SCENE / "cameras.json").read_text())["cameras"]


def _assert_matches(
    cameras: list[Camera], truth: list[dict], atol: float = 1e-6, k_rtol: float = 0.0
) -> None:
    """K, R and t of each camera equal the cameras.json entry."""
    assert len(cameras) == len(truth)
    for cam, ref in zip(cameras, truth):
        assert (cam.width, cam.height) == (ref["width"], ref["height"])
        np.testing.assert_allclose(cam.K, ref["K"], atol=atol, rtol=k_rtol)
        np.testing.assert_allclose(cam.R, ref["R_w2c"], atol=atol)
        np.testing.assert_allclose(cam.t, ref["t_w2c"], atol=atol)


def _link_images(dst: Path, refs: list[dict], names: list[str]) -> None:
    """Symlink the scene images of ``refs`` into ``dst`` under ``names``."""
    dst.mkdir(parents=True, exist_ok=True)
    for ref, name in zip(refs, names):
        (dst / name).symlink_to(SCENE / ref["image"])


def _colmap_workspace(root: Path, refs: list[dict], model: str = "PINHOLE") -> Path:
    """A COLMAP text model of the true cameras, images symlinked into images/."""
    import pycolmap

    sparse = root / "sparse" / "0"
    sparse.mkdir(parents=True)
    (fx, _, cx), (_, fy, cy), _ = refs[0]["K"]
    params = {
        "PINHOLE": f"{fx!r} {fy!r} {cx!r} {cy!r}",
        "SIMPLE_PINHOLE": f"{fx!r} {cx!r} {cy!r}",
        "OPENCV": f"{fx!r} {fy!r} {cx!r} {cy!r} 0.01 0 0 0",
    }[model]
    (sparse / "cameras.txt").write_text(f"1 {model} 256 256 {params}\n")
    lines = []
    # Written in reverse order: the loader must sort by name.
    for index, ref in reversed(list(enumerate(refs))):
        x, y, z, w = pycolmap.Rotation3d(np.array(ref["R_w2c"])).quat.tolist()
        tx, ty, tz = ref["t_w2c"]
        name = Path(ref["image"]).name
        lines += [f"{index + 1} {w!r} {x!r} {y!r} {z!r} {tx!r} {ty!r} {tz!r} 1 {name}", ""]
    (sparse / "images.txt").write_text("\n".join(lines) + "\n")
    (sparse / "points3D.txt").write_text("1 0.5 -0.25 1.0 255 0 51 0.3\n2 0 0 0 0 255 0 0.2\n")
    _link_images(root / "images", refs, [Path(r["image"]).name for r in refs])
    return root


def _dtu_folder(root: Path, refs: list[dict]) -> Path:
    """An IDR/DTU folder: image/000.png… and the scene's cameras_sphere.npz."""
    _link_images(root / "image", refs, [f"{i:03d}.png" for i in range(len(refs))])
    shutil.copy(SCENE / "cameras_sphere.npz", root / "cameras_sphere.npz")
    return root


def _fake_reader(size: dict[str, tuple[int, int]] | None = None):
    """A reader returning grey RGB images, 256² unless ``size`` maps a file name."""

    def read(path: Path) -> np.ndarray:
        h, w = (size or {}).get(Path(path).name, (256, 256))
        return np.full((h, w, 3), 128, np.uint8)

    return read


# --------------------------------------------------------------------------- the three formats


@needs_scene
@pytest.mark.parametrize("split", ["train", "test"])
def test_nerf_cameras_match_cameras_json(split: str) -> None:
    """transforms_{split}.json loads with the cameras of cameras.json (K, R, t to 1e-6)."""
    data = load_dataset(SCENE, split=split, read_image=read_png_cached)
    truth = [c for c in _truth() if c["split"] == split]
    assert data.format == "nerf"
    _assert_matches(data.cameras, truth)
    assert [c.name for c in data.cameras] == [c["image"] for c in truth]
    assert data.image_paths[0] == SCENE / truth[0]["image"]
    image = data.images[0]
    assert image.shape == (256, 256, 3) and image.dtype == np.float32
    assert 0.0 <= image.min() and image.max() <= 1.0
    assert data.points is None and data.point_colors is None
    centers = np.array([np.array(c["c2w_opencv"])[:3, 3] for c in truth])
    expected = 1.1 * np.linalg.norm(centers - centers.mean(axis=0), axis=1).max()
    assert data.extent == pytest.approx(expected, rel=1e-6)


@needs_scene
def test_nerf_all_split_is_train_plus_test() -> None:
    """split='all' concatenates train and test (3DGS without --eval)."""
    data = load_dataset(SCENE, split="all", read_image=read_png_cached)
    _assert_matches(data.cameras, _truth())


@needs_scene
def test_nerfstudio_transforms_json(tmp_path: Path) -> None:
    """transforms.json with fl_x/fl_y/cx/cy/w/h and extensions in file_path."""
    truth = [c for c in _truth() if c["split"] == "train"][:4]
    _link_images(tmp_path / "images", truth, [f"frame_{i:05d}.png" for i in range(4)])
    frames = []
    for i, ref in enumerate(truth):
        c2w = np.array(ref["c2w_opencv"])
        c2w[:3, 1:3] *= -1.0  # OpenCV -> OpenGL, as nerfstudio stores it
        frames.append({"file_path": f"images/frame_{i:05d}.png", "transform_matrix": c2w.tolist()})
    meta = {"fl_x": 320.0, "fl_y": 320.0, "cx": 128.0, "cy": 128.0, "w": 256, "h": 256}
    meta["camera_model"] = "OPENCV"
    meta["k1"] = 0.0
    (tmp_path / "transforms.json").write_text(json.dumps({**meta, "frames": frames}))
    data = load_dataset(tmp_path, read_image=read_png_cached)
    _assert_matches(data.cameras, truth)
    assert data.masks is not None


@needs_scene
@pytest.mark.parametrize("model", ["PINHOLE", "SIMPLE_PINHOLE"])
def test_colmap_cameras_match_cameras_json(tmp_path: Path, model: str) -> None:
    """A COLMAP text model of the true cameras loads back sorted, with its points."""
    truth = [c for c in _truth() if c["split"] == "train"]
    root = _colmap_workspace(tmp_path, truth, model)
    assert detect_format(root) == "colmap"
    data = load_dataset(root, read_image=read_png_cached)
    assert data.format == "colmap"
    assert [c.name for c in data.cameras] == sorted(Path(c["image"]).name for c in truth)
    _assert_matches(data.cameras, truth)
    assert data.points.shape == (2, 3) and data.points.dtype == np.float32
    order = np.argsort(data.points[:, 0])
    np.testing.assert_allclose(data.points[order], [[0, 0, 0], [0.5, -0.25, 1.0]])
    np.testing.assert_allclose(data.point_colors[order], [[0, 1, 0], [1, 0, 0.2]], atol=1e-6)


@needs_scene
def test_colmap_test_every_holds_out_images(tmp_path: Path) -> None:
    """test_every=8 puts images 0, 8, 16 in the test split and the rest in train."""
    truth = [c for c in _truth() if c["split"] == "train"]
    root = _colmap_workspace(tmp_path, truth)
    test = load_dataset(root, split="test", test_every=8, read_image=read_png_cached)
    train = load_dataset(root, split="train", test_every=8, read_image=read_png_cached)
    assert [c.name for c in test.cameras] == ["r_000.png", "r_008.png", "r_016.png"]
    assert len(train.cameras) == 21
    with pytest.raises(InputError, match="test_every"):
        load_dataset(root, split="test", read_image=read_png_cached)


@needs_scene
def test_dtu_npz_decomposition_matches_cameras_json(tmp_path: Path) -> None:
    """world_mat_i = K[R|t] decomposes (RQ) back into cameras.json's K, R, t.

    R and t agree to 1e-6 absolute. The file's R is orthonormal only to ~6e-8
    (float32 from Blender), which the RQ puts into K: K agrees to 1e-6 relative
    (~2e-5 px on fx = 320).
    """
    truth = _truth()
    root = _dtu_folder(tmp_path, truth)
    data = load_dataset(root, read_image=read_png_cached)
    assert data.format == "dtu"
    _assert_matches(data.cameras, truth, k_rtol=1e-6)
    np.testing.assert_array_equal(data.to_world, np.eye(4))


@needs_scene
def test_dtu_normalize_puts_object_in_unit_sphere(tmp_path: Path) -> None:
    """normalize=True: world_mat @ scale_mat, centres (C - c)/s, to_world = scale_mat."""
    import trimesh

    truth = _truth()
    root = _dtu_folder(tmp_path, truth)
    data = load_dataset(root, normalize=True, read_image=_fake_reader())
    scale_mat = np.load(root / "cameras_sphere.npz")["scale_mat_0"]
    np.testing.assert_allclose(data.to_world, scale_mat)
    world = np.array([np.array(c["c2w_opencv"])[:3, 3] for c in truth])
    expected = (world - scale_mat[:3, 3]) / scale_mat[0, 0]
    np.testing.assert_allclose([c.center for c in data.cameras], expected, atol=1e-6)
    for cam, ref in zip(data.cameras, truth):
        np.testing.assert_allclose(cam.K, ref["K"], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(cam.R, ref["R_w2c"], atol=1e-6)
    verts = np.asarray(trimesh.load(SCENE / "gt_mesh.ply", force="mesh").vertices)
    normalized = (verts - scale_mat[:3, 3]) / scale_mat[0, 0]
    assert np.linalg.norm(normalized, axis=1).max() < 1.0


def test_decompose_projection_handles_negative_scale() -> None:
    """P and -P (homogeneous) give the same positive-diagonal K, rotation and t."""
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    K = np.array([[500.0, 0.5, 320.0], [0.0, 480.0, 240.0], [0.0, 0.0, 1.0]])
    t = np.array([0.1, -0.2, 3.0])
    P = 7.0 * K @ np.c_[R, t]
    for sign in (1.0, -1.0):
        K2, R2, t2 = decompose_projection(sign * P, "test")
        np.testing.assert_allclose(K2, K, atol=1e-9)
        np.testing.assert_allclose(R2, R, atol=1e-12)
        np.testing.assert_allclose(t2, t, atol=1e-12)


# --------------------------------------------------------------------------- masks, downscale


@needs_scene
def test_alpha_becomes_mask() -> None:
    """An RGBA image's alpha / 255 is the mask; RGB is the raw colour (not composited)."""
    data = load_dataset(SCENE, read_image=read_png_cached)
    raw = read_png(SCENE / "train" / "r_003.png")
    np.testing.assert_allclose(data.masks[3], raw[:, :, 3] / 255.0, atol=1e-7)
    np.testing.assert_allclose(data.images[3], raw[:, :, :3] / 255.0, atol=1e-7)
    assert data.masks[3].dtype == np.float32 and data.masks[3].shape == (256, 256)
    assert 0.0 < data.masks[3].mean() < 1.0


@needs_scene
def test_masks_folder_overrides_alpha(tmp_path: Path) -> None:
    """masks=<dir> with <stem>.png files (grey) wins over the alpha channel."""
    masks = tmp_path / "m"
    masks.mkdir()
    for i in range(24):
        grey = np.zeros((256, 256), np.uint8)
        grey[:, : 10 * (i + 1)] = 255
        write_png(masks / f"r_{i:03d}.png", grey)
    data = load_dataset(SCENE, masks=masks, read_image=read_png_cached)
    assert data.masks[4][:, :50].min() == 1.0 and data.masks[4][:, 50:].max() == 0.0
    with pytest.raises(InputError, match="r_000.png"):
        (masks / "r_000.png").unlink()
        load_dataset(SCENE, masks=masks, read_image=read_png_cached)


@needs_scene
@pytest.mark.parametrize("factor", [2, 3])
def test_downscale_scales_intrinsics_and_pixels(factor: int) -> None:
    """Projections scale by 1/f; pixels are f×f block means (remainder cropped)."""
    import trimesh

    full = load_dataset(SCENE, read_image=read_png_cached)
    small = load_dataset(SCENE, downscale=factor, read_image=read_png_cached)
    size = 256 // factor
    cam, cam_small = full.cameras[5], small.cameras[5]
    assert (cam_small.width, cam_small.height) == (size, size)
    np.testing.assert_allclose(cam_small.K[:2], cam.K[:2] / factor)
    verts = np.asarray(trimesh.load(SCENE / "gt_mesh.ply", force="mesh").vertices)[::50]
    np.testing.assert_allclose(cam_small.project(verts), cam.project(verts) / factor, atol=1e-9)
    crop = full.images[5][: size * factor, : size * factor]
    blocks = crop.reshape(size, factor, size, factor, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(small.images[5], blocks, atol=1e-6)
    assert small.images[5].shape == (size, size, 3)
    assert small.masks[5].shape == (size, size)


@needs_scene
@pytest.mark.parametrize(("factor", "scale"), [(2, None), (4, 4), (4, 2), (3, None)])
def test_ncc_images_are_finer_block_means_of_the_masked_luma(factor: int, scale) -> None:
    """The NCC gray images: luma × mask of (f/s)×(f/s) blocks, s = 2 for even f by default."""
    full = load_dataset(SCENE, read_image=read_png_cached)
    small = load_dataset(SCENE, downscale=factor, ncc_scale=scale, read_image=read_png_cached)
    s = scale or (2 if factor % 2 == 0 else 1)
    assert small.ncc_scale == s
    if s == 1:
        assert small.ncc_images is None
        return
    size, fine = 256 // factor, factor // s
    crop = slice(0, size * factor)
    luma = full.images[5][crop, crop] @ np.array([0.299, 0.587, 0.114], np.float32)
    blocks = lambda a: a.reshape(size * s, fine, size * s, fine).mean(axis=(1, 3))  # noqa: E731
    want = blocks(luma) * blocks(full.masks[5][crop, crop])
    assert small.ncc_images[5].shape == (size * s, size * s)
    np.testing.assert_allclose(small.ncc_images[5], want, atol=1e-5)


@needs_scene
def test_a_crop_is_logged_once_per_dataset(caplog) -> None:
    with caplog.at_level(logging.WARNING, logger="gs2m.datasets"):
        load_dataset(SCENE, downscale=3, read_image=read_png_cached)  # 256 = 3·85 + 1
    crops = [r.getMessage() for r in caplog.records if "not divisible" in r.getMessage()]
    assert len(crops) == 1 and "1 columns and 1 rows of every image" in crops[0], crops


@needs_scene
@pytest.mark.parametrize("scale", [0, 3, 5, True, 1.5])
def test_bad_ncc_scale_is_an_input_error(scale) -> None:
    with pytest.raises(InputError, match="ncc_scale"):
        load_dataset(SCENE, downscale=4, ncc_scale=scale, read_image=read_png_cached)


def test_camera_scaled_keeps_pixel_centres() -> None:
    """scaled(0.5): the centre of full-res pixel block (0..1, 0..1) maps to pixel 0's centre."""
    K = np.array([[100.0, 0.0, 64.0], [0.0, 90.0, 32.0], [0.0, 0.0, 1.0]])
    cam = Camera(K, np.eye(4), 128, 64, "a")
    half = cam.scaled(0.5)
    np.testing.assert_allclose(half.K, [[50, 0, 32], [0, 45, 16], [0, 0, 1]])
    assert (half.width, half.height) == (64, 32)
    point = np.array([[0.3, -0.2, 2.0]])
    np.testing.assert_allclose(half.project(point), cam.project(point) * 0.5)
    np.testing.assert_allclose(cam.center, 0.0)
    np.testing.assert_allclose(cam.c2w, np.eye(4))


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "R, K, match",
    [
        (np.diag([1.0, 1.0, 1.01]), None, "not a rotation"),
        (np.diag([1.0, 1.0, -1.0]), None, "not a rotation"),
        (np.full((3, 3), np.nan), None, "NaN"),
        (np.eye(3), np.diag([-1.0, 1.0, 1.0]), "focal"),
        (np.eye(3), np.array([[100.0, 0, 100.0], [0, 100.0, 32.0], [0, 0, 1]]), "principal point .* outside"),
    ],
)
def test_camera_validation(R: np.ndarray, K: np.ndarray | None, match: str) -> None:
    """Invalid poses and intrinsics raise InputError naming the camera and the problem."""
    K = np.diag([100.0, 100.0, 1.0]) if K is None else K
    with pytest.raises(InputError, match=match) as info:
        Camera.from_rt(K, R, np.zeros(3), 64, 64, "cam_7.png")
    assert "cam_7.png" in str(info.value)


def test_missing_and_empty_folders(tmp_path: Path) -> None:
    """A missing or empty folder raises InputError naming it."""
    with pytest.raises(InputError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(InputError, match="empty"):
        load_dataset(tmp_path)


def test_unknown_format_lists_what_was_looked_for(tmp_path: Path) -> None:
    """A folder without any known layout names the files looked for."""
    (tmp_path / "photo.png").write_bytes(b"")
    with pytest.raises(InputError) as info:
        load_dataset(tmp_path)
    message = str(info.value)
    for expected in (str(tmp_path), "sparse", "transforms_train.json", "cameras_sphere.npz"):
        assert expected in message


def _nerf_file(root: Path, frames: list[dict]) -> Path:
    """Write a minimal transforms_train.json."""
    file = root / "transforms_train.json"
    file.write_text(json.dumps({"camera_angle_x": 0.7, "frames": frames}))
    return file


def test_nerf_missing_image_names_frame(tmp_path: Path) -> None:
    """A frame whose image is missing raises InputError with the JSON file and path."""
    _nerf_file(tmp_path, [{"file_path": "./train/r_000", "transform_matrix": np.eye(4).tolist()}])
    with pytest.raises(InputError, match=r"transforms_train\.json frame 0.*train/r_000"):
        load_dataset(tmp_path, read_image=_fake_reader())


def test_nerf_missing_split_and_frames(tmp_path: Path) -> None:
    """No transforms_test.json, or an empty frames list, raise InputError."""
    _nerf_file(tmp_path, [])
    with pytest.raises(InputError, match="transforms_test.json"):
        load_dataset(tmp_path, split="test", read_image=_fake_reader())
    with pytest.raises(InputError, match=r"transforms_train\.json.*frames"):
        load_dataset(tmp_path, read_image=_fake_reader())


@pytest.mark.parametrize("bad", ["nan", "scaled"])
def test_nerf_bad_matrix(tmp_path: Path, bad: str) -> None:
    """A non-finite or non-rigid transform_matrix raises InputError naming the file."""
    write_png(tmp_path / "a.png", np.zeros((8, 8, 3), np.uint8))
    matrix = np.eye(4) * (np.nan if bad == "nan" else 2.0)
    matrix[3, 3] = 1.0
    _nerf_file(tmp_path, [{"file_path": "a", "transform_matrix": matrix.tolist()}])
    with pytest.raises(InputError, match=r"transforms_train\.json frame 0") as info:
        load_dataset(tmp_path, read_image=read_png)
    if bad == "nan":  # the cause is the value, not the shape
        assert "not finite" in str(info.value) and "shape" not in str(info.value)


def test_mixed_image_sizes(tmp_path: Path) -> None:
    """Images of different sizes within one split raise InputError naming both."""
    for name in ("a", "b"):
        write_png(tmp_path / f"{name}.png", np.zeros((8, 8, 3), np.uint8))
    _nerf_file(tmp_path, [{"file_path": n, "transform_matrix": np.eye(4).tolist()} for n in "ab"])
    reader = _fake_reader({"a.png": (8, 8), "b.png": (8, 10)})
    with pytest.raises(InputError, match=r"b\.png: image is 10x8 but .*a\.png is 8x8"):
        load_dataset(tmp_path, read_image=reader)


@needs_scene
def test_colmap_unsupported_model(tmp_path: Path) -> None:
    """A distorted (OPENCV) COLMAP camera raises InputError telling how to undistort."""
    root = _colmap_workspace(tmp_path, _truth()[:3], model="OPENCV")
    with pytest.raises(InputError, match="OPENCV.*image_undistorter") as info:
        load_dataset(root, read_image=_fake_reader())
    assert "sparse/0" in str(info.value) and "gs2m reconstruct" in str(info.value)


@needs_scene
def test_colmap_missing_image(tmp_path: Path) -> None:
    """An image of the model missing from images/ raises InputError naming it."""
    root = _colmap_workspace(tmp_path, _truth()[:3])
    (root / "images" / "r_001.png").unlink()
    with pytest.raises(InputError, match="r_001.png"):
        load_dataset(root, read_image=_fake_reader())


@needs_scene
def test_colmap_size_mismatch(tmp_path: Path) -> None:
    """An image whose size differs from its COLMAP camera raises InputError."""
    root = _colmap_workspace(tmp_path, _truth()[:3])
    with pytest.raises(InputError, match=r"r_000\.png: image is 128x128"):
        load_dataset(root, read_image=_fake_reader({"r_000.png": (128, 128)}))


@needs_scene
@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin"])
def test_a_truncated_binary_model_is_refused(tmp_path: Path, name: str) -> None:
    """pycolmap reads a binary file cut short without complaint (cameras come back with cx, cy = f), or
    allocates gigabytes when the cut falls in a count: the loader walks each file first and names it."""
    import pycolmap

    root = _colmap_workspace(tmp_path, _truth()[:3])
    sparse = root / "sparse" / "0"
    pycolmap.Reconstruction(str(sparse)).write_binary(str(sparse))
    for text in sparse.glob("*.txt"):
        text.unlink()
    assert len(load_dataset(root, read_image=_fake_reader()).cameras) == 3  # intact, it loads
    path = sparse / name
    path.write_bytes(path.read_bytes()[:-12])
    with pytest.raises(InputError, match=rf"{name}: the file is \d+ bytes and does not hold what it declares"):
        load_dataset(root, read_image=_fake_reader())


@needs_scene
def test_implausible_colmap_intrinsics_are_refused(tmp_path: Path) -> None:
    """A focal length of 1000 image widths (COLMAP's own plausibility test) names cameras.txt."""
    root = _colmap_workspace(tmp_path, _truth()[:3])
    cameras = root / "sparse" / "0" / "cameras.txt"
    cameras.write_text("1 PINHOLE 256 256 256000 256000 128 128\n")
    with pytest.raises(InputError, match=r"cameras\.txt: camera 1 \(PINHOLE 256x256.*implausible intrinsics"):
        load_dataset(root, read_image=_fake_reader())


@needs_scene
def test_dtu_missing_world_mat(tmp_path: Path) -> None:
    """More images than world_mat entries raises InputError naming the npz and key."""
    truth = _truth()
    root = _dtu_folder(tmp_path, truth + truth[:1])
    with pytest.raises(InputError, match=r"cameras_sphere\.npz: missing world_mat_30"):
        load_dataset(root, read_image=_fake_reader())


def test_dtu_without_image_folder(tmp_path: Path) -> None:
    """A DTU npz without image/ or images/ raises InputError."""
    np.savez(tmp_path / "cameras_sphere.npz", world_mat_0=np.eye(4))
    with pytest.raises(InputError, match="image/ or images/"):
        load_dataset(tmp_path, read_image=_fake_reader())


def test_dtu_singular_matrix(tmp_path: Path) -> None:
    """A singular world_mat raises InputError naming the key."""
    (tmp_path / "image").mkdir()
    write_png(tmp_path / "image" / "000.png", np.zeros((4, 4, 3), np.uint8))
    np.savez(tmp_path / "cameras_sphere.npz", world_mat_0=np.zeros((4, 4)))
    with pytest.raises(InputError, match="world_mat_0.*singular"):
        load_dataset(tmp_path, read_image=read_png)


def test_bad_arguments(tmp_path: Path) -> None:
    """Bad split, downscale and format raise InputError."""
    _nerf_file(tmp_path, [])
    for kwargs, match in (
        ({"split": "dev"}, "split"),
        ({"downscale": 0}, "downscale"),
        ({"downscale": 1.5}, "downscale"),
        ({"format": "ply"}, "format"),
    ):
        with pytest.raises(InputError, match=match):
            load_dataset(tmp_path, **kwargs)


def test_camera_extent() -> None:
    """extent = 1.1 × max distance of the centres from their mean."""
    cams = [
        Camera.from_c2w(np.eye(3), np.c_[np.eye(3), [x, 0, 0]], 4, 4, str(x)) for x in (0, 2, 4)
    ]
    assert camera_extent(cams) == pytest.approx(2.2)


@needs_scene
def test_png_reader_matches_pycolmap() -> None:
    """The tests' PNG decoder agrees with COLMAP's on an RGBA scene image."""
    import pycolmap

    path = SCENE / "train" / "r_007.png"
    ours = read_png(path)
    theirs = pycolmap.Bitmap.read(str(path), True).to_array()
    np.testing.assert_array_equal(ours[:, :, :3], theirs)
