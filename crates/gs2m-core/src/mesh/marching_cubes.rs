//! Marching cubes over TSDF chunks, with vertices shared across chunk seams by global edge id.
//!
//! **Cells and corners.** Cell corners are voxel centres (see [`super::volume`]). Corner and edge
//! numbering is Lorensen–Cline's / Bourke's ([`CORNERS`], [`EDGES`]). A corner is *inside* when its
//! TSDF is `< 0` (iso-level 0), which sets its bit in the case index. A cell emits triangles only if
//! all 8 corners have `weight > 0`: a cell touching an unobserved voxel emits nothing.
//!
//! **Tables.** The 256-entry edge table and triangle table are generated once (see [`tables`]) from
//! one rule applied per cube face: walking the face's corners counter-clockwise seen from outside,
//! each crossing edge where the walk goes outside→inside is joined to the *next* crossing edge. On
//! an ambiguous face (inside corners diagonal) this separates the inside corners, which is the
//! choice of the classic table's basic cases (e.g. case 5 gives two triangles). Because the choice
//! depends only on the face's four corner signs, the two cells sharing a face always cut it the
//! same way, and each contour loop is fan-triangulated from a vertex whose diagonals never lie in
//! a cube face, so no mesh edge is shared by more than two triangles: the mesh is watertight
//! wherever all cells are observed. Triangles wind counter-clockwise seen from free space, so
//! their normals point toward positive TSDF.
//!
//! **Vertices** lie on cell edges crossing the iso-level, at `t = v₀ / (v₀ − v₁)` from the lower
//! corner (clamped to `[1e-4, 1 − 1e-4]` so no two vertices coincide), with colour interpolated
//! alike. Each is keyed by its *global edge id* `3 · linear_index(lower corner) + axis`, so the
//! cells of different chunks that share an edge produce the same key, and [`MeshBuilder`] merges
//! them into one indexed mesh. The merged vertex order is by edge id and the face order by cell
//! index, so the mesh does not depend on chunking or thread scheduling.
//!
//! **Normals** are area-weighted sums of face normals, computed after the merge. Chosen over the
//! TSDF gradient because they need no voxels beyond the chunk's one-layer overlap (a gradient at
//! a seam vertex would need a second halo layer, or would differ between chunks), and they agree
//! with the triangles that are actually written.

use std::sync::OnceLock;

use rayon::prelude::*;

use super::{invalid, Mesh, TsdfChunk, VolumeSpec};
use crate::error::{Error, Result};

/// Cube corner offsets `(x, y, z)`, Lorensen–Cline / Bourke numbering.
pub const CORNERS: [[usize; 3]; 8] =
    [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]];

/// Cube edges as pairs of corner numbers, Lorensen–Cline / Bourke numbering.
pub const EDGES: [[usize; 2]; 12] =
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]];

/// Cube faces as corner cycles, counter-clockwise seen from outside the cube.
const FACES: [[usize; 4]; 6] = [
    [0, 3, 2, 1], // z = 0
    [4, 5, 6, 7], // z = 1
    [0, 1, 5, 4], // y = 0
    [3, 7, 6, 2], // y = 1
    [0, 4, 7, 3], // x = 0
    [1, 2, 6, 5], // x = 1
];

/// Case bits of corners 0, 3, 4, 7 (the x = 0 side) from a column code's sign bits
/// (bit 0: (y, z), bit 1: (y+1, z), bit 2: (y, z+1), bit 3: (y+1, z+1)).
const LOW_CORNERS: [u8; 16] = column_table([0, 3, 4, 7]);
/// Case bits of corners 1, 2, 5, 6 (the x = 1 side), as [`LOW_CORNERS`].
const HIGH_CORNERS: [u8; 16] = column_table([1, 2, 5, 6]);

const fn column_table(corners: [usize; 4]) -> [u8; 16] {
    let mut t = [0u8; 16];
    let mut code = 0;
    while code < 16 {
        let mut b = 0;
        while b < 4 {
            if code & (1 << b) != 0 {
                t[code] |= 1 << corners[b];
            }
            b += 1;
        }
        code += 1;
    }
    t
}

/// Smallest and largest interpolation parameter along an edge.
const T_EPS: f32 = 1e-4;

/// The marching-cubes lookup tables.
#[derive(Clone, Debug)]
pub struct Tables {
    /// For each case, bit `e` set when edge `e` crosses the iso-level.
    pub edge: [u16; 256],
    /// For each case, its triangles as triples of edge numbers (outward = toward positive TSDF).
    pub triangles: Vec<Vec<[u8; 3]>>,
}

/// The tables, generated on first use (see the module docs for the rule).
pub fn tables() -> &'static Tables {
    static TABLES: OnceLock<Tables> = OnceLock::new();
    TABLES.get_or_init(generate_tables)
}

fn edge_between(a: usize, b: usize) -> usize {
    EDGES.iter().position(|&[p, q]| (p == a && q == b) || (p == b && q == a)).unwrap_or(usize::MAX)
}

/// The two faces (indices into `FACES`) that contain edge `e`.
fn edge_faces(e: usize) -> [usize; 2] {
    let [a, b] = EDGES[e];
    let mut out = [usize::MAX; 2];
    let mut n = 0;
    for (fi, f) in FACES.iter().enumerate() {
        if f.contains(&a) && f.contains(&b) && n < 2 {
            out[n] = fi;
            n += 1;
        }
    }
    out
}

fn share_face(e1: usize, e2: usize) -> bool {
    let f1 = edge_faces(e1);
    let f2 = edge_faces(e2);
    f1.iter().any(|f| f2.contains(f))
}

fn generate_tables() -> Tables {
    let mut edge = [0u16; 256];
    let mut triangles = Vec::with_capacity(256);
    for (case, case_edges) in edge.iter_mut().enumerate() {
        let inside = |c: usize| case & (1 << c) != 0;
        // next[e]: the crossing edge that follows e on the contour.
        let mut next = [usize::MAX; 12];
        for face in FACES.iter() {
            for k in 0..4 {
                let (a, b) = (face[k], face[(k + 1) % 4]);
                if inside(a) || !inside(b) {
                    continue;
                }
                for j in 1..4 {
                    let (c, d) = (face[(k + j) % 4], face[(k + j + 1) % 4]);
                    if inside(c) != inside(d) {
                        next[edge_between(a, b)] = edge_between(c, d);
                        break;
                    }
                }
            }
        }
        let mut tris = Vec::new();
        let mut visited = [false; 12];
        for start in 0..12 {
            if next[start] == usize::MAX || visited[start] {
                continue;
            }
            let mut lp = Vec::new();
            let mut e = start;
            while e < 12 && !visited[e] {
                visited[e] = true;
                lp.push(e);
                e = next[e];
            }
            for &e in &lp {
                *case_edges |= 1 << e;
            }
            let n = lp.len();
            // Fan from a vertex none of whose diagonals lies in a cube face.
            let s =
                (0..n).find(|&s| (2..n.saturating_sub(1)).all(|i| !share_face(lp[s], lp[(s + i) % n]))).unwrap_or(0);
            for i in 1..n.saturating_sub(1) {
                tris.push([lp[s] as u8, lp[(s + i) % n] as u8, lp[(s + i + 1) % n] as u8]);
            }
        }
        triangles.push(tris);
    }
    Tables { edge, triangles }
}

/// A vertex on a cell edge, keyed by its global edge id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeVertex {
    /// `3 · linear_index(lower corner) + axis`.
    pub edge: u64,
    /// World position.
    pub position: [f32; 3],
    /// Interpolated colour, linear RGB in `[0, 1]`.
    pub color: [f32; 3],
}

/// A triangle of one cell, its corners given as global edge ids.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellTriangle {
    /// Global linear index of the cell (of its corner 0), which orders the merged faces.
    pub cell: u64,
    /// The three vertices' global edge ids, counter-clockwise seen from free space.
    pub edges: [u64; 3],
}

/// The marching-cubes output of one chunk, before merging (vertices may repeat across chunks).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChunkSurface {
    /// Edge vertices (each edge once per chunk).
    pub vertices: Vec<EdgeVertex>,
    /// Triangles in cell order.
    pub triangles: Vec<CellTriangle>,
    /// Voxels with weight > 0 in the chunk.
    pub observed_voxels: u64,
    /// Observed voxels with TSDF < 0.
    pub negative_voxels: u64,
    /// The volume the chunk belongs to (for the diagnostics of an empty result).
    pub spec: Option<VolumeSpec>,
}

/// Runs marching cubes over every cell of `chunk` (parallel over z-slabs).
///
/// A chunk whose observed voxels are all of one sign is skipped without visiting its cells.
pub fn extract_chunk(chunk: &TsdfChunk) -> Result<ChunkSurface> {
    chunk.validate()?;
    let (observed, negative) = chunk
        .tsdf
        .par_iter()
        .zip(chunk.weight.par_iter())
        .filter(|(_, &w)| w > 0.0)
        .map(|(&t, _)| (1u64, u64::from(t < 0.0)))
        .reduce(|| (0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
    let mut out = ChunkSurface {
        observed_voxels: observed,
        negative_voxels: negative,
        spec: Some(chunk.spec),
        ..ChunkSurface::default()
    };
    if negative == 0 || negative == observed {
        return Ok(out);
    }
    let tables = tables();
    let [nx, ny, nz] = chunk.dims;
    let slabs: Vec<(Vec<EdgeVertex>, Vec<CellTriangle>)> =
        (0..nz - 1).into_par_iter().map(|z| extract_slab(chunk, tables, z, nx, ny)).collect();
    for (v, t) in slabs {
        out.vertices.extend(v);
        out.triangles.extend(t);
    }
    Ok(out)
}

/// Per edge: the corner at its lower end and the axis it runs along.
fn edge_lower_and_axis(e: usize) -> (usize, usize) {
    let [a, b] = EDGES[e];
    let (ca, cb) = (CORNERS[a], CORNERS[b]);
    let axis = (0..3).find(|&i| ca[i] != cb[i]).unwrap_or(0);
    if ca[axis] < cb[axis] {
        (a, axis)
    } else {
        (b, axis)
    }
}

fn extract_slab(
    chunk: &TsdfChunk,
    tables: &Tables,
    z: usize,
    nx: usize,
    ny: usize,
) -> (Vec<EdgeVertex>, Vec<CellTriangle>) {
    let spec = chunk.spec;
    let mut verts = Vec::new();
    let mut tris = Vec::new();
    let lower: [(usize, usize); 12] = std::array::from_fn(edge_lower_and_axis);
    let upper_of = |e: usize| -> usize {
        let [a, b] = EDGES[e];
        if lower[e].0 == a {
            b
        } else {
            a
        }
    };
    let (gx, gy) = (spec.dims[0] as u64, spec.dims[1] as u64);
    // Per voxel column x of the 2×2 rows (y, z), (y+1, z), (y, z+1), (y+1, z+1): bits 0–3 are
    // "TSDF < 0" of the four voxels, bit 4 is "all four observed". A cell is columns x and x+1.
    let mut codes = vec![0u8; nx];
    for y in 0..ny - 1 {
        let rows =
            [chunk.index(0, y, z), chunk.index(0, y + 1, z), chunk.index(0, y, z + 1), chunk.index(0, y + 1, z + 1)];
        let mut any_surface = false;
        let mut first = None;
        for (x, code) in codes.iter_mut().enumerate() {
            let mut c = 16u8;
            for (b, &r) in rows.iter().enumerate() {
                let i = r + x;
                let observed = chunk.weight[i] > 0.0; // false for NaN too
                if !observed {
                    c &= !16;
                }
                if chunk.tsdf[i] < 0.0 {
                    c |= 1 << b;
                }
            }
            *code = c;
            if c & 16 != 0 {
                let signs = c & 15;
                any_surface |= *first.get_or_insert(signs) != signs || (signs != 0 && signs != 15);
            }
        }
        if !any_surface {
            continue;
        }
        for x in 0..nx - 1 {
            let (a, b) = (codes[x], codes[x + 1]);
            if a & b & 16 == 0 {
                continue;
            }
            let case = usize::from(LOW_CORNERS[usize::from(a & 15)] | HIGH_CORNERS[usize::from(b & 15)]);
            let mask = tables.edge[case];
            if mask == 0 {
                continue;
            }
            let mut idx = [0usize; 8];
            for (c, off) in CORNERS.iter().enumerate() {
                idx[c] = chunk.index(x + off[0], y + off[1], z + off[2]);
            }
            let g = [chunk.offset[0] + x, chunk.offset[1] + y, chunk.offset[2] + z];
            let cell = g[0] as u64 + gx * (g[1] as u64 + gy * g[2] as u64);
            let mut ids = [0u64; 12];
            for e in 0..12 {
                if mask & (1 << e) == 0 {
                    continue;
                }
                let (lo, axis) = lower[e];
                let hi = upper_of(e);
                let lg = [g[0] + CORNERS[lo][0], g[1] + CORNERS[lo][1], g[2] + CORNERS[lo][2]];
                let id = 3 * spec.linear_index(lg) + axis as u64;
                ids[e] = id;
                let (v0, v1) = (chunk.tsdf[idx[lo]], chunk.tsdf[idx[hi]]);
                let t = (v0 / (v0 - v1)).clamp(T_EPS, 1.0 - T_EPS);
                let mut p = spec.voxel_center(lg);
                p[axis] += f64::from(t) * spec.voxel_size;
                let (c0, c1) = (chunk.color[idx[lo]], chunk.color[idx[hi]]);
                verts.push(EdgeVertex {
                    edge: id,
                    position: p.map(|q| q as f32),
                    color: std::array::from_fn(|i| c0[i] + t * (c1[i] - c0[i])),
                });
            }
            for tri in &tables.triangles[case] {
                tris.push(CellTriangle {
                    cell,
                    edges: [ids[tri[0] as usize], ids[tri[1] as usize], ids[tri[2] as usize]],
                });
            }
        }
    }
    // Each edge is met by up to four cells of the slab; keep one record per edge (all records
    // of an edge are identical) so the merge sorts fewer.
    verts.sort_unstable_by_key(|v| v.edge);
    verts.dedup_by_key(|v| v.edge);
    (verts, tris)
}

/// Collects chunk surfaces and merges them into one indexed mesh.
#[derive(Debug, Default)]
pub struct MeshBuilder {
    vertices: Vec<EdgeVertex>,
    triangles: Vec<CellTriangle>,
    observed_voxels: u64,
    negative_voxels: u64,
    chunks: usize,
    spec: Option<VolumeSpec>,
}

impl MeshBuilder {
    /// An empty builder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one chunk's surface (any order; the result does not depend on it).
    pub fn add(&mut self, surface: ChunkSurface) {
        self.vertices.extend(surface.vertices);
        self.triangles.extend(surface.triangles);
        self.observed_voxels += surface.observed_voxels;
        self.negative_voxels += surface.negative_voxels;
        self.chunks += 1;
        if self.spec.is_none() {
            self.spec = surface.spec;
        }
    }

    /// Merges the surfaces: one vertex per global edge id (ordered by id), faces ordered by cell,
    /// area-weighted normals, 8-bit colours. Errors with the empty-volume error ([`Error::empty_volume`]) and a
    /// diagnosis when there is no triangle.
    pub fn finish(mut self) -> Result<Mesh> {
        if self.triangles.is_empty() {
            return Err(Error::empty_volume(self.diagnose()));
        }
        self.vertices.par_sort_by_key(|v| v.edge);
        self.vertices.dedup_by_key(|v| v.edge);
        self.triangles.par_sort_by_key(|t| t.cell);
        let keys: Vec<u64> = self.vertices.iter().map(|v| v.edge).collect();
        let faces: Vec<[u32; 3]> = self
            .triangles
            .par_iter()
            .map(|t| t.edges.map(|e| keys.binary_search(&e).map_or(u32::MAX, |i| i as u32)))
            .collect();
        if faces.iter().any(|f| f.contains(&u32::MAX)) || keys.len() > u32::MAX as usize {
            return Err(invalid("a triangle refers to an edge vertex no chunk produced (or more than 2³² vertices)"));
        }
        let vertices: Vec<[f32; 3]> = self.vertices.iter().map(|v| v.position).collect();
        let colors = self.vertices.iter().map(|v| v.color.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)).collect();
        let normals = area_weighted_normals(&vertices, &faces);
        Ok(Mesh { vertices, normals, colors, faces })
    }

    fn diagnose(&self) -> String {
        let (trunc, tv) = self.spec.map_or((f64::NAN, f64::NAN), |s| (s.truncation, s.truncation / s.voxel_size));
        if self.chunks == 0 {
            "no chunk was given to the mesh builder".to_string()
        } else if self.observed_voxels == 0 {
            "no voxel was observed: check that the depth maps are z-depth in world units (not ray \
             length, not millimetres), that the cameras are world-to-camera (not camera-to-world) \
             with OpenCV axes, that the volume bounds contain the object, and that the depth \
             cut-off is not below the scene's depth"
                .to_string()
        } else if self.negative_voxels == 0 {
            format!(
                "{} voxels were observed but none lies behind a surface (every TSDF value ≥ 0): the \
                 depth maps may not reach into the volume, or the truncation ({trunc}) is too small",
                self.observed_voxels
            )
        } else if self.negative_voxels == self.observed_voxels {
            format!(
                "{} voxels were observed but none is in free space (every TSDF value < 0): the \
                 volume may lie inside the object; check the bounds and the camera poses",
                self.observed_voxels
            )
        } else {
            format!(
                "the TSDF changes sign but no cell with all 8 corners observed straddles the \
                 surface: raise the truncation to at least 2 voxels (it is {tv:.2} voxels)"
            )
        }
    }
}

/// Runs [`extract_chunk`] on every chunk (in parallel) and merges the result.
pub fn extract_mesh(chunks: &[TsdfChunk]) -> Result<Mesh> {
    let surfaces: Vec<ChunkSurface> = chunks.par_iter().map(extract_chunk).collect::<Result<_>>()?;
    let mut builder = MeshBuilder::new();
    for s in surfaces {
        builder.add(s);
    }
    builder.finish()
}

/// Unit vertex normals as the normalised sum of the adjacent faces' (area-weighted) normals;
/// zero for a vertex whose faces have no area.
pub fn area_weighted_normals(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> Vec<[f32; 3]> {
    let mut acc = vec![[0.0f64; 3]; vertices.len()];
    for f in faces {
        let [a, b, c] = f.map(|i| vertices.get(i as usize).copied().unwrap_or([0.0; 3]).map(f64::from));
        let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
        let n = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
        for &i in f {
            if let Some(s) = acc.get_mut(i as usize) {
                for k in 0..3 {
                    s[k] += n[k];
                }
            }
        }
    }
    acc.iter()
        .map(|n| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            if len > 0.0 {
                n.map(|x| (x / len) as f32)
            } else {
                [0.0; 3]
            }
        })
        .collect()
}
