"""Export a reconstruction as a physically based glTF 2.0 asset (``mesh.glb``, metallic-roughness).

The mesh is decimated (quadric error), given a UV atlas (xatlas), and textured by baking the
per-view maps the trainer renders (base colour, roughness, metallic) into the atlas; the
asset is turned so that the capture's up (:func:`up_direction`) is glTF's +Y.

Why bake from the views' maps and not from the Gaussians directly: the rendered maps are what
the user saw and what training optimised against the photos. A Gaussian is only ever judged
through the alpha-blended render it takes part in, so its own colour is not the surface's, and
querying the splats at a surface point would need a second, unchecked renderer. The rendered
depth also gives each view's visibility for free: a texel is painted only by the views whose
depth shows that texel's surface.

Conventions: cameras are pinhole ``K`` (3, 3) with a world-to-camera ``viewmat`` (4, 4), OpenCV
axes (x right, y down, z forward) and pixel centres at +0.5, so ``fx * x / z + cx - 0.5`` is the
0-based column of a pixel centre. Texture arrays have row 0 at the top and UVs follow trimesh
(v up): texel (row r, column c) is centred at ``u = (c + 0.5) / S, v = 1 - (r + 0.5) / S``;
trimesh flips v to glTF's convention when it writes the file.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Optional, Union

import fast_simplification
import numpy as np
import trimesh
import xatlas
from PIL import Image
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from .errors import InputError
from .workdir import write_atomic

__all__ = [
    "COLOR_CHANNELS",
    "TextureBaker",
    "export_glb",
    "prepare_mesh",
    "sample_texture",
    "up_direction",
    "upright_rotation",
    "write_glb",
]

#: Channels that hold colours: their texels no view saw take the mesh's interpolated vertex colour.
COLOR_CHANNELS = frozenset({"albedo", "color"})

#: Empty texels xatlas leaves between charts (its atlas comes out about ``texture_size`` a side):
#: bilinear taps at a chart's border then land on texels dilated from that chart, not from its
#: neighbour.
_PADDING = 2

#: Faces per xatlas mesh: its chart merging is superlinear in one mesh's charts, so the surface
#: is cut into compact pieces first (a bumpy 200k-face sphere: 578 s in one piece, 11 s in
#: eight); the cuts become seams.
_ATLAS_PIECE = 25_000

#: Candidate texels tested per rasterisation batch (bounds the temporaries to a few hundred MB).
_BATCH = 1 << 22

View = tuple[np.ndarray, np.ndarray, np.ndarray, Mapping[str, np.ndarray]]


def _vertex_colors(mesh: trimesh.Trimesh) -> Optional[np.ndarray]:
    """(V, 3) float vertex colours in [0, 1], or None when the mesh has none."""
    if mesh.visual.kind != "vertex":
        return None
    return mesh.visual.vertex_colors[:, :3] / 255.0


def _uv(mesh: trimesh.Trimesh) -> np.ndarray:
    """The (V, 2) UVs :func:`prepare_mesh` gives a mesh."""
    uv = mesh.vertex_attributes.get("uv")
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError("mesh: no per-vertex UVs; pass the mesh through gs2m.glb.prepare_mesh first")
    return np.asarray(uv, np.float64)


def _pieces(centers: np.ndarray, limit: int) -> list[np.ndarray]:
    """Face indices cut into spatially compact pieces of at most ``limit`` faces, halving each
    piece across the longest side of its bounding box."""
    todo, pieces = [np.arange(len(centers))], []
    while todo:
        faces = todo.pop()
        if len(faces) <= limit:
            pieces.append(faces)
            continue
        coord = centers[faces, np.argmax(np.ptp(centers[faces], axis=0))]
        order = np.argpartition(coord, len(faces) // 2)
        todo += [faces[order[:len(faces) // 2]], faces[order[len(faces) // 2:]]]
    return pieces


def _atlas(surface: trimesh.Trimesh, texture_size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """xatlas's atlas of ``surface``, charted piece by piece and packed together: for each new
    vertex its ``surface`` vertex (V,), the faces (F, 3) and the UVs (V, 2)."""
    atlas = xatlas.Atlas()
    owners = []
    for faces in _pieces(surface.triangles_center, _ATLAS_PIECE):
        owner, local = np.unique(surface.faces[faces], return_inverse=True)
        atlas.add_mesh(surface.vertices[owner].astype(np.float32), local.reshape(-1, 3).astype(np.uint32),
                       surface.vertex_normals[owner].astype(np.float32))
        owners.append(owner)
    pack = xatlas.PackOptions()
    pack.resolution, pack.padding = texture_size, _PADDING
    atlas.generate(pack_options=pack)
    vmaps, indices, uvs, offset = [], [], [], 0
    for i, owner in enumerate(owners):
        vmap, index, uv = atlas[i]
        vmaps.append(owner[vmap])
        indices.append(index.astype(np.int64) + offset)
        uvs.append(uv)
        offset += len(vmap)
    return np.concatenate(vmaps), np.concatenate(indices), np.concatenate(uvs).astype(np.float64)


def prepare_mesh(mesh: trimesh.Trimesh, max_faces: int = 200_000, texture_size: int = 1024) -> trimesh.Trimesh:
    """Decimate ``mesh`` to at most ``max_faces`` faces and give it a UV atlas.

    Decimation is fast_simplification's quadric edge collapse; each kept vertex takes the colour
    of its nearest original vertex. The atlas is xatlas's, charted in compact pieces of at most
    25,000 faces and packed for ``texture_size`` texels a side with a gutter of a few texels.

    Returns:
        a new mesh, its vertices split along the atlas seams, with per-vertex UVs in
        ``vertex_attributes["uv"]`` ((V, 2) in [0, 1], v up), the vertex normals of the unsplit
        surface (seams stay smooth-shaded) and ``mesh``'s vertex colours when it has them.
    """
    if max_faces < 1 or texture_size < 2:
        raise InputError(f"max_faces must be >= 1 and texture_size >= 2, got {max_faces} and {texture_size}")
    if len(mesh.faces) == 0:
        raise InputError("mesh: it has no faces")
    colors = _vertex_colors(mesh)
    vertices, faces = mesh.vertices, mesh.faces
    if len(faces) > max_faces:
        vertices, faces = fast_simplification.simplify(vertices, faces, target_count=max_faces)
        if colors is not None:
            colors = colors[cKDTree(mesh.vertices).query(vertices)[1]]
    surface = trimesh.Trimesh(vertices, faces, process=False)
    vmap, indices, uv = _atlas(surface, texture_size)
    return trimesh.Trimesh(surface.vertices[vmap], indices, vertex_normals=surface.vertex_normals[vmap],
                           vertex_colors=None if colors is None else colors[vmap],
                           vertex_attributes={"uv": uv}, process=False)


def _bilinear(x: np.ndarray, y: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices (N, 4) and weights (N, 4) of the bilinear taps at 0-based pixel coordinates
    (x, y), which must lie within [0, width - 1] x [0, height - 1]."""
    x0 = np.minimum(np.floor(x), width - 2).astype(np.intp)
    y0 = np.minimum(np.floor(y), height - 2).astype(np.intp)
    fx, fy = x - x0, y - y0
    index = (y0 * width + x0)[:, None] + np.array([0, 1, width, width + 1])
    weight = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=1)
    return index, weight


def sample_texture(texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an (H, W) or (H, W, C) texture at (N, 2) UVs (v up, clamped to the edge)."""
    h, w = texture.shape[:2]
    uv = np.asarray(uv, np.float64)
    x = np.clip(uv[:, 0] * w - 0.5, 0, w - 1)
    y = np.clip((1 - uv[:, 1]) * h - 0.5, 0, h - 1)
    index, weight = _bilinear(x, y, h, w)
    texels = texture.reshape(h * w, -1)[index]
    return np.einsum("nk,nkc->nc", weight, texels).reshape((len(uv),) + texture.shape[2:])


def _batches(count: np.ndarray, budget: int) -> Iterator[slice]:
    """Consecutive runs of triangles whose candidate counts sum to at most ``budget`` (or one triangle)."""
    ends = np.cumsum(count)
    start = 0
    while start < len(count):
        stop = max(start + 1, int(np.searchsorted(ends, ends[start] - count[start] + budget, side="right")))
        yield slice(start, stop)
        start = stop


def _rasterize(uv: np.ndarray, faces: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The texels whose centres lie in a UV triangle: flat texel index (T,), face (T,) and
    barycentric coordinates (T, 3).

    Each triangle's bounding box is enumerated, many triangles per batch, and every candidate
    texel centre is tested by its barycentric coordinates. A texel on an edge two triangles
    share goes to either: both give the same surface point.
    """
    pix = np.column_stack([uv[:, 0] * size - 0.5, (1 - uv[:, 1]) * size - 0.5])
    tri = pix[faces]
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, size - 1).astype(np.int64)
    extent = np.clip(np.floor(tri.max(axis=1)), 0, size - 1).astype(np.int64) - lo + 1
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    keep = np.flatnonzero((extent > 0).all(axis=1) & (np.abs(det) > 1e-12))  # drop UV-degenerate faces
    count = extent[keep, 0] * extent[keep, 1]
    face_of = np.full(size * size, -1, np.int64)
    bary_of = np.zeros((size * size, 3))
    for run in _batches(count, _BATCH):
        f, n = keep[run], count[run]
        rep = np.repeat(np.arange(len(f)), n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        f = f[rep]
        x = lo[f, 0] + local % extent[f, 0]
        y = lo[f, 1] + local // extent[f, 0]
        dx, dy = x - tri[f, 0, 0], y - tri[f, 0, 1]
        b1 = (dx * e2[f, 1] - dy * e2[f, 0]) / det[f]
        b2 = (e1[f, 0] * dy - e1[f, 1] * dx) / det[f]
        bary = np.column_stack([1 - b1 - b2, b1, b2])
        inside = (bary >= -1e-9).all(axis=1)
        texel = y[inside] * size + x[inside]
        face_of[texel], bary_of[texel] = f[inside], bary[inside]
    texel = np.flatnonzero(face_of >= 0)
    return texel, face_of[texel], bary_of[texel]


def _view_arrays(K: np.ndarray, viewmat: np.ndarray, depth: np.ndarray,
                 channels: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The view as float arrays (uint8 maps read as /255), its shapes checked."""
    K, viewmat, depth = np.asarray(K, np.float64), np.asarray(viewmat, np.float64), np.asarray(depth, np.float64)
    if K.shape != (3, 3) or viewmat.shape != (4, 4):
        raise InputError(f"view: expected K (3, 3) and viewmat (4, 4), got {K.shape} and {viewmat.shape}")
    if depth.ndim != 2 or min(depth.shape) < 2:
        raise InputError(f"view: expected an (H, W) depth map with H, W >= 2, got shape {depth.shape}")
    maps = {}
    for name, image in channels.items():
        image = np.asarray(image)
        if image.ndim not in (2, 3) or image.shape[:2] != depth.shape:
            raise InputError(f"view: channel {name!r} has shape {image.shape}; expected {depth.shape} or {depth.shape} + (C,), as the depth")
        maps[name] = image / 255.0 if image.dtype == np.uint8 else image.astype(np.float64)
    return K, viewmat, depth, maps


def _dilate(texel: np.ndarray, values: np.ndarray, size: int) -> np.ndarray:
    """A (size, size, C) image holding ``values`` at the flat indices ``texel`` and, everywhere
    else, the value of the nearest of those texels."""
    unknown = np.ones(size * size, bool)
    unknown[texel] = False
    image = np.zeros((size * size, values.shape[1]), np.float32)
    image[texel] = values
    rows, cols = distance_transform_edt(unknown.reshape(size, size), return_distances=False, return_indices=True)
    return image.reshape(size, size, -1)[rows, cols]


class TextureBaker:
    """Bakes per-view image maps into a mesh's UV atlas, one view at a time.

    Construction rasterises the atlas: every texel inside a chart gets its surface point and its
    face's geometric normal. :meth:`add_view` adds one view's maps to a running weighted sum, so
    memory is that of the textures whatever the number of views; :meth:`finish` normalises and
    fills what no view saw.

    A view paints a texel that is in front of the camera, inside the image and facing the
    camera, through the bilinear taps whose depth agrees with the texel's, ``|z - depth| <
    tol``: a tap on an occluder, or across a silhouette edge, is dropped, so neither bleeds in.
    ``tol = z * (rel_tol + pixel_tol / f)``. The mesh is the fusion of these depth maps, off
    them by about a voxel (about a pixel footprint, ``z / f``) plus the decimation error, and a
    tap one pixel away on a surface sloped at 60 degrees differs by 1.7 footprints: 2 footprints
    plus 1 % of the depth covers both and stays far below the gap between an occluder and what
    it hides. The weight is ``cos^2`` of the angle between the normal and the direction to the
    camera (a grazing view smears a texel over a sliver of pixels, so it counts little) times
    the share of the bilinear footprint that passed the depth test.

    Args:
        mesh: a mesh from :func:`prepare_mesh` (per-vertex UVs, faces wound outwards).
        size: the texture side in texels.
        rel_tol, pixel_tol: the depth tolerance above.
    """

    def __init__(self, mesh: trimesh.Trimesh, size: int = 1024, *, rel_tol: float = 0.01, pixel_tol: float = 2.0):
        if size < 2:
            raise InputError(f"size: expected at least 2 texels, got {size}")
        self.mesh, self.size = mesh, int(size)
        self._rel_tol, self._pixel_tol = float(rel_tol), float(pixel_tol)
        self._texel, self._face, self._bary = _rasterize(_uv(mesh), mesh.faces, self.size)
        if len(self._texel) == 0:
            raise InputError(f"mesh: no texel centre of a {self.size}^2 texture falls inside its UV charts")
        self._point = np.einsum("tk,tkd->td", self._bary, mesh.vertices[mesh.faces[self._face]])
        self._normal = mesh.face_normals[self._face]
        self._sum: dict[str, np.ndarray] = {}
        self._weight: dict[str, np.ndarray] = {}
        self._shape: dict[str, tuple[int, ...]] = {}

    def add_view(self, K: np.ndarray, viewmat: np.ndarray, depth: np.ndarray, channels: Mapping[str, np.ndarray]) -> int:
        """Add one view's maps; returns the number of texels it painted.

        Args:
            K: (3, 3) intrinsics.
            viewmat: (4, 4) world-to-camera transform, OpenCV axes.
            depth: (H, W) z-depth of the render; 0 (or NaN) where it has none.
            channels: name -> (H, W) or (H, W, C) map, float or uint8 (read as /255), the same
                shape after H, W in every view.
        """
        K, viewmat, depth, maps = _view_arrays(K, viewmat, depth, channels)
        rot, shift = viewmat[:3, :3], viewmat[:3, 3]
        to_eye = -rot.T @ shift - self._point
        cos = np.einsum("td,td->t", self._normal, to_eye) / np.linalg.norm(to_eye, axis=1)
        ids = np.flatnonzero(cos > 0)
        cam = self._point[ids] @ rot.T + shift
        z = cam[:, 2]
        pix = cam @ K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            x, y = pix[:, 0] / pix[:, 2] - 0.5, pix[:, 1] / pix[:, 2] - 0.5
        h, w = depth.shape
        inside = (z > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
        ids, z = ids[inside], z[inside]
        index, weight = _bilinear(x[inside], y[inside], h, w)
        tol = z * (self._rel_tol + self._pixel_tol / (0.5 * (K[0, 0] + K[1, 1])))
        weight *= np.abs(depth.ravel()[index] - z[:, None]) < tol[:, None]
        weight *= cos[ids, None] ** 2
        seen = weight.sum(axis=1) > 0
        ids, index, weight = ids[seen], index[seen], weight[seen]
        for name, image in maps.items():
            self._accumulate(name, image, ids, index, weight)
        return len(ids)

    def _accumulate(self, name: str, image: np.ndarray, ids: np.ndarray, index: np.ndarray, weight: np.ndarray) -> None:
        """Add the taps ``index`` of ``image``, weighted, to texels ``ids`` of channel ``name``."""
        tail = image.shape[2:]
        if name not in self._sum:
            self._sum[name] = np.zeros((len(self._texel), int(np.prod(tail))))
            self._weight[name] = np.zeros(len(self._texel))
            self._shape[name] = tail
        elif self._shape[name] != tail:
            raise InputError(f"view: channel {name!r} has shape (H, W) + {tail}, earlier views (H, W) + {self._shape[name]}")
        pixels = image.reshape(image.shape[0] * image.shape[1], -1)
        self._sum[name][ids] += np.einsum("nk,nkc->nc", weight, pixels[index])
        self._weight[name][ids] += weight.sum(axis=1)

    @property
    def utilization(self) -> float:
        """The share of the texture's texels that lie inside a chart."""
        return len(self._texel) / self.size**2

    def coverage(self, name: str) -> float:
        """The share of the chart texels that at least one view painted in channel ``name``."""
        return float(np.mean(self._weight[name] > 0))

    def finish(self) -> dict[str, np.ndarray]:
        """The textures, float32: (size, size) for (H, W) channels, else (size, size, C).

        Chart texels no view saw take the interpolated vertex colour in :data:`COLOR_CHANNELS`
        (when the mesh has vertex colours), else the value of the nearest texel, in 3D, that a
        view saw (the nearest in the atlas may lie on another part of the surface). Every texel
        outside the charts then takes its nearest chart texel's value (an unbounded dilation),
        so bilinear sampling and mip-maps at a seam never reach the background.
        """
        textures = {}
        for name, total in self._sum.items():
            weight = self._weight[name]
            seen = weight > 0
            if not seen.any():
                raise InputError(f"no view saw the mesh (channel {name!r}): check that the cameras look at it and that the depth maps hold it")
            values = np.zeros_like(total)
            values[seen] = total[seen] / weight[seen, None]
            if not seen.all():
                values[~seen] = self._unseen(name, values, seen)
            image = _dilate(self._texel, values, self.size)
            textures[name] = image.reshape((self.size, self.size) + self._shape[name])
        return textures

    def _unseen(self, name: str, values: np.ndarray, seen: np.ndarray) -> np.ndarray:
        """Values for the chart texels no view saw (see :meth:`finish`)."""
        hidden = ~seen
        colors = _vertex_colors(self.mesh)
        if name in COLOR_CHANNELS and colors is not None and values.shape[1] == 3:
            return np.einsum("tk,tkc->tc", self._bary[hidden], colors[self.mesh.faces[self._face[hidden]]])
        nearest = cKDTree(self._point[seen]).query(self._point[hidden])[1]
        return values[seen][nearest]


def _png(image: np.ndarray) -> Image.Image:
    return Image.fromarray(np.round(np.clip(image, 0.0, 1.0) * 255).astype(np.uint8))


def _material(base_color: np.ndarray, roughness: Optional[np.ndarray], metallic: Optional[np.ndarray]) -> trimesh.visual.material.PBRMaterial:
    """glTF's metallic-roughness material: the textures are multiplied by the factors, hence 1."""
    if base_color.ndim != 3 or base_color.shape[2] != 3:
        raise InputError(f"base_color: expected an (S, S, 3) texture, got shape {base_color.shape}")
    maps = [np.asarray(m, np.float64) for m in (roughness, metallic) if m is not None]
    if not maps:
        return trimesh.visual.material.PBRMaterial(baseColorTexture=_png(base_color), roughnessFactor=1.0, metallicFactor=0.0)
    shape = maps[0].shape
    if len(shape) != 2 or any(m.shape != shape for m in maps):
        raise InputError(f"roughness, metallic: expected (S, S) textures of one size, got {[m.shape for m in maps]}")
    rough = np.ones(shape) if roughness is None else np.asarray(roughness, np.float64)
    metal = np.zeros(shape) if metallic is None else np.asarray(metallic, np.float64)
    # glTF reads roughness from G and metallic from B; R (occlusion in packed ORM maps) is unused.
    packed = np.stack([np.ones(shape), rough, metal], axis=-1)
    return trimesh.visual.material.PBRMaterial(baseColorTexture=_png(base_color), metallicRoughnessTexture=_png(packed),
                                               roughnessFactor=1.0, metallicFactor=1.0)


def upright_rotation(up: Optional[np.ndarray]) -> np.ndarray:
    """The smallest rotation taking ``up`` to glTF's +Y (identity for None): the turn
    :func:`write_glb` gives the asset (its transpose brings the asset back into the mesh's frame)."""
    if up is None:
        return np.eye(3)
    up = np.asarray(up, np.float64)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
        raise InputError(f"up: expected a non-zero finite (3,) direction, got {up!r}")
    return trimesh.geometry.align_vectors(up, [0.0, 1.0, 0.0])[:3, :3]


def write_glb(mesh: trimesh.Trimesh, path: Union[str, Path], base_color: np.ndarray, roughness: Optional[np.ndarray] = None,
              metallic: Optional[np.ndarray] = None, up: Optional[np.ndarray] = None) -> Path:
    """Write ``mesh`` with a glTF 2.0 metallic-roughness material as binary glTF, atomically.

    Args:
        mesh: a mesh from :func:`prepare_mesh`, in the reconstruction's frame (the PLY's).
        path: the ``.glb`` to write, through a temporary file beside it that is then renamed.
        base_color: (S, S, 3) sRGB in [0, 1]: the ``baseColorTexture``.
        roughness, metallic: (S, S) in [0, 1] or None. Either makes a ``metallicRoughnessTexture``
            (roughness in G, metallic in B, R unused = 1) with the other constant (roughness 1,
            metallic 0); with neither the material is ``roughnessFactor`` 1, ``metallicFactor`` 0.
        up: the scene's up direction in the mesh's frame (see :func:`up_direction`); the asset is
            turned by the smallest rotation that makes it glTF's +Y. None: no rotation.

    The textures are stored as 8-bit PNGs, with the vertex normals and one texture coordinate set.

    Returns:
        the path written.
    """
    uv = _uv(mesh)
    material = _material(np.asarray(base_color, np.float64), roughness, metallic)
    turn = upright_rotation(up)
    asset = trimesh.Trimesh(mesh.vertices @ turn.T, mesh.faces, vertex_normals=mesh.vertex_normals @ turn.T,
                            visual=trimesh.visual.TextureVisuals(uv=uv, material=material), process=False)
    path = Path(path)
    write_atomic(path, trimesh.exchange.gltf.export_glb(asset, include_normals=True))
    return path


def up_direction(viewmats: Iterable[np.ndarray]) -> np.ndarray:
    """The capture's up direction in world coordinates, estimated from the cameras.

    Photos are taken with the camera held upright, so each image's up (OpenCV camera axes: -y;
    in world coordinates minus the second row of the world-to-camera rotation) points roughly
    along the world's up, and the tilts of cameras around an object cancel in the mean. Returns
    the normalised mean of those vectors. Captures only from straight above have no such up:
    pass one to :func:`write_glb` yourself.
    """
    rows = [-np.asarray(v, np.float64)[1, :3] for v in viewmats]
    mean = np.mean(rows, axis=0) if rows else np.zeros(3)
    norm = float(np.linalg.norm(mean))
    if not norm > 1e-9:
        raise InputError("up_direction: no cameras, or their up vectors cancel out; pass the up direction explicitly")
    return mean / norm


def _material_maps(channels: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The maps a view contributes: albedo, roughness and metallic, or only colour without materials."""
    names = ("albedo", "roughness", "metallic") if "albedo" in channels else ("color",)
    if names[0] not in channels:
        raise InputError(f"views: each view needs an 'albedo' or a 'color' (H, W, 3) map, got {sorted(channels)}")
    return {name: channels[name] for name in names if name in channels}


def export_glb(mesh: trimesh.Trimesh, path: Union[str, Path], views: Iterable[View], *, up: Optional[np.ndarray] = None,
               max_faces: int = 200_000, texture_size: int = 1024) -> dict:
    """Export ``mesh`` as a textured, physically based ``.glb``: :func:`prepare_mesh`, bake the
    views with :class:`TextureBaker`, :func:`write_glb`.

    Args:
        mesh: the reconstruction (``trimesh.Trimesh``, with vertex colours for the fill-in).
        path: the ``.glb`` to write (atomically).
        views: ``(K, viewmat, depth, channels)`` per view (see :meth:`TextureBaker.add_view`),
            consumed one at a time. ``channels`` holds ``"albedo"`` (H, W, 3) and, when learned,
            ``"roughness"`` and ``"metallic"`` (H, W); without materials ``"color"`` (H, W, 3)
            is the base colour (roughness 1, metallic 0). Other maps are ignored. Colours are
            stored as given, as sRGB: gs2m's shading is compared with the sRGB photos directly.
        up: world up, e.g. ``up_direction(viewmats)``; it becomes glTF's +Y. None: no rotation.
        max_faces: decimation target.
        texture_size: the side of every texture in texels, which caps the textures' detail
            and size (the default 1024 is 3 MB of RGB per map once decoded, which web viewers
            load quickly).

    Returns:
        dict: ``faces``, ``vertices``, ``texture_size``, ``views``, ``channels`` (the baked maps),
        ``texels_covered`` (share of the base colour's chart texels some view painted),
        ``vertex_color_error`` (mean absolute difference between the base colour texture at the
        vertices and the vertex colours; None without them), ``atlas_utilization`` (share of
        the texels inside a chart) and ``prepare_s``, ``bake_s``, ``write_s`` (seconds).
    """
    start = time.perf_counter()
    prepared = prepare_mesh(mesh, max_faces, texture_size)
    prepared_at = time.perf_counter()
    baker = TextureBaker(prepared, texture_size)
    count = 0
    for K, viewmat, depth, channels in views:
        baker.add_view(K, viewmat, depth, _material_maps(channels))
        count += 1
    if count == 0:
        raise InputError("views: no view was given")
    textures = baker.finish()
    base = "albedo" if "albedo" in textures else "color"
    baked_at = time.perf_counter()
    write_glb(prepared, path, textures[base], textures.get("roughness"), textures.get("metallic"), up)
    written_at = time.perf_counter()
    colors = _vertex_colors(prepared)
    error = None if colors is None else float(np.abs(sample_texture(textures[base], _uv(prepared)) - colors).mean())
    return {"faces": len(prepared.faces), "vertices": len(prepared.vertices), "texture_size": texture_size, "views": count,
            "channels": sorted(textures), "texels_covered": baker.coverage(base), "vertex_color_error": error,
            "atlas_utilization": baker.utilization, "prepare_s": prepared_at - start, "bake_s": baked_at - prepared_at,
            "write_s": written_at - baked_at}
