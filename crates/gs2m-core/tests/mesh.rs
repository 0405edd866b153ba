//! Tests of mesh extraction: marching cubes on analytic fields, chunk seams, TSDF fusion of
//! analytic depth maps, masking, empty volumes, clean-up, statistics and PLY.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::mesh as m;
use gs2m_core::reference::tsdf;
use gs2m_core::render::Camera;
use gs2m_core::rng::SplitMix64;

use std::path::{Path, PathBuf};
use std::time::Instant;

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    [a[0] / n, a[1] / n, a[2] / n]
}
fn f64v(p: [f32; 3]) -> [f64; 3] {
    p.map(f64::from)
}

/// A boxed signed-distance function.
type Sdf = Box<dyn Fn([f64; 3]) -> f64>;

fn sphere_sdf(c: [f64; 3], r: f64) -> impl Fn([f64; 3]) -> f64 {
    move |p| norm(sub(p, c)) - r
}

fn box_sdf(c: [f64; 3], h: [f64; 3]) -> impl Fn([f64; 3]) -> f64 {
    move |p| {
        let q: [f64; 3] = std::array::from_fn(|i| (p[i] - c[i]).abs() - h[i]);
        let outside = norm(q.map(|x| x.max(0.0)));
        let inside = q[0].max(q[1]).max(q[2]).min(0.0);
        outside + inside
    }
}

/// Chunks of `spec` filled from an analytic signed distance; voxels where `seen` is false get
/// weight 0. Colour is a smooth function of position.
fn analytic_chunks(
    spec: &m::VolumeSpec,
    chunk_size: usize,
    sdf: &dyn Fn([f64; 3]) -> f64,
    seen: &dyn Fn([f64; 3]) -> bool,
) -> Vec<m::TsdfChunk> {
    spec.chunks(chunk_size)
        .expect("chunk size")
        .map(|region| {
            let mut c = m::TsdfChunk::new(*spec, region);
            for z in 0..c.dims[2] {
                for y in 0..c.dims[1] {
                    for x in 0..c.dims[0] {
                        let g = [c.offset[0] + x, c.offset[1] + y, c.offset[2] + z];
                        let p = spec.voxel_center(g);
                        let i = c.index(x, y, z);
                        c.tsdf[i] = (sdf(p) / spec.truncation).clamp(-1.0, 1.0) as f32;
                        c.weight[i] = if seen(p) { 1.0 } else { 0.0 };
                        c.color[i] = [(p[0] + 1.0) as f32 / 2.0, (p[1] + 1.0) as f32 / 2.0, 0.25];
                    }
                }
            }
            c
        })
        .collect()
}

fn unit_spec(n: usize) -> m::VolumeSpec {
    let v = 1.0 / n as f64;
    m::VolumeSpec::new([-0.5; 3], v, [n; 3], 4.0 * v).expect("spec")
}

/// Max |sdf(vertex)| in voxels.
fn max_error_voxels(mesh: &m::Mesh, sdf: &dyn Fn([f64; 3]) -> f64, voxel: f64) -> f64 {
    mesh.vertices.iter().map(|&p| sdf(f64v(p)).abs() / voxel).fold(0.0, f64::max)
}

/// A fresh temporary folder, removed (with what the test wrote) when dropped, pass or fail.
struct TmpDir(PathBuf);

impl std::ops::Deref for TmpDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TmpDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tmp_dir(name: &str) -> TmpDir {
    let d = std::env::temp_dir().join(format!("mesh-crate-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    TmpDir(d)
}

fn dir_entries(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .expect("read dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A camera at `eye` looking at `target`, OpenCV axes, world up +z.
fn look_at(eye: [f64; 3], target: [f64; 3], size: usize, focal: f64) -> Camera {
    let f = normalize(sub(target, eye));
    let right = normalize(cross(f, [0.0, 0.0, 1.0]));
    let down = cross(f, right);
    let rows = [right, down, f];
    let mut w2c = [[0.0; 4]; 4];
    for r in 0..3 {
        for c in 0..3 {
            w2c[r][c] = rows[r][c];
        }
        w2c[r][3] = -dot(rows[r], eye);
    }
    w2c[3][3] = 1.0;
    let half = size as f64 / 2.0;
    common::camera([[focal, 0.0, half], [0.0, focal, half], [0.0, 0.0, 1.0]], w2c, size, size)
}

/// Twelve cameras on the vertices of an icosahedron around `target`.
fn icosahedron_cameras(target: [f64; 3], dist: f64, size: usize, focal: f64) -> Vec<Camera> {
    let phi = (1.0 + 5f64.sqrt()) / 2.0;
    let mut dirs = Vec::new();
    for &a in &[-1.0, 1.0] {
        for &b in &[-phi, phi] {
            dirs.push([0.0, a, b]);
            dirs.push([a, b, 0.0]);
            dirs.push([b, 0.0, a]);
        }
    }
    dirs.iter()
        .map(|d| {
            let d = normalize(*d);
            let eye = [target[0] + dist * d[0], target[1] + dist * d[1], target[2] + dist * d[2]];
            look_at(eye, target, size, focal)
        })
        .collect()
}

#[derive(Clone, Copy, PartialEq)]
enum Shape {
    Sphere { c: [f64; 3], r: f64 },
    Box { c: [f64; 3], h: [f64; 3] },
}

/// Ray parameter of the first hit of `o + t d` (t > 0) with the shape.
fn intersect(shape: &Shape, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
    match *shape {
        Shape::Sphere { c, r } => {
            let oc = sub(o, c);
            let (a, b, cc) = (dot(d, d), 2.0 * dot(d, oc), dot(oc, oc) - r * r);
            let disc = b * b - 4.0 * a * cc;
            if disc < 0.0 {
                return None;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            (t > 0.0).then_some(t)
        }
        Shape::Box { c, h } => {
            let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
            for i in 0..3 {
                let (lo, hi) = (c[i] - h[i], c[i] + h[i]);
                if d[i].abs() < 1e-300 {
                    if o[i] < lo || o[i] > hi {
                        return None;
                    }
                    continue;
                }
                let (a, b) = ((lo - o[i]) / d[i], (hi - o[i]) / d[i]);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            (t1 >= t0 && t0 > 0.0).then_some(t0)
        }
    }
}

const BACKGROUND_RADIUS: f64 = 6.0;

/// Ray-casts the shapes in front of a distant background: z-depth (0 = miss), colour, and the index of the shape hit.
fn render(cam: &Camera, shapes: &[Shape]) -> (Vec<f32>, Vec<f32>, Vec<Option<usize>>) {
    let r = cam.viewmat_f64();
    let rt = |v: [f64; 3]| -> [f64; 3] { std::array::from_fn(|c| r[0][c] * v[0] + r[1][c] * v[1] + r[2][c] * v[2]) };
    let t = [r[0][3], r[1][3], r[2][3]];
    let eye = rt(t).map(|x| -x);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let k = cam.k_f64();
    let mut depth = vec![0.0f32; w * h];
    let mut color = vec![0.0f32; w * h * 3];
    let mut hit = vec![None; w * h];
    for py in 0..h {
        for px in 0..w {
            let dc = [(px as f64 + 0.5 - k[0][2]) / k[0][0], (py as f64 + 0.5 - k[1][2]) / k[1][1], 1.0];
            let dw = rt(dc); // camera z component 1, so the ray parameter is the z-depth
            let mut best: Option<(f64, usize)> = None;
            for (si, s) in shapes.iter().enumerate() {
                if let Some(tt) = intersect(s, eye, dw) {
                    if best.is_none_or(|b| tt < b.0) {
                        best = Some((tt, si));
                    }
                }
            }
            let i = py * w + px;
            if let Some((tt, si)) = best {
                depth[i] = tt as f32;
                hit[i] = Some(si);
                let rgb = if si == 0 { [0.9, 0.2, 0.1] } else { [0.1, 0.8, 0.3] };
                color[i * 3..i * 3 + 3].copy_from_slice(&rgb);
            } else {
                // A distant background (the inside of a sphere of radius BACKGROUND_RADIUS), as in
                // any real capture: without it, free space beside a silhouette is never observed
                // and Open3D's rule leaves fins along sharp edges.
                let (a, b, cc) = (dot(dw, dw), 2.0 * dot(dw, eye), dot(eye, eye) - BACKGROUND_RADIUS.powi(2));
                let tt = (-b + (b * b - 4.0 * a * cc).sqrt()) / (2.0 * a);
                depth[i] = tt as f32;
                color[i * 3..i * 3 + 3].copy_from_slice(&[0.5, 0.5, 0.5]);
            }
        }
    }
    (depth, color, hit)
}

/// Fuses the rendered views of `shapes` into the chunks of `spec`. Pixels that see a shape whose
/// index is in `masked` are masked out.
fn fuse(
    spec: &m::VolumeSpec,
    chunk_size: usize,
    cams: &[Camera],
    shapes: &[Shape],
    masked: &[usize],
    max_depth: f32,
) -> Vec<m::TsdfChunk> {
    let views: Vec<_> = cams
        .iter()
        .map(|c| {
            let (d, col, hit) = render(c, shapes);
            let mask: Vec<bool> = hit.iter().map(|h| h.is_none_or(|s| !masked.contains(&s))).collect();
            (d, col, mask)
        })
        .collect();
    spec.chunks(chunk_size)
        .expect("chunks")
        .map(|region| {
            let mut chunk = m::TsdfChunk::new(*spec, region);
            for (cam, (d, col, mask)) in cams.iter().zip(&views) {
                let view = m::DepthView {
                    camera: cam,
                    depth: d,
                    color: Some(col),
                    mask: if masked.is_empty() { None } else { Some(mask) },
                };
                tsdf::integrate(&mut chunk, &view, max_depth).expect("integrate");
            }
            chunk
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Volume layout
// ---------------------------------------------------------------------------------------------

#[test]
fn chunks_cover_every_cell_exactly_once_and_overlap_by_one_voxel() {
    let spec = m::VolumeSpec::new([0.0; 3], 0.1, [37, 20, 9], 0.4).expect("spec");
    for c in [2usize, 3, 8, 16, 36, 37, 100] {
        let mut hits = vec![0u8; 36 * 19 * 8];
        let regions: Vec<_> = spec.chunks(c).expect("chunks").collect();
        assert_eq!(regions.len(), spec.chunk_count(c));
        for r in &regions {
            for a in 0..3 {
                assert!(r.dims[a] >= 2 && r.dims[a] <= c, "chunk {r:?} with size {c}");
                assert!(r.offset[a] + r.dims[a] <= spec.dims[a]);
            }
            for z in r.offset[2]..r.offset[2] + r.dims[2] - 1 {
                for y in r.offset[1]..r.offset[1] + r.dims[1] - 1 {
                    for x in r.offset[0]..r.offset[0] + r.dims[0] - 1 {
                        hits[x + 36 * (y + 19 * z)] += 1;
                    }
                }
            }
        }
        assert!(hits.iter().all(|&h| h == 1), "chunk size {c}: some cell not covered exactly once");
    }
    assert!(spec.chunks(1).is_err());
}

#[test]
fn memory_estimate_and_defaults_follow_the_extent() {
    let spec = m::VolumeSpec::from_bounds([-1.0; 3], [1.0, 1.0, 0.5], 2.0 / 512.0, None).expect("spec");
    assert_eq!(spec.dims, [512, 512, 384]);
    assert!((spec.voxel_size - 2.0 / 512.0).abs() < 1e-12);
    assert!((spec.truncation - 4.0 * spec.voxel_size).abs() < 1e-12);
    assert_eq!(spec.bytes_per_chunk(128), 128 * 128 * 128 * 24);
    assert_eq!(spec.total_bytes_if_dense(), 512 * 512 * 384 * 24);
    assert_eq!(spec.chunk_count(128), 5 * 5 * 4);
    let report = spec.memory_report(128);
    assert!(report.contains("48.0 MiB per chunk"), "{report}");
    println!("{report}");
    assert!(m::VolumeSpec::from_bounds([0.0; 3], [0.0, 1.0, 1.0], 0.01, None).is_err());
    assert!(m::VolumeSpec::new([0.0; 3], 0.1, [10, 1, 10], 0.4).is_err());
}

// ---------------------------------------------------------------------------------------------
// Marching cubes on analytic fields
// ---------------------------------------------------------------------------------------------

#[test]
fn tables_are_consistent_with_themselves() {
    let t = m::marching_cubes::tables();
    assert_eq!(t.triangles.len(), 256);
    assert!(t.triangles[0].is_empty() && t.triangles[255].is_empty());
    assert_eq!(t.triangles[1].len(), 1);
    // Case 5: corners 0 and 2 inside, diagonal on the z = 0 face: two separate triangles.
    assert_eq!(t.triangles[5].len(), 2);
    let mut max_tris = 0;
    for case in 0..256 {
        let mut used = 0u16;
        for tri in &t.triangles[case] {
            for &e in tri {
                used |= 1 << e;
            }
        }
        assert_eq!(used, t.edge[case], "case {case}: triangles do not use exactly the crossing edges");
        // Complement cases have the same crossing edges.
        assert_eq!(t.edge[case], t.edge[255 - case]);
        // An edge crosses iff its corners differ in sign.
        for (e, [a, b]) in m::marching_cubes::EDGES.iter().enumerate() {
            let differ = ((case >> a) & 1) != ((case >> b) & 1);
            assert_eq!(differ, t.edge[case] & (1 << e) != 0, "case {case} edge {e}");
        }
        // Triangle sides lying in a cube face are contour segments, shared with the neighbour
        // cell: each must occur once in this cell. Sides through the cell's interior are fan
        // diagonals: each must occur twice, in opposite directions, and never in a face.
        let corners = m::marching_cubes::CORNERS;
        let edges = m::marching_cubes::EDGES;
        let in_face = |e1: usize, e2: usize| {
            let pts = [edges[e1][0], edges[e1][1], edges[e2][0], edges[e2][1]];
            (0..3).any(|i| pts.iter().all(|&p| corners[p][i] == corners[pts[0]][i]))
        };
        let mut sides = std::collections::HashMap::new();
        for tri in &t.triangles[case] {
            for k in 0..3 {
                let (a, b) = (tri[k] as usize, tri[(k + 1) % 3] as usize);
                let e = sides.entry((a.min(b), a.max(b))).or_insert((0i32, 0i32));
                e.0 += 1;
                e.1 += if a < b { 1 } else { -1 };
            }
        }
        for (&(a, b), &(uses, direction)) in &sides {
            if in_face(a, b) {
                assert_eq!(uses, 1, "case {case}: face side {a}-{b} used {uses} times");
            } else {
                assert_eq!(
                    (uses, direction),
                    (2, 0),
                    "case {case}: interior side {a}-{b} must be used twice, oppositely"
                );
            }
        }
        max_tris = max_tris.max(t.triangles[case].len());
    }
    println!("most triangles in one case: {max_tris}");
    assert!(max_tris <= 5, "classic marching cubes needs at most 5 triangles per cell, got {max_tris}");
}

#[test]
fn sphere_sdf_gives_a_closed_accurate_mesh_with_outward_normals() {
    let spec = unit_spec(64);
    let (c, r) = ([0.013, -0.021, 0.007], 0.31);
    let sdf = sphere_sdf(c, r);
    let chunks = analytic_chunks(&spec, 64, &sdf, &|_| true);
    let mesh = m::extract_mesh(&chunks).expect("mesh");
    let st = m::mesh_stats(&mesh).expect("stats");
    let err = max_error_voxels(&mesh, &sdf, spec.voxel_size);
    println!("analytic sphere: {st}, max vertex error {err:.4} voxels");
    assert!(err < 0.05, "max vertex error {err} voxels");
    assert!(st.watertight, "{st}");
    assert_eq!(st.components, 1);
    assert_eq!(st.euler_characteristic(), 2);
    let mut min_dot = 1.0f64;
    for (p, n) in mesh.vertices.iter().zip(&mesh.normals) {
        min_dot = min_dot.min(dot(f64v(*n), normalize(sub(f64v(*p), c))));
    }
    println!("analytic sphere: min normal·radial {min_dot:.4}");
    assert!(min_dot > 0.95, "normals must point outward (toward positive TSDF), min dot {min_dot}");
    // Colours are interpolated from the voxel colours (here a function of position).
    for (p, col) in mesh.vertices.iter().zip(&mesh.colors) {
        let want = ((p[0] as f64 + 1.0) / 2.0 * 255.0).round();
        assert!((f64::from(col[0]) - want).abs() <= 1.0, "colour {col:?} at {p:?}");
        assert_eq!(col[2], 64);
    }
}

#[test]
fn box_sdf_gives_a_closed_mesh_with_sharp_features() {
    let spec = unit_spec(64);
    let sdf = box_sdf([0.011, -0.017, 0.023], [0.27, 0.19, 0.23]);
    let chunks = analytic_chunks(&spec, 64, &sdf, &|_| true);
    let mesh = m::extract_mesh(&chunks).expect("mesh");
    let st = m::mesh_stats(&mesh).expect("stats");
    let err = max_error_voxels(&mesh, &sdf, spec.voxel_size);
    println!("analytic box: {st}, max vertex error {err:.4} voxels");
    assert!(err < 0.5, "max vertex error {err} voxels");
    assert!(st.watertight, "{st}");
    assert_eq!(st.components, 1);
    assert_eq!(st.euler_characteristic(), 2);
}

#[test]
fn chunked_extraction_equals_single_chunk_extraction() {
    let spec = unit_spec(48);
    let fields: [(&str, Sdf); 2] = [
        ("sphere", Box::new(sphere_sdf([0.02, 0.01, -0.03], 0.33))),
        ("box", Box::new(box_sdf([0.0, 0.03, 0.01], [0.3, 0.2, 0.25]))),
    ];
    for (name, sdf) in &fields {
        let whole = m::extract_mesh(&analytic_chunks(&spec, 48, sdf, &|_| true)).expect("mesh");
        for cs in [5usize, 7, 16, 25] {
            let chunks = analytic_chunks(&spec, cs, sdf, &|_| true);
            assert!(chunks.len() > 1);
            let chunked = m::extract_mesh(&chunks).expect("mesh");
            assert_eq!(chunked.vertices.len(), whole.vertices.len(), "{name}, chunk {cs}");
            assert_eq!(chunked.faces.len(), whole.faces.len(), "{name}, chunk {cs}");
            assert!(chunked == whole, "{name}, chunk size {cs}: chunked mesh differs from the single-chunk mesh");
            // Streaming the chunks in reverse order through the builder changes nothing either.
            let mut b = m::MeshBuilder::new();
            for c in chunks.iter().rev() {
                b.add(m::extract_chunk(c).expect("chunk"));
            }
            assert!(b.finish().expect("mesh") == whole, "{name}, chunk {cs}: order-dependent merge");
            let st = m::mesh_stats(&chunked).expect("stats");
            assert!(st.watertight && st.components == 1, "{name}, chunk {cs}: {st}");
        }
    }
}

#[test]
fn random_fields_give_watertight_meshes_in_every_case() {
    // Random signs exercise every ambiguous face and cell configuration; a table whose two cells
    // cut a shared face differently leaves boundary or non-manifold edges here.
    let n = 24;
    let spec = unit_spec(n);
    let mut seen_cases = [false; 256];
    for seed in 0..6u64 {
        let mut rng = SplitMix64::new(seed);
        let mut vals = vec![0f32; n * n * n];
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let border = [x, y, z].iter().any(|&i| i == 0 || i == n - 1);
                    vals[x + n * (y + n * z)] = if border { 1.0 } else { (rng.next_f64() * 2.0 - 1.0) as f32 };
                }
            }
        }
        for z in 0..n - 1 {
            for y in 0..n - 1 {
                for x in 0..n - 1 {
                    let mut case = 0;
                    for (ci, o) in m::marching_cubes::CORNERS.iter().enumerate() {
                        if vals[(x + o[0]) + n * ((y + o[1]) + n * (z + o[2]))] < 0.0 {
                            case |= 1 << ci;
                        }
                    }
                    seen_cases[case] = true;
                }
            }
        }
        let field = |p: [f64; 3]| -> f64 {
            let idx = p.map(|q| ((q + 0.5) * n as f64 - 0.5).round() as usize);
            f64::from(vals[idx[0] + n * (idx[1] + n * idx[2])]) * spec.truncation
        };
        let whole = m::extract_mesh(&analytic_chunks(&spec, n, &field, &|_| true)).expect("mesh");
        let st = m::mesh_stats(&whole).expect("stats");
        assert!(st.watertight, "seed {seed}: {st}");
        let chunked = m::extract_mesh(&analytic_chunks(&spec, 6, &field, &|_| true)).expect("mesh");
        assert!(chunked == whole, "seed {seed}: chunked differs");
    }
    let covered = seen_cases.iter().filter(|&&s| s).count();
    println!("random fields covered {covered}/256 cases");
    assert!(covered >= 250, "only {covered} cases exercised");
}

#[test]
fn cells_touching_unobserved_voxels_emit_nothing() {
    let spec = unit_spec(40);
    let sdf = sphere_sdf([0.0; 3], 0.3);
    // Only the half z < 0.05 is observed.
    let chunks = analytic_chunks(&spec, 16, &sdf, &|p| p[2] < 0.05);
    let mesh = m::extract_mesh(&chunks).expect("mesh");
    let st = m::mesh_stats(&mesh).expect("stats");
    let max_z = mesh.vertices.iter().map(|p| p[2]).fold(f32::MIN, f32::max);
    assert!(f64::from(max_z) < 0.05, "a vertex at z = {max_z} comes from an unobserved voxel");
    assert!(!st.watertight && st.boundary_edges > 0, "{st}");
    // A field with surface but no observed voxel gives no mesh.
    let unseen = analytic_chunks(&spec, 16, &sdf, &|_| false);
    match m::extract_mesh(&unseen) {
        Err(e) if e.is_empty_volume() => {
            let why = e.to_string();
            assert!(why.contains("no voxel was observed"), "{why}")
        }
        other => panic!("expected EmptyVolume, got {other:?}"),
    }
}

#[test]
fn extraction_of_256_cubed_is_fast() {
    let n = 256;
    let spec = unit_spec(n);
    let sdf = sphere_sdf([0.01, 0.0, -0.01], 0.4);
    let chunks = analytic_chunks(&spec, 128, &sdf, &|_| true);
    let t0 = Instant::now();
    let mesh = m::extract_mesh(&chunks).expect("mesh");
    let dt = t0.elapsed();
    // The same again, split into the cell scan and the merge.
    let t1 = Instant::now();
    let surfaces: Vec<_> = chunks.iter().map(|c| m::extract_chunk(c).expect("chunk")).collect();
    let scan = t1.elapsed();
    let mut builder = m::MeshBuilder::new();
    surfaces.into_iter().for_each(|s| builder.add(s));
    let t2 = Instant::now();
    assert!(builder.finish().expect("mesh") == mesh);
    let merge = t2.elapsed();
    let st = m::mesh_stats(&mesh).expect("stats");
    println!(
        "marching cubes on {n}³ ({} chunks of ≤128³, {} threads): {:.1} ms (cell scan {:.1} ms, merge {:.1} ms), {st}",
        chunks.len(),
        rayon::current_num_threads(),
        dt.as_secs_f64() * 1e3,
        scan.as_secs_f64() * 1e3,
        merge.as_secs_f64() * 1e3
    );
    let single = analytic_chunks(&spec, n, &sdf, &|_| true);
    let t0 = Instant::now();
    let mesh1 = m::extract_mesh(&single).expect("mesh");
    println!("marching cubes on {n}³ as one chunk: {:.1} ms", t0.elapsed().as_secs_f64() * 1e3);
    assert!(mesh1 == mesh);
    assert!(st.watertight);
}

// ---------------------------------------------------------------------------------------------
// TSDF reference integration
// ---------------------------------------------------------------------------------------------

fn identity_camera(w: usize, h: usize, f: f64) -> Camera {
    let w2c: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| f64::from(u8::from(r == c))));
    common::camera([[f, 0.0, w as f64 / 2.0], [0.0, f, h as f64 / 2.0], [0.0, 0.0, 1.0]], w2c, w, h)
}

#[test]
fn integration_of_a_plane_follows_open3d_rule() {
    // A wall at z-depth 1 seen head-on; voxels span z in [0.8, 1.2].
    let cam = identity_camera(64, 64, 64.0);
    let spec = m::VolumeSpec::new([-0.1, -0.1, 0.8], 0.025, [8, 8, 16], 0.075).expect("spec");
    let region = spec.chunks(16).expect("chunks").next().expect("one chunk");
    let mut chunk = m::TsdfChunk::new(spec, region);
    let d1 = vec![1.0f32; 64 * 64];
    let col = vec![0.5f32; 64 * 64 * 3];
    let n1 =
        tsdf::integrate(&mut chunk, &m::DepthView { camera: &cam, depth: &d1, color: Some(&col), mask: None }, 10.0)
            .expect("integrate");
    let d2 = vec![1.05f32; 64 * 64];
    let n2 = tsdf::integrate(&mut chunk, &m::DepthView { camera: &cam, depth: &d2, color: None, mask: None }, 10.0)
        .expect("integrate");
    assert!(n1 > 0 && n2 > n1);
    let t = spec.truncation as f32;
    for z in 0..16 {
        let zc = spec.voxel_center([0, 0, z])[2] as f32;
        let obs = |d: f32| ((d - zc) >= -t).then(|| ((d - zc) / t).min(1.0));
        let (a, b) = (obs(1.0), obs(1.05));
        let i = chunk.index(3, 4, z);
        let (want_w, want_t) = match (a, b) {
            (Some(a), Some(b)) => (2.0, (a + b) / 2.0),
            (None, Some(b)) => (1.0, b),
            (Some(a), None) => (1.0, a),
            (None, None) => (0.0, 1.0),
        };
        assert_eq!(chunk.weight[i], want_w, "z {zc}");
        assert!((chunk.tsdf[i] - want_t).abs() < 1e-5, "z {zc}: tsdf {} want {want_t}", chunk.tsdf[i]);
        if a.is_some() {
            assert!((chunk.color[i][1] - 0.5).abs() < 1e-6);
        }
    }
    // Masked-out pixels and depth beyond the cut-off are ignored.
    let mut fresh = m::TsdfChunk::new(spec, region);
    let mask = vec![false; 64 * 64];
    let n =
        tsdf::integrate(&mut fresh, &m::DepthView { camera: &cam, depth: &d1, color: None, mask: Some(&mask) }, 10.0)
            .expect("integrate");
    assert_eq!(n, 0);
    let n = tsdf::integrate(&mut fresh, &m::DepthView { camera: &cam, depth: &d1, color: None, mask: None }, 0.99)
        .expect("integrate");
    assert_eq!(n, 0);
    // Wrong buffer sizes are errors.
    let short = vec![1.0f32; 10];
    assert!(matches!(
        tsdf::integrate(&mut fresh, &m::DepthView { camera: &cam, depth: &short, color: None, mask: None }, 10.0),
        Err(gs2m_core::Error::BadInput { .. })
    ));
}

#[test]
fn integration_reads_the_nearest_pixel_with_centres_at_half() {
    // One voxel column at x = 0.0125 (voxel centre); f = 100, cx = 2 → u = 100·0.0125/1 + 2 = 3.25,
    // so pixel 3 (centre 3.5) is the nearest. Only pixel column 3 has depth.
    let cam = identity_camera(8, 8, 100.0);
    let spec = m::VolumeSpec::new([0.0, -0.0125, 0.9], 0.025, [2, 2, 8], 0.1).expect("spec");
    let region = spec.chunks(8).expect("chunks").next().expect("chunk");
    let mut depth = vec![0.0f32; 64];
    for py in 0..8 {
        depth[py * 8 + 3] = 1.0;
    }
    let mut cam2 = cam;
    cam2.k[0][2] = 2.0;
    let mut chunk = m::TsdfChunk::new(spec, region);
    tsdf::integrate(&mut chunk, &m::DepthView { camera: &cam2, depth: &depth, color: None, mask: None }, 10.0)
        .expect("integrate");
    // x index 0: centre 0.0125 → u = 3.25 → pixel 3: observed. x index 1: centre 0.0375 → u = 5.75 → pixel 5: none.
    assert!(chunk.weight[chunk.index(0, 0, 3)] > 0.0);
    assert_eq!(chunk.weight[chunk.index(1, 0, 3)], 0.0);
}

#[test]
fn fused_sphere_is_within_half_a_voxel_and_watertight() {
    let (c, r) = ([0.03, -0.02, 0.01], 0.5);
    let shapes = [Shape::Sphere { c, r }];
    // Truncation 2.5 voxels: Open3D's rule averages projective distances whose views drop out
    // asymmetrically (clamped at +1 in front, dropped below −truncation behind), which biases the
    // surface outward by an amount that grows with the truncation (measured: 0.45 voxel at 2.5,
    // 0.56 at the default 4); below 2.5 voxels some voxels just inside are seen by no view.
    let v = 1.4 / 80.0;
    let spec = m::VolumeSpec::from_bounds([-0.7; 3], [0.7; 3], v, Some(2.5 * v)).expect("spec");
    let cams = icosahedron_cameras([0.0; 3], 2.0, 256, 300.0);
    let chunks = fuse(&spec, 48, &cams, &shapes, &[], f32::INFINITY);
    assert_eq!(chunks.len(), 8);
    let mesh = m::extract_mesh(&chunks).expect("mesh");
    let raw = m::mesh_stats(&mesh).expect("stats");
    let clean = m::clean(&mesh, m::Keep::Largest).expect("clean");
    let st = m::mesh_stats(&clean).expect("stats");
    let sdf = sphere_sdf(c, r);
    let err = max_error_voxels(&clean, &sdf, spec.voxel_size);
    println!("fused sphere: raw {raw}; cleaned {st}; max vertex error {err:.3} voxels");
    assert!(err < 0.5, "max vertex error {err} voxels");
    assert!(st.watertight, "{st}");
    assert_eq!(st.euler_characteristic(), 2);
    // Colour comes from the images (sphere red).
    let red = clean.colors.iter().filter(|c| c[0] > 200 && c[1] < 80).count();
    assert!(red * 10 > clean.colors.len() * 9, "{red} of {} vertices red", clean.colors.len());
}

#[test]
fn fused_box_is_within_half_a_voxel_and_watertight() {
    let (c, h) = ([0.02, -0.03, 0.015], [0.35, 0.25, 0.3]);
    let shapes = [Shape::Box { c, h }];
    let cams = icosahedron_cameras([0.0; 3], 2.0, 256, 300.0);
    let sdf = box_sdf(c, h);
    let v = 1.2 / 72.0;
    // Along convex edges views entering through the neighbouring face pull voxels just outside
    // negative; the bulge grows with the truncation (measured: 0.35 voxel at 1.5, 0.51 at 2,
    // 0.76 at the default 4). Half a voxel needs 1.5; the default must still be within a voxel.
    for (tv, bound) in [(1.5, 0.5), (4.0, 1.0)] {
        let spec = m::VolumeSpec::from_bounds([-0.6; 3], [0.6; 3], v, Some(tv * v)).expect("spec");
        let chunks = fuse(&spec, 40, &cams, &shapes, &[], f32::INFINITY);
        let mesh = m::extract_mesh(&chunks).expect("mesh");
        let clean = m::clean(&mesh, m::Keep::Largest).expect("clean");
        let st = m::mesh_stats(&clean).expect("stats");
        let err = max_error_voxels(&clean, &sdf, v);
        println!(
            "fused box, truncation {tv} voxels: raw {}; cleaned {st}; max vertex error {err:.3} voxels",
            m::mesh_stats(&mesh).expect("stats")
        );
        assert!(err < bound, "truncation {tv}: max vertex error {err} voxels");
        assert!(st.watertight, "{st}");
        assert_eq!(st.euler_characteristic(), 2);
    }
}

#[test]
fn masked_fusion_ignores_masked_out_depth() {
    let sphere = Shape::Sphere { c: [-0.3, 0.0, 0.0], r: 0.25 };
    let cube = Shape::Box { c: [0.35, 0.0, 0.0], h: [0.18, 0.18, 0.18] };
    let shapes = [sphere, cube];
    let spec = m::VolumeSpec::from_bounds([-0.7; 3], [0.7; 3], 1.4 / 70.0, Some(2.5 * 1.4 / 70.0)).expect("spec");
    let cams = icosahedron_cameras([0.0; 3], 2.2, 224, 260.0);
    let sphere_sdf = sphere_sdf([-0.3, 0.0, 0.0], 0.25);
    let box_sdf = box_sdf([0.35, 0.0, 0.0], [0.18, 0.18, 0.18]);
    let v = spec.voxel_size;

    let both = m::extract_mesh(&fuse(&spec, 40, &cams, &shapes, &[], f32::INFINITY)).expect("mesh");
    let near_box = both.vertices.iter().filter(|p| box_sdf(f64v(**p)).abs() < v).count();
    let st = m::mesh_stats(&m::clean(&both, m::Keep::AtLeast(100)).expect("clean")).expect("stats");
    println!("unmasked: {st}");
    assert!(near_box > 100, "unmasked fusion should contain the box");
    assert_eq!(st.components, 2);

    let masked = m::extract_mesh(&fuse(&spec, 40, &cams, &shapes, &[1], f32::INFINITY)).expect("mesh");
    let st = m::mesh_stats(&masked).expect("stats");
    println!("box masked out: {st}");
    let worst = masked.vertices.iter().map(|p| sphere_sdf(f64v(*p)).abs() / v).fold(0.0, f64::max);
    println!("box masked out: max vertex distance to the sphere {worst:.3} voxels");
    assert!(worst < 1.0, "a vertex lies {worst} voxels off the sphere: masked depth leaked in");
    assert!(masked.vertices.iter().all(|p| p[0] < 0.0), "a vertex lies on the masked-out box side");
}

#[test]
fn unobserved_volume_is_a_clear_error() {
    let shapes = [Shape::Sphere { c: [0.0; 3], r: 0.4 }];
    let spec = m::VolumeSpec::from_bounds([-0.6; 3], [0.6; 3], 0.04, None).expect("spec");
    let cams = icosahedron_cameras([0.0; 3], 2.0, 64, 80.0);
    // The depth cut-off (1.0) is below every depth (about 1.6): nothing is observed.
    let chunks = fuse(&spec, 32, &cams, &shapes, &[], 1.0);
    let err = m::extract_mesh(&chunks).expect_err("must fail");
    let msg = err.to_string();
    println!("{msg}");
    assert!(err.is_empty_volume(), "{err}");
    assert!(msg.contains("z-depth") && msg.contains("world-to-camera"), "{msg}");
    // Cameras given as camera-to-world (a common mistake) look away from the volume.
    let flipped: Vec<Camera> = cams
        .iter()
        .map(|c| {
            let mut c = c.clone();
            for r in 0..3 {
                c.viewmat[r][3] = -c.viewmat[r][3];
            }
            c
        })
        .collect();
    let chunks = fuse(&spec, 32, &flipped, &shapes, &[], f32::INFINITY);
    assert!(matches!(
        m::extract_mesh(&chunks),
        Err(e) if e.is_empty_volume()
    ));
    // A volume that is all free space (observed, no surface) says so.
    let empty = analytic_chunks(&spec, 32, &|_| 1.0, &|_| true);
    match m::extract_mesh(&empty) {
        Err(e) if e.is_empty_volume() => {
            let why = e.to_string();
            assert!(why.contains("none lies behind a surface"), "{why}")
        }
        other => panic!("expected EmptyVolume, got {other:?}"),
    }
    // And nothing is written for it.
    let d = tmp_dir("empty");
    let path = d.join("mesh.ply");
    assert!(matches!(
        m::write_ply(&path, &m::Mesh::default()),
        Err(e) if e.is_empty_volume()
    ));
    assert!(dir_entries(&d).is_empty());
}

// ---------------------------------------------------------------------------------------------
// Clean-up and statistics
// ---------------------------------------------------------------------------------------------

#[test]
fn clean_keeps_the_chosen_components_and_drops_unused_vertices() {
    let spec = unit_spec(48);
    let big = sphere_sdf([-0.2, 0.0, 0.0], 0.2);
    let small = sphere_sdf([0.3, 0.0, 0.0], 0.1);
    let sdf = move |p: [f64; 3]| big(p).min(small(p));
    let mut mesh = m::extract_mesh(&analytic_chunks(&spec, 48, &sdf, &|_| true)).expect("mesh");
    let st = m::mesh_stats(&mesh).expect("stats");
    assert_eq!(st.components, 2);
    // An unreferenced vertex and a degenerate face.
    mesh.vertices.push([9.0, 9.0, 9.0]);
    mesh.normals.push([0.0, 0.0, 1.0]);
    mesh.colors.push([1, 2, 3]);
    let f0 = mesh.faces[0];
    mesh.faces.push([f0[0], f0[0], f0[1]]);
    assert!(!m::mesh_stats(&mesh).expect("stats").watertight);

    let largest = m::clean(&mesh, m::Keep::Largest).expect("clean");
    let sl = m::mesh_stats(&largest).expect("stats");
    assert_eq!(sl.components, 1);
    assert!(sl.watertight, "{sl}");
    assert!(largest.vertices.iter().all(|p| p[0] < 0.05), "kept the small sphere");
    let all = m::clean(&mesh, m::Keep::AtLeast(1)).expect("clean");
    let sa = m::mesh_stats(&all).expect("stats");
    assert_eq!(sa.components, 2);
    assert_eq!(sa.vertices, st.vertices, "the unreferenced vertex must go");
    assert_eq!(sa.faces, st.faces, "the degenerate face must go");
    assert!(sa.watertight);
    assert_eq!(all.normals.len(), all.vertices.len());
    assert_eq!(all.colors.len(), all.vertices.len());
    assert!(matches!(
        m::clean(&mesh, m::Keep::AtLeast(usize::MAX)),
        Err(e) if e.is_empty_volume()
    ));
}

#[test]
fn stats_detect_boundaries_and_bad_orientation() {
    let v = vec![[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
    let one = m::Mesh { vertices: v.clone(), faces: vec![[0, 1, 2]], ..m::Mesh::default() };
    let s = m::mesh_stats(&one).expect("stats");
    assert!(!s.watertight);
    assert_eq!((s.boundary_edges, s.edges, s.components), (3, 3, 1));
    // Two faces sharing edge 1-2 in the same direction: inconsistent orientation.
    let bad = m::Mesh { vertices: v.clone(), faces: vec![[0, 1, 2], [1, 2, 3]], ..m::Mesh::default() };
    assert_eq!(m::mesh_stats(&bad).expect("stats").non_manifold_edges, 1);
    let good = m::Mesh { vertices: v.clone(), faces: vec![[0, 1, 2], [2, 1, 3]], ..m::Mesh::default() };
    assert_eq!(m::mesh_stats(&good).expect("stats").non_manifold_edges, 0);
    // A tetrahedron is watertight with Euler characteristic 2.
    let tet = m::Mesh {
        vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        faces: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
        ..m::Mesh::default()
    };
    let s = m::mesh_stats(&tet).expect("stats");
    assert!(s.watertight && s.euler_characteristic() == 2, "{s}");
    let broken = m::Mesh { vertices: v, faces: vec![[0, 1, 7]], ..m::Mesh::default() };
    assert!(m::mesh_stats(&broken).is_err());
}

// ---------------------------------------------------------------------------------------------
// PLY
// ---------------------------------------------------------------------------------------------

fn small_mesh() -> m::Mesh {
    let spec = unit_spec(20);
    m::extract_mesh(&analytic_chunks(&spec, 20, &sphere_sdf([0.0; 3], 0.3), &|_| true)).expect("mesh")
}

#[test]
fn ply_round_trip_is_exact_and_atomic() {
    let mesh = small_mesh();
    let d = tmp_dir("roundtrip");
    let path = d.join("mesh.ply");
    m::write_ply(&path, &mesh).expect("write");
    assert_eq!(dir_entries(&d), vec!["mesh.ply".to_string()], "temporary files left behind");
    let back = m::read_ply(&path).expect("read");
    assert!(back == mesh, "round trip changed the mesh");
    let header = std::fs::read(&path).expect("read bytes");
    let text = String::from_utf8_lossy(&header[..400]);
    assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
    for p in ["property float nx", "property uchar red", "property list uchar int vertex_indices"] {
        assert!(text.contains(p), "header lacks '{p}'");
    }
    // Overwriting replaces the file whole.
    let mut smaller = mesh.clone();
    smaller.faces.truncate(10);
    m::write_ply(&path, &smaller).expect("overwrite");
    assert_eq!(m::read_ply(&path).expect("read").faces.len(), 10);
    assert_eq!(dir_entries(&d), vec!["mesh.ply".to_string()]);
    // Without normals or colours.
    let bare = m::Mesh { vertices: mesh.vertices.clone(), faces: mesh.faces.clone(), ..m::Mesh::default() };
    m::write_ply(&path, &bare).expect("write bare");
    assert!(m::read_ply(&path).expect("read") == bare);
}

#[test]
fn failed_ply_writes_leave_nothing_behind() {
    let mesh = small_mesh();
    let d = tmp_dir("failed");
    let missing = d.join("no-such-dir").join("mesh.ply");
    match m::write_ply(&missing, &mesh) {
        Err(gs2m_core::Error::Io { path, .. }) => assert!(path.starts_with(d.join("no-such-dir"))),
        other => panic!("expected an I/O error, got {other:?}"),
    }
    assert!(!missing.exists());
    assert!(dir_entries(&d).is_empty());
    // The rename fails when the target is a non-empty directory: the temp file must be removed.
    let target = d.join("occupied");
    std::fs::create_dir(&target).expect("mkdir");
    std::fs::write(target.join("x"), b"x").expect("write");
    assert!(matches!(m::write_ply(&target, &mesh), Err(gs2m_core::Error::Io { .. })));
    assert_eq!(dir_entries(&d), vec!["occupied".to_string()]);
    // A face past the vertices is refused before anything is written.
    let mut bad = mesh;
    bad.faces.push([0, 1, u32::MAX]);
    assert!(matches!(m::write_ply(&d.join("bad.ply"), &bad), Err(gs2m_core::Error::BadInput { .. })));
    assert_eq!(dir_entries(&d), vec!["occupied".to_string()]);
}

#[test]
fn ply_reader_accepts_ascii_doubles_polygons_and_extra_elements() {
    let d = tmp_dir("ascii");
    let path = d.join("quad.ply");
    let text =
        "ply\r\nformat ascii 1.0\r\ncomment hi\r\nelement vertex 4\r\nproperty double x\r\nproperty double y\r\n\
                property double z\r\nproperty float red\r\nproperty float green\r\nproperty float blue\r\n\
                element face 1\r\nproperty list uchar uint vertex_indices\r\nelement edge 1\r\nproperty int a\r\n\
                property int b\r\nend_header\r\n\
                0 0 0 1 0 0\r\n1 0 0 0 1 0\r\n1 1 0 0 0 1\r\n0 1 0.5 1 1 1\r\n4 0 1 2 3\r\n0 1\r\n";
    std::fs::write(&path, text).expect("write");
    let mesh = m::read_ply(&path).expect("read");
    assert_eq!(mesh.vertices.len(), 4);
    assert_eq!(mesh.vertices[3], [0.0, 1.0, 0.5]);
    assert_eq!(mesh.faces, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(mesh.colors[1], [0, 255, 0]);
    assert!(mesh.normals.is_empty());
    std::fs::write(&path, "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n").expect("write");
    assert!(matches!(
        m::read_ply(&path),
        Err(gs2m_core::Error::BadInput { what, .. }) if what.contains("PLY")
    ));
    std::fs::write(&path, "not a ply").expect("write");
    assert!(matches!(
        m::read_ply(&path),
        Err(gs2m_core::Error::BadInput { what, .. }) if what.contains("PLY")
    ));
    std::fs::write(
        &path,
        "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n\
         element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 1 2\n",
    )
    .expect("write");
    assert!(
        matches!(m::read_ply(&path), Err(gs2m_core::Error::BadInput { what, .. }) if what.contains("PLY")),
        "out-of-range face accepted"
    );
}

/// The development scenes' folder as the Python tests find it: `$GS2M_SCENES`, else
/// `<repo>/shared/scenes`, else `<repo>/../shared/scenes`.
fn scenes_dir() -> Option<PathBuf> {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut roots: Vec<PathBuf> = std::env::var_os("GS2M_SCENES").map(PathBuf::from).into_iter().collect();
    roots.extend([repo.join("shared/scenes"), repo.join("../shared/scenes")]);
    roots.into_iter().find(|r| r.join("shiny_courtyard_256").is_dir())
}

#[test]
fn ground_truth_meshes_load() {
    let Some(scenes) = scenes_dir() else {
        eprintln!("shared/scenes is not available: nothing to load");
        return;
    };
    for name in ["shiny_courtyard_256", "ground_checker_256"] {
        let path = scenes.join(name).join("gt_mesh.ply");
        if name != "shiny_courtyard_256" && !path.exists() {
            continue;
        }
        let mesh = m::read_ply(&path).expect("gt mesh");
        mesh.validate().expect("valid");
        let st = m::mesh_stats(&mesh).expect("stats");
        println!("{name}: {st}");
        assert!(st.vertices > 0 && st.faces > 0);
        assert!(mesh.vertices.iter().all(|p| p.iter().all(|x| x.is_finite())));
    }
}
