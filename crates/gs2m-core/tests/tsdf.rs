//! The GPU TSDF integration (shaders/tsdf.wgsl) against the CPU reference, and the whole GPU
//! depth → mesh pipeline on analytic scenes.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use gs2m_core::mesh as m;
use gs2m_core::reference::tsdf;
use gs2m_core::render::Camera;
use gs2m_core::rng::SplitMix64;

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
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|x| x / n)
}

/// A camera at `eye` looking at `target`, OpenCV axes, world up +z (`skew` in K[0][1]).
fn look_at(eye: [f64; 3], target: [f64; 3], w: usize, h: usize, focal: f64, skew: f64) -> Camera {
    let f = normalize(sub(target, eye));
    let right = normalize(cross(f, [0.0, 0.0, 1.0]));
    let down = cross(f, right);
    let rows = [right, down, f];
    let mut w2c = [[0.0; 4]; 4];
    for r in 0..3 {
        w2c[r][..3].copy_from_slice(&rows[r]);
        w2c[r][3] = -dot(rows[r], eye);
    }
    w2c[3][3] = 1.0;
    common::camera([[focal, skew, w as f64 / 2.0], [0.0, focal * 1.05, h as f64 / 2.0], [0.0, 0.0, 1.0]], w2c, w, h)
}

fn icosahedron_cameras(dist: f64, size: usize, focal: f64) -> Vec<Camera> {
    let phi = (1.0 + 5f64.sqrt()) / 2.0;
    let mut out = Vec::new();
    for &a in &[-1.0, 1.0] {
        for &b in &[-phi, phi] {
            for d in [[0.0, a, b], [a, b, 0.0], [b, 0.0, a]] {
                out.push(look_at(normalize(d).map(|x| x * dist), [0.0; 3], size, size, focal, 0.0));
            }
        }
    }
    out
}

/// First hit of the ray `o + t d` with a sphere (`Some(r)`) or a box of half-sizes `h`.
fn hit(o: [f64; 3], d: [f64; 3], sphere: Option<([f64; 3], f64)>, bx: Option<([f64; 3], [f64; 3])>) -> Option<f64> {
    if let Some((c, r)) = sphere {
        let oc = sub(o, c);
        let (a, b, cc) = (dot(d, d), 2.0 * dot(d, oc), dot(oc, oc) - r * r);
        let disc = b * b - 4.0 * a * cc;
        return (disc >= 0.0).then(|| (-b - disc.sqrt()) / (2.0 * a)).filter(|&t| t > 0.0);
    }
    let (c, h) = bx?;
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    for i in 0..3 {
        let (a, b) = ((c[i] - h[i] - o[i]) / d[i], (c[i] + h[i] - o[i]) / d[i]);
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t1 >= t0 && t0 > 0.0).then_some(t0)
}

/// Z-depth of a shape (a distant background sphere of radius 6 elsewhere when `background`).
fn render(
    cam: &Camera,
    sphere: Option<([f64; 3], f64)>,
    bx: Option<([f64; 3], [f64; 3])>,
    background: bool,
) -> (Vec<f32>, Vec<f32>) {
    let r = cam.viewmat_f64();
    let rt = |v: [f64; 3]| -> [f64; 3] { std::array::from_fn(|c| r[0][c] * v[0] + r[1][c] * v[1] + r[2][c] * v[2]) };
    let eye = rt([r[0][3], r[1][3], r[2][3]]).map(|x| -x);
    let (w, h) = (cam.width as usize, cam.height as usize);
    let k = cam.k_f64();
    let mut depth = vec![0.0f32; w * h];
    let mut color = vec![0.5f32; w * h * 3];
    for py in 0..h {
        for px in 0..w {
            let yc = (py as f64 + 0.5 - k[1][2]) / k[1][1];
            let xc = (px as f64 + 0.5 - k[0][2] - k[0][1] * yc) / k[0][0];
            let dw = rt([xc, yc, 1.0]);
            let i = py * w + px;
            if let Some(t) = hit(eye, dw, sphere, bx) {
                depth[i] = t as f32;
                color[3 * i..3 * i + 3].copy_from_slice(&[0.9, 0.2, 0.1]);
            } else if background {
                let (a, b, cc) = (dot(dw, dw), 2.0 * dot(dw, eye), dot(eye, eye) - 36.0);
                depth[i] = ((-b + (b * b - 4.0 * a * cc).sqrt()) / (2.0 * a)) as f32;
            }
        }
    }
    (depth, color)
}

fn views<'a>(
    cams: &'a [Camera],
    data: &'a [(Vec<f32>, Vec<f32>)],
    masks: Option<&'a [Vec<bool>]>,
) -> Vec<m::DepthView<'a>> {
    cams.iter()
        .zip(data)
        .enumerate()
        .map(|(i, (c, (d, col)))| m::DepthView {
            camera: c,
            depth: d,
            color: Some(col),
            mask: masks.map(|ms| ms[i].as_slice()),
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// GPU vs CPU reference
// ---------------------------------------------------------------------------------------------

/// Random-ish views of a wavy surface: zeros, NaN, negative and beyond-cut-off depth, random
/// masks, quantised colours, some views without colour, a skewed camera.
/// Cameras, (depth, colour) per view, masks.
type Views = (Vec<Camera>, Vec<(Vec<f32>, Vec<f32>)>, Vec<Vec<bool>>);

fn random_views(rng: &mut SplitMix64) -> Views {
    let mut cams = Vec::new();
    let mut data = Vec::new();
    let mut masks = Vec::new();
    for v in 0..7 {
        let (w, h) = (40 + 7 * v, 33 + 5 * v);
        let ang = v as f64 * 0.9;
        let eye = [1.6 * ang.cos(), 1.6 * ang.sin(), 0.4 + 0.1 * v as f64];
        let cam = look_at(eye, [0.02, -0.01, 0.03], w, h, 45.0 + 3.0 * v as f64, if v == 3 { 2.5 } else { 0.0 });
        let mut depth = vec![0.0f32; w * h];
        let mut color = vec![0.0f32; w * h * 3];
        let mut mask = vec![true; w * h];
        for p in 0..w * h {
            let (x, y) = ((p % w) as f64 / w as f64, (p / w) as f64 / h as f64);
            let base = 1.6 + 0.25 * (6.0 * x).sin() * (4.0 * y).cos() + 0.02 * rng.next_f64();
            let r = rng.next_f64();
            depth[p] = match r {
                r if r < 0.04 => 0.0,
                r if r < 0.05 => f32::NAN,
                r if r < 0.06 => -1.0,
                r if r < 0.08 => 3.5, // beyond the cut-off of the cut-off cases
                _ => base as f32,
            };
            mask[p] = rng.next_f64() > 0.1;
            for c in 0..3 {
                color[3 * p + c] = (rng.next_u64() % 256) as f32 / 255.0;
            }
        }
        cams.push(cam);
        data.push((depth, color));
        masks.push(mask);
    }
    (cams, data, masks)
}

#[test]
fn gpu_integration_matches_the_cpu_reference() {
    let ctx = common::gpu();
    let mut rng = SplitMix64::new(7);
    let (cams, data, masks) = random_views(&mut rng);
    let mut all = views(&cams, &data, Some(&masks));
    all[2].color = None;
    all[5].mask = None;
    let spec = m::VolumeSpec::new([-0.45, -0.4, -0.35], 0.9 / 41.0, [41, 37, 30], 3.0 * 0.9 / 41.0).expect("spec");
    // Every brick, in batches below, across and above the workgroup size (256 invocations), the
    // volume's odd dims putting bricks past its far faces; chunks cut the result for comparison.
    for (per_batch, chunk, max_depth, free_space, group_pixels) in [
        (usize::MAX, 13, f32::INFINITY, false, u64::MAX),
        (97, 17, 2.0, false, 6000),
        (5, 4, 2.0, true, u64::MAX),
        (1000, 13, f32::INFINITY, true, 11000),
    ] {
        let rule = m::Integration { max_depth, free_space };
        let regions: Vec<_> = spec.chunks(chunk).expect("chunks").collect();
        let mut gpu = m::GpuFusion::with_group_pixels(&ctx, &all, rule, group_pixels).expect("upload");
        let volume = gpu.integrate(&spec, &m::BrickMask::full(&spec), per_batch).expect("gpu integrate");
        let (mut n, mut flips, mut max_t, mut max_c, mut observed) = (0usize, 0usize, 0f32, 0f32, 0usize);
        for region in &regions {
            let g = volume.chunk(*region);
            let mut want = m::TsdfChunk::new(spec, *region);
            for v in &all {
                tsdf::integrate_with(&mut want, v, &rule).expect("reference");
            }
            assert_eq!((g.offset, g.dims), (want.offset, want.dims));
            for i in 0..want.voxel_count() {
                n += 1;
                observed += usize::from(want.weight[i] > 0.0);
                if g.weight[i] != want.weight[i] {
                    flips += 1;
                    continue;
                }
                max_t = max_t.max((g.tsdf[i] - want.tsdf[i]).abs());
                for c in 0..3 {
                    max_c = max_c.max((g.color[i][c] - want.color[i][c]).abs());
                }
            }
        }
        println!(
            "batches of {per_batch} bricks, cut-off {max_depth}, free space {free_space}, groups of {group_pixels} px: {n} voxels \
             ({observed} observed), {flips} weight mismatches, max |Δtsdf| {max_t:e}, max |Δcolour| {max_c:e}"
        );
        assert!(observed * 3 > n, "too few observed voxels ({observed} of {n}) to test anything");
        // A weight mismatch needs a projection within an ulp of a pixel edge (or the truncation):
        // allowed for at most 1 voxel in 20 000.
        assert!(flips * 20_000 <= n, "{flips} of {n} voxels saw different views");
        assert!(max_t <= 2e-6, "max |Δtsdf| {max_t}");
        assert!(max_c <= 2e-6, "max |Δcolour| {max_c}");
    }
}

// ---------------------------------------------------------------------------------------------
// End to end
// ---------------------------------------------------------------------------------------------

fn max_error_voxels(mesh: &m::Mesh, sdf: &dyn Fn([f64; 3]) -> f64, voxel: f64) -> f64 {
    mesh.vertices.iter().map(|&p| sdf(p.map(f64::from)).abs() / voxel).fold(0.0, f64::max)
}

#[test]
fn gpu_fused_sphere_is_within_half_a_voxel_and_watertight() {
    let ctx = common::gpu();
    let (c, r) = ([0.03, -0.02, 0.01], 0.5);
    let cams = icosahedron_cameras(2.0, 256, 300.0);
    let data: Vec<_> = cams.iter().map(|cam| render(cam, Some((c, r)), None, true)).collect();
    let v = 1.4 / 80.0;
    let opts = m::FusionOptions {
        voxel_size: Some(v),
        truncation: Some(2.5 * v),
        depth_max: Some(f32::INFINITY),
        bounds: Some([[-0.7; 3], [0.7; 3]]),
        chunk_size: 24,
        ..Default::default()
    };
    let all = views(&cams, &data, None);
    let plan = m::FusionPlan::new(&all, &opts).expect("plan");
    let (mesh, st, report) = m::extract_with_plan(&ctx, &plan, &all, m::Keep::Largest).expect("fuse");
    println!("{report}\n{st}");
    let err = max_error_voxels(&mesh, &|p| dot(sub(p, c), sub(p, c)).sqrt() - r, v);
    println!("max vertex error {err:.3} voxels");
    assert!(err < 0.5, "max vertex error {err} voxels");
    assert!(st.watertight && st.components == 1 && st.euler_characteristic() == 2, "{st}");
    let bricks = plan.bricks.dims().iter().product::<usize>();
    assert!(report.chunks_meshed < 64, "chunks inside the sphere and in free space must be skipped: {report}");
    assert!(report.bricks_integrated * 4 < bricks, "bricks away from the surface must be skipped: {report}");
    assert!(mesh.colors.iter().filter(|c| c[0] > 200 && c[1] < 80).count() * 10 > mesh.colors.len() * 9);
}

#[test]
fn gpu_fused_box_is_within_half_a_voxel_and_watertight() {
    let ctx = common::gpu();
    let (c, h) = ([0.02, -0.03, 0.015], [0.35, 0.25, 0.3]);
    let cams = icosahedron_cameras(2.0, 256, 300.0);
    let data: Vec<_> = cams.iter().map(|cam| render(cam, None, Some((c, h)), true)).collect();
    let v = 1.2 / 72.0;
    let opts = m::FusionOptions {
        voxel_size: Some(v),
        truncation: Some(1.5 * v),
        depth_max: Some(f32::INFINITY),
        ..Default::default()
    };
    // Default bounds: the box of the back-projected depth, here cut off at 4 to drop the background.
    let opts = m::FusionOptions { depth_max: Some(4.0), ..opts };
    let all = views(&cams, &data, None);
    let plan = m::FusionPlan::new(&all, &opts).expect("plan");
    println!("{}", plan.memory_report());
    let lo = plan.spec.origin;
    assert!(lo.iter().zip(&c).zip(&h).all(|((o, c), h)| *o < c - h && *o > c - h - 0.1), "{lo:?}");
    // Half a voxel at 1.5 voxels of truncation holds on the grid of the CPU test (tests/mesh.rs).
    // (and needs the background, which the cut-off at 4 drops, so free space beside the box is seen).
    let opts = m::FusionOptions { bounds: Some([[-0.6; 3], [0.6; 3]]), depth_max: Some(f32::INFINITY), ..opts };
    let (mesh, st, _) = m::extract_from_depth(&ctx, &all, &opts).expect("fuse");
    let sdf = |p: [f64; 3]| {
        let q: [f64; 3] = std::array::from_fn(|i| (p[i] - c[i]).abs() - h[i]);
        dot(q.map(|x| x.max(0.0)), q.map(|x| x.max(0.0))).sqrt() + q[0].max(q[1]).max(q[2]).min(0.0)
    };
    let err = max_error_voxels(&mesh, &sdf, v);
    println!("{st}; max vertex error {err:.3} voxels");
    assert!(err < 0.5, "max vertex error {err} voxels");
    assert!(st.watertight && st.euler_characteristic() == 2, "{st}");
}

#[test]
fn free_space_option_closes_object_only_depth() {
    // Depth only on the object (0 elsewhere): free space beside the silhouette is unobserved under
    // Open3D's rule; the free-space option observes it.
    let ctx = common::gpu();
    let (c, h) = ([0.0; 3], [0.3, 0.3, 0.3]);
    let cams = icosahedron_cameras(2.0, 128, 150.0);
    let data: Vec<_> = cams.iter().map(|cam| render(cam, None, Some((c, h)), false)).collect();
    let v = 0.02;
    let all = views(&cams, &data, None);
    let base =
        m::FusionOptions { voxel_size: Some(v), truncation: Some(4.0 * v), keep: m::Keep::All, ..Default::default() };
    let (_, off, _) = m::extract_from_depth(&ctx, &all, &base).expect("fuse");
    let opts = m::FusionOptions { free_space: true, keep: m::Keep::Largest, ..base };
    let (mesh, on, _) = m::extract_from_depth(&ctx, &all, &opts).expect("fuse");
    println!("object-only depth, Open3D rule: {off}\nwith free space: {on}");
    assert!(on.watertight && on.components == 1, "{on}");
    let sdf = |p: [f64; 3]| {
        let q: [f64; 3] = std::array::from_fn(|i| (p[i] - c[i]).abs() - h[i]);
        dot(q.map(|x| x.max(0.0)), q.map(|x| x.max(0.0))).sqrt() + q[0].max(q[1]).max(q[2]).min(0.0)
    };
    assert!(max_error_voxels(&mesh, &sdf, v) < 1.0);
}

#[test]
fn masked_gpu_fusion_ignores_masked_out_depth() {
    let ctx = common::gpu();
    let cams = icosahedron_cameras(2.0, 128, 150.0);
    let (c, r) = ([0.0; 3], 0.4);
    let data: Vec<_> = cams.iter().map(|cam| render(cam, Some((c, r)), None, true)).collect();
    // Mask out the right half (x > 0 in the world) of every view's object pixels.
    let masks: Vec<Vec<bool>> = cams
        .iter()
        .zip(&data)
        .map(|(cam, (d, _))| {
            let k = cam.k_f64();
            let un = |p: usize| {
                let (px, py) = ((p % cam.width as usize) as f64 + 0.5, (p / cam.width as usize) as f64 + 0.5);
                let z = f64::from(d[p]);
                let q = [(px - k[0][2]) / k[0][0] * z, (py - k[1][2]) / k[1][1] * z, z];
                let m = cam.viewmat_f64();
                let t = [q[0] - m[0][3], q[1] - m[1][3], q[2] - m[2][3]];
                m[0][0] * t[0] + m[1][0] * t[1] + m[2][0] * t[2]
            };
            (0..d.len()).map(|p| d[p] > 3.0 || un(p) < 0.0).collect()
        })
        .collect();
    let v = 0.025;
    let opts = m::FusionOptions { voxel_size: Some(v), depth_max: Some(3.0), keep: m::Keep::All, ..Default::default() };
    let (mesh, st, report) = m::extract_from_depth(&ctx, &views(&cams, &data, Some(&masks)), &opts).expect("fuse");
    println!("{report}\n{st}");
    let max_x = mesh.vertices.iter().map(|p| p[0]).fold(f32::MIN, f32::max);
    assert!(f64::from(max_x) < 4.0 * v, "a vertex at x = {max_x}: masked-out depth leaked in");
    assert!(mesh.vertices.iter().any(|p| p[0] < -0.3));
}

#[test]
fn empty_volumes_are_clear_errors() {
    let ctx = common::gpu();
    let cams = icosahedron_cameras(2.0, 48, 60.0);
    let data: Vec<_> = cams.iter().map(|cam| render(cam, Some(([0.0; 3], 0.4)), None, false)).collect();
    let all = views(&cams, &data, None);
    let opts = m::FusionOptions { depth_max: Some(1.0), ..Default::default() };
    let err = m::extract_from_depth(&ctx, &all, &opts).expect_err("cut-off below every depth");
    println!("{err}");
    assert!(err.is_empty_volume() && err.to_string().contains("depth cut-off"), "{err}");
    let opts = m::FusionOptions { bounds: Some([[5.0; 3], [6.0; 3]]), ..Default::default() };
    let err = m::extract_from_depth(&ctx, &all, &opts).expect_err("bounds away from the object");
    println!("{err}");
    assert!(err.is_empty_volume() && err.to_string().contains("world-to-camera"), "{err}");
    let zero: Vec<(Vec<f32>, Vec<f32>)> = data.iter().map(|(d, c)| (vec![0.0; d.len()], c.clone())).collect();
    let err = m::extract_from_depth(&ctx, &views(&cams, &zero, None), &Default::default()).expect_err("no depth");
    assert!(err.is_empty_volume(), "{err}");
    let err = m::extract_from_depth(&ctx, &[], &Default::default()).expect_err("no views");
    assert!(matches!(err, gs2m_core::Error::BadInput { .. }), "{err}");
}
