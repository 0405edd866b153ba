//! `fuse_depth` (depth maps → cleaned mesh on the GPU) and `marching_cubes` (a dense field → mesh).

use std::path::PathBuf;

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::mesh::{self as core, DepthView, FusionOptions, Keep, Mesh};
use gs2m_core::render::Camera;
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::IntoPy;

fn contiguous<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    name: &str,
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> PyResult<&'a [T]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name}: must be a C-contiguous array")))
}

fn mesh_dict<'py>(py: Python<'py>, mesh: Mesh) -> PyResult<Bound<'py, PyDict>> {
    let (nv, nf) = (mesh.vertices.len(), mesh.faces.len());
    let d = PyDict::new(py);
    let flat = |v: Vec<[f32; 3]>| v.into_iter().flatten().collect::<Vec<f32>>();
    d.set_item("vertices", PyArray1::from_vec(py, flat(mesh.vertices)).reshape([nv, 3])?)?;
    d.set_item(
        "faces",
        PyArray1::from_vec(py, mesh.faces.into_iter().flatten().collect::<Vec<u32>>()).reshape([nf, 3])?,
    )?;
    if !mesh.normals.is_empty() {
        d.set_item("normals", PyArray1::from_vec(py, flat(mesh.normals)).reshape([nv, 3])?)?;
    }
    if !mesh.colors.is_empty() {
        d.set_item(
            "colors",
            PyArray1::from_vec(py, mesh.colors.into_iter().flatten().collect::<Vec<u8>>()).reshape([nv, 3])?,
        )?;
    }
    Ok(d)
}

/// Fuses depth maps into a TSDF and extracts the cleaned mesh; see `gs2m.extract_mesh`.
///
/// `log` (a callable taking one string) receives the memory report before fusion starts.
#[pyfunction]
#[pyo3(signature = (depths, ks, viewmats, colors, masks, voxel_size, truncation, depth_max, bounds, free_space, keep_min_faces, out, adapter, log))]
#[allow(clippy::too_many_arguments)]
pub fn fuse_depth<'py>(
    py: Python<'py>,
    depths: Vec<PyReadonlyArray2<'py, f32>>,
    ks: PyReadonlyArray3<'py, f64>,
    viewmats: PyReadonlyArray3<'py, f64>,
    colors: Option<Vec<PyReadonlyArray3<'py, f32>>>,
    masks: Option<Vec<PyReadonlyArray2<'py, bool>>>,
    voxel_size: Option<f64>,
    truncation: Option<f64>,
    depth_max: Option<f32>,
    bounds: Option<[[f64; 3]; 2]>,
    free_space: bool,
    keep_min_faces: Option<usize>,
    out: Option<PathBuf>,
    adapter: Option<&str>,
    log: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let n = depths.len();
    if ks.shape() != [n, 3, 3] || viewmats.shape() != [n, 4, 4] {
        return Err(PyValueError::new_err(format!(
            "cameras: expected K ({n}, 3, 3) and viewmat ({n}, 4, 4) for {n} depth maps, got {:?} and {:?}",
            ks.shape(),
            viewmats.shape()
        )));
    }
    let (kk, vm) = (contiguous("K", &ks)?, contiguous("viewmat", &viewmats)?);
    let cameras: Vec<Camera> = (0..n)
        .map(|i| Camera {
            k: std::array::from_fn(|r| std::array::from_fn(|c| kk[9 * i + 3 * r + c] as f32)),
            viewmat: std::array::from_fn(|r| std::array::from_fn(|c| vm[16 * i + 4 * r + c] as f32)),
            width: depths[i].shape()[1] as u32,
            height: depths[i].shape()[0] as u32,
        })
        .collect();
    let mut views = Vec::with_capacity(n);
    for (i, cam) in cameras.iter().enumerate() {
        views.push(DepthView {
            camera: cam,
            depth: contiguous("depths", &depths[i])?,
            color: match &colors {
                Some(c) => Some(contiguous("colors", &c[i])?),
                None => None,
            },
            mask: match &masks {
                Some(m) => Some(contiguous("masks", &m[i])?),
                None => None,
            },
        });
    }
    let keep = keep_min_faces.map_or(Keep::Largest, Keep::AtLeast);
    let opts = FusionOptions { voxel_size, truncation, depth_max, bounds, free_space, keep, ..Default::default() };
    let started = std::time::Instant::now();
    let plan = py.detach(|| core::FusionPlan::new(&views, &opts)).py_err()?;
    let planning = started.elapsed().as_secs_f64();
    if let Some(log) = &log {
        log.call1((plan.memory_report(),))?;
    }
    let choice = AdapterChoice::resolve(adapter);
    let (mesh, stats, mut report) = py
        .detach(|| {
            let ctx = GpuContext::shared(&choice)?;
            let result = core::extract_with_plan(&ctx, &plan, &views, keep)?;
            if let Some(path) = &out {
                core::write_ply(path, &result.0)?;
            }
            Ok(result)
        })
        .py_err()?;
    report.fusion_seconds += planning;
    let d = mesh_dict(py, mesh)?;
    let s = PyDict::new(py);
    s.set_item("vertices", stats.vertices)?;
    s.set_item("faces", stats.faces)?;
    s.set_item("components", stats.components)?;
    s.set_item("components_before_cleanup", report.raw.components)?;
    s.set_item("watertight", stats.watertight)?;
    s.set_item("boundary_edges", stats.boundary_edges)?;
    s.set_item("non_manifold_edges", stats.non_manifold_edges)?;
    s.set_item("fusion_seconds", report.fusion_seconds)?;
    s.set_item("extraction_seconds", report.extraction_seconds)?;
    s.set_item("voxel_size", plan.spec.voxel_size)?;
    s.set_item("voxel_rule", plan.voxel_rule.describe())?;
    s.set_item("truncation", plan.spec.truncation)?;
    s.set_item("depth_max", plan.rule.max_depth)?;
    s.set_item("dims", plan.spec.dims)?;
    s.set_item("origin", plan.spec.origin)?;
    d.set_item("stats", s)?;
    d.set_item("report", format!("{report}\nafter clean-up: {stats}"))?;
    Ok(d)
}

/// Marching cubes of a dense field `sdf[x, y, z]` (C order) whose sample `(i, j, k)` sits at
/// `origin + (i, j, k) · voxel_size` (inside where `sdf < 0`); returns vertices and faces.
#[pyfunction]
pub fn marching_cubes<'py>(
    py: Python<'py>,
    sdf: PyReadonlyArray3<'py, f32>,
    origin: [f64; 3],
    voxel_size: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let [nx, ny, nz] = [sdf.shape()[0], sdf.shape()[1], sdf.shape()[2]];
    let values = contiguous("sdf", &sdf)?;
    let mesh = py
        .detach(|| {
            // The volume's voxel centres are at origin + (index + 0.5) · voxel_size.
            let corner = origin.map(|o| o - 0.5 * voxel_size);
            let spec = core::VolumeSpec::new(corner, voxel_size, [nx, ny, nz], voxel_size)?;
            let region = core::ChunkRegion { offset: [0; 3], dims: [nx, ny, nz] };
            let mut chunk = core::TsdfChunk::new(spec, region);
            chunk.weight.fill(1.0);
            for z in 0..nz {
                for y in 0..ny {
                    for x in 0..nx {
                        chunk.tsdf[x + nx * (y + ny * z)] = values[(x * ny + y) * nz + z];
                    }
                }
            }
            let mut builder = core::MeshBuilder::new();
            builder.add(core::extract_chunk(&chunk)?);
            builder.finish()
        })
        .py_err()?;
    mesh_dict(py, mesh)
}
