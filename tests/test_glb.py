"""gs2m.glb: the PBR ``.glb`` export (decimation, UV atlas, baking the views' maps, the writer).

The scene is two analytic spheres side by side, A at -x and B at +x (raised, so the scene has a
top), seen by 18 cameras around them (world +Z up) whose depth and material maps come from a
numpy ray caster. The colour is a smooth field of the surface point, so a texel baked from the
wrong place shows.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
import pygltflib
import pytest
import trimesh
from PIL import Image
from scipy.spatial.transform import Rotation

import gs2m.glb
from gs2m.errors import InputError
from gs2m.glb import TextureBaker, export_glb, prepare_mesh, sample_texture, up_direction, write_glb

CENTERS = np.array([[-0.6, 0.0, 0.0], [0.6, 0.0, 0.2]])
RADIUS = 0.5
ROUGHNESS = np.array([0.9, 0.1])  # A rough, B glossy
METALLIC = np.array([0.0, 1.0])  # A dielectric, B metal
PIXELS, FOCAL = 96, 110.0


def _color(points: np.ndarray) -> np.ndarray:
    return 0.5 + 0.35 * np.sin(3.0 * points + np.array([0.0, 2.0, 4.0]))


def _look_at(eye: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K and a world-to-camera viewmat (OpenCV axes) looking at the origin, world +Z up."""
    forward = -eye / np.linalg.norm(eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    rot = np.stack([right, np.cross(forward, right), forward])
    viewmat = np.eye(4)
    viewmat[:3, :3], viewmat[:3, 3] = rot, -rot @ eye
    return np.array([[FOCAL, 0, PIXELS / 2], [0, FOCAL, PIXELS / 2], [0, 0, 1.0]]), viewmat


def _render(K: np.ndarray, viewmat: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Z-depth (0 = background) and albedo, roughness and metallic maps of the spheres, ray cast."""
    px, py = np.meshgrid(np.arange(PIXELS) + 0.5, np.arange(PIXELS) + 0.5)
    rays = np.stack([(px - K[0, 2]) / K[0, 0], (py - K[1, 2]) / K[1, 1], np.ones_like(px)], -1) @ viewmat[:3, :3]
    eye = -viewmat[:3, :3].T @ viewmat[:3, 3]
    depth, which = np.full((PIXELS, PIXELS), np.inf), np.full((PIXELS, PIXELS), -1)
    for i, center in enumerate(CENTERS):
        oc = eye - center
        a, b, c = (rays * rays).sum(-1), 2 * rays @ oc, oc @ oc - RADIUS**2
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)  # the ray's camera z is 1, so t is z-depth
        hit = (disc >= 0) & (t > 0) & (t < depth)
        depth[hit], which[hit] = t[hit], i
    hit = which >= 0
    points = eye + np.where(hit, depth, 0.0)[..., None] * rays
    maps = {"albedo": np.where(hit[..., None], _color(points), 0.0),
            "roughness": np.where(hit, ROUGHNESS[which], 0.0), "metallic": np.where(hit, METALLIC[which], 0.0)}
    return np.where(hit, depth, 0.0), maps


def _cameras() -> list[tuple[np.ndarray, np.ndarray]]:
    """Six azimuths (0 = +x) at elevations -45, 0 and 45 degrees, 3.2 from the origin."""
    out = []
    for elevation in np.radians([-45.0, 0.0, 45.0]):
        for azimuth in np.radians(np.arange(0.0, 360.0, 60.0)):
            eye = 3.2 * np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
            out.append(_look_at(eye))
    return out


def _spheres(subdivisions: int = 3) -> trimesh.Trimesh:
    parts = []
    for center in CENTERS:
        part = trimesh.creation.icosphere(subdivisions, radius=RADIUS)
        part.apply_translation(center)
        parts.append(part)
    mesh = trimesh.util.concatenate(parts)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.round(_color(mesh.vertices) * 255).astype(np.uint8))
    return mesh


@pytest.fixture(scope="module")
def views() -> list:
    return [(K, viewmat, *_render(K, viewmat)) for K, viewmat in _cameras()]


@pytest.fixture(scope="module")
def exported(views, tmp_path_factory) -> tuple:
    path = tmp_path_factory.mktemp("glb") / "mesh.glb"
    stats = export_glb(_spheres(), path, views, texture_size=256)
    return path, stats


def _read(path) -> dict:
    """Positions, normals, glTF texcoords (v down) and the decoded images of a one-mesh .glb."""
    gltf = pygltflib.GLTF2().load_binary(str(path))
    blob = gltf.binary_blob()

    def accessor(index: int) -> np.ndarray:
        acc = gltf.accessors[index]
        view = gltf.bufferViews[acc.bufferView]
        dtype = {5126: np.float32, 5125: np.uint32, 5123: np.uint16}[acc.componentType]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3}[acc.type]
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset + (acc.byteOffset or 0))
        return data.reshape(acc.count, width)

    prim = gltf.meshes[0].primitives[0]
    images = []
    for image in gltf.images:
        view = gltf.bufferViews[image.bufferView]
        png = blob[view.byteOffset:view.byteOffset + view.byteLength]
        images.append(np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.float64) / 255)
    return {"gltf": gltf, "positions": accessor(prim.attributes.POSITION), "normals": accessor(prim.attributes.NORMAL),
            "uv": accessor(prim.attributes.TEXCOORD_0), "images": images}


def _texture(asset: dict, which: str) -> np.ndarray:
    pbr = asset["gltf"].materials[0].pbrMetallicRoughness
    texture = getattr(pbr, which)
    return asset["images"][asset["gltf"].textures[texture.index].source]


def _at_vertices(image: np.ndarray, gltf_uv: np.ndarray) -> np.ndarray:
    """The image at glTF texcoords (v down, image row 0 at v = 0): the spec's convention, not trimesh's."""
    return sample_texture(image, np.column_stack([gltf_uv[:, 0], 1 - gltf_uv[:, 1]]))


def _on_a(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points - CENTERS[0], axis=1) < np.linalg.norm(points - CENTERS[1], axis=1)


def test_glb_loads_with_one_pbr_material(exported):
    path, stats = exported
    scene = trimesh.load(path)
    (mesh,) = scene.geometry.values()
    assert isinstance(mesh.visual.material, trimesh.visual.material.PBRMaterial)
    assert mesh.visual.material.baseColorTexture is not None and mesh.visual.material.metallicRoughnessTexture is not None
    assert pygltflib.GLTF2().load(str(path)).materials
    asset = _read(path)
    gltf = asset["gltf"]
    assert len(gltf.materials) == 1 and len(gltf.meshes) == 1
    pbr = gltf.materials[0].pbrMetallicRoughness
    assert pbr.baseColorTexture is not None and pbr.metallicRoughnessTexture is not None
    assert gltf.textures[pbr.baseColorTexture.index].source != gltf.textures[pbr.metallicRoughnessTexture.index].source
    assert pbr.roughnessFactor == 1.0 and pbr.metallicFactor == 1.0  # the textures hold the values
    assert all(image.shape == (256, 256, 3) for image in asset["images"])
    assert asset["uv"].min() >= 0.0 and asset["uv"].max() <= 1.0
    assert len(asset["positions"]) == len(asset["normals"]) == len(asset["uv"])
    assert gltf.meshes[0].primitives[0].attributes.COLOR_0 is None  # vertex colours would tint the texture
    assert stats["faces"] == 2 * 1280 and stats["texture_size"] == 256 and stats["views"] == 18
    assert stats["channels"] == ["albedo", "metallic", "roughness"]


def test_textures_vary(exported):
    asset = _read(exported[0])
    assert _texture(asset, "baseColorTexture").std(axis=(0, 1)).min() > 0.05
    assert _texture(asset, "metallicRoughnessTexture")[..., 1:].std(axis=(0, 1)).min() > 0.2


def test_base_color_matches_the_surface_color(exported):
    path, stats = exported
    asset = _read(path)
    baked = _at_vertices(_texture(asset, "baseColorTexture"), asset["uv"])
    # Sampled through the file's own UVs and images, so a flipped v or an image stored upside
    # down fails; 0.01 is 2.5 of 255 levels (the bake measures about 0.0015).
    assert np.abs(baked - _color(asset["positions"])).mean() < 0.01
    assert stats["vertex_color_error"] < 0.01
    assert stats["texels_covered"] > 0.95


def test_roughness_and_metallic_separate_the_spheres(exported):
    asset = _read(exported[0])
    packed = _at_vertices(_texture(asset, "metallicRoughnessTexture"), asset["uv"])
    on_a = _on_a(asset["positions"])
    assert np.allclose(packed[:, 0], 1.0)  # R unused
    assert packed[on_a, 1].min() > 0.7 and packed[~on_a, 1].max() < 0.3  # roughness in G
    assert packed[on_a, 2].max() < 0.3 and packed[~on_a, 2].min() > 0.7  # metallic in B


def test_occluded_texels_are_not_painted(views):
    # From the camera on -x, A hides B's -x side. Without the depth test that view, facing it
    # head-on, would paint A's roughness there.
    mesh = prepare_mesh(_spheres(), texture_size=128)
    facing = (mesh.vertex_normals[:, 0] < -0.8) & ~_on_a(mesh.vertices)
    assert facing.sum() > 10
    baked = {}
    for label, rel_tol in (("depth test", 0.01), ("none", np.inf)):
        baker = TextureBaker(mesh, 128, rel_tol=rel_tol)
        for K, viewmat, depth, maps in views:
            baker.add_view(K, viewmat, depth, {"roughness": maps["roughness"]})
        baked[label] = sample_texture(baker.finish()["roughness"], mesh.vertex_attributes["uv"])[facing]
    assert np.abs(baked["depth test"] - ROUGHNESS[1]).max() < 0.05
    assert np.abs(baked["none"] - ROUGHNESS[1]).mean() > 0.15  # the check above would fail without it


def test_views_project_with_pixel_centres_at_half(views):
    # Baking each pixel's own (column, row) gives back where the surface projects, since
    # bilinear sampling reproduces a linear map: column = fx x / z + cx - 0.5.
    mesh = prepare_mesh(_spheres(), texture_size=256)
    K, viewmat, depth, _ = views[7]
    cols, rows = np.meshgrid(np.arange(PIXELS, dtype=np.float64), np.arange(PIXELS, dtype=np.float64))
    baker = TextureBaker(mesh, 256)
    baker.add_view(K, viewmat, depth, {"pixel": np.stack([cols, rows], -1)})
    baked = sample_texture(baker.finish()["pixel"], mesh.vertex_attributes["uv"])
    cam = mesh.vertices @ viewmat[:3, :3].T + viewmat[:3, 3]
    expected = cam[:, :2] / cam[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2] - 0.5
    eye = -viewmat[:3, :3].T @ viewmat[:3, 3]
    to_eye = (eye - mesh.vertices) / np.linalg.norm(eye - mesh.vertices, axis=1, keepdims=True)
    pixel = np.clip(np.round(expected).astype(int), 0, PIXELS - 1)
    visible = (np.einsum("vd,vd->v", mesh.vertex_normals, to_eye) > 0.5) & (np.abs(depth[pixel[:, 1], pixel[:, 0]] - cam[:, 2]) < 0.05)
    assert visible.sum() > 200
    # Per axis, in pixels; off by 0.5 with the centres at integers.
    assert np.median(np.abs(baked[visible] - expected[visible]), axis=0).max() < 0.05


def test_texels_no_view_saw_are_filled(views):
    # Only the upper cameras: the spheres' undersides are never seen.
    mesh = prepare_mesh(_spheres(), texture_size=128)
    baker = TextureBaker(mesh, 128)
    for K, viewmat, depth, maps in views[12:]:
        baker.add_view(K, viewmat, depth, maps)
    textures = baker.finish()
    assert baker.coverage("albedo") < 0.9
    uv, under = mesh.vertex_attributes["uv"], mesh.vertex_normals[:, 2] < -0.8
    colors = mesh.visual.vertex_colors[:, :3] / 255
    assert np.abs(sample_texture(textures["albedo"], uv)[under] - colors[under]).mean() < 0.01  # the vertex colours
    rough, on_a = sample_texture(textures["roughness"], uv), _on_a(mesh.vertices)
    assert rough[on_a].min() > 0.7 and rough[~on_a].max() < 0.3  # the nearest seen texel is on the same sphere


def test_up_direction_of_the_cameras():
    viewmats = [viewmat for _, viewmat in _cameras()]
    assert np.allclose(up_direction(viewmats), [0.0, 0.0, 1.0], atol=1e-9)
    turn = Rotation.from_euler("xyz", [30.0, -50.0, 100.0], degrees=True).as_matrix()
    inverse = np.eye(4)
    inverse[:3, :3] = turn.T
    assert np.allclose(up_direction([viewmat @ inverse for viewmat in viewmats]), turn @ [0.0, 0.0, 1.0], atol=1e-9)
    with pytest.raises(InputError):
        up_direction([])


def test_up_becomes_gltf_y(tmp_path):
    turn = Rotation.from_euler("xyz", [30.0, -50.0, 100.0], degrees=True).as_matrix()
    mesh = _spheres(2)
    mesh.vertices = mesh.vertices @ turn.T  # a capture whose world up is turn @ z
    prepared = prepare_mesh(mesh, texture_size=64)
    write_glb(prepared, tmp_path / "mesh.glb", np.full((64, 64, 3), 0.5), up=turn @ [0.0, 0.0, 1.0])
    asset = _read(tmp_path / "mesh.glb")
    world, stored = prepared.vertices, asset["positions"].astype(np.float64)
    frame = np.linalg.lstsq(world, stored, rcond=None)[0].T  # stored = frame @ world
    assert np.allclose(frame @ frame.T, np.eye(3), atol=1e-5) and np.linalg.det(frame) > 0  # a proper rotation
    assert np.allclose(frame @ turn @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0], atol=1e-5)
    # The raised sphere B is on top: glTF y spans the scene's original heights.
    assert np.allclose([stored[:, 1].min(), stored[:, 1].max()], [-RADIUS, CENTERS[1, 2] + RADIUS], atol=1e-3)
    assert np.allclose(asset["normals"], prepared.vertex_normals @ frame.T, atol=1e-5)


@pytest.mark.parametrize("piece", [None, 700])
def test_decimation_keeps_colors_and_the_atlas_is_valid(piece, monkeypatch):
    if piece is not None:  # chart the surface in several pieces, as large meshes are
        monkeypatch.setattr(gs2m.glb, "_ATLAS_PIECE", piece)
    mesh = trimesh.creation.icosphere(5, radius=RADIUS)  # 20480 faces
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.round(_color(mesh.vertices) * 255).astype(np.uint8))
    prepared = prepare_mesh(mesh, max_faces=3000, texture_size=256)
    assert 2500 <= len(prepared.faces) <= 3000
    assert np.abs(np.linalg.norm(prepared.vertices, axis=1) - RADIUS).max() < 0.01
    colors = prepared.visual.vertex_colors[:, :3] / 255
    assert np.abs(colors - _color(prepared.vertices)).mean() < 0.02
    welded = trimesh.Trimesh(prepared.vertices, prepared.faces)  # merges the copies made at the seams
    assert welded.is_watertight and len(welded.faces) == len(prepared.faces)
    uv = prepared.vertex_attributes["uv"]
    assert uv.shape == (len(prepared.vertices), 2) and np.isfinite(uv).all() and uv.min() >= 0 and uv.max() <= 1
    # Charts must not overlap: the texels the baker finds inside them match the charts' total area.
    corners = uv[prepared.faces]
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    baker = TextureBaker(prepared, 256)
    assert 0.3 < baker.utilization and baker.utilization == pytest.approx(area, rel=0.03)


def test_color_only_views_make_a_rough_dielectric(views, tmp_path):
    path = tmp_path / "mesh.glb"
    stats = export_glb(_spheres(2), path, [(K, vm, d, {"color": maps["albedo"]}) for K, vm, d, maps in views],
                       texture_size=128)
    pbr = _read(path)["gltf"].materials[0].pbrMetallicRoughness
    assert pbr.baseColorTexture is not None and pbr.metallicRoughnessTexture is None
    assert pbr.roughnessFactor == 1.0 and pbr.metallicFactor == 0.0
    assert stats["channels"] == ["color"] and stats["vertex_color_error"] < 0.01


def test_write_is_atomic(tmp_path, monkeypatch):
    prepared = prepare_mesh(_spheres(1), texture_size=32)
    path = tmp_path / "mesh.glb"
    write_glb(prepared, path, np.full((32, 32, 3), 0.2))
    before = path.read_bytes()
    renames = []

    def replace(src, dst):
        # At the rename the old file is still whole and the new one complete beside it.
        assert Path(dst) == path and Path(src).parent == tmp_path and path.read_bytes() == before
        assert _read(src)["gltf"].materials[0].pbrMetallicRoughness.metallicRoughnessTexture is not None
        renames.append(src)
        real_replace(src, dst)

    real_replace = os.replace
    monkeypatch.setattr(os, "replace", replace)
    write_glb(prepared, path, np.full((32, 32, 3), 0.8), roughness=np.full((32, 32), 0.5))
    assert len(renames) == 1 and [p.name for p in tmp_path.iterdir()] == ["mesh.glb"]  # no temporary file left
    after = path.read_bytes()
    with pytest.raises(InputError):
        write_glb(prepared, path, np.zeros((32, 32)))  # a bad texture fails before the file is touched
    assert path.read_bytes() == after and len(renames) == 1
