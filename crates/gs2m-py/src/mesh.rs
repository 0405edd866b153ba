//! `fuse_depth` (depth maps → cleaned mesh on the GPU) and `marching_cubes` (a dense field → mesh).

use std::path::PathBuf;

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::mesh::{self as core, DepthView, FusionOptions, Keep, Mesh};

use crate::convert::CameraArgs;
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

/// One depth view as `gs2m.mesh` passes it: camera, z-depth [H, W], colour [H, W, 3], mask.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct DepthViewArgs<'py> {
    camera: CameraArgs<'py>,
    depth: PyReadonlyArray2<'py, f32>,
    color: Option<PyReadonlyArray3<'py, f32>>,
    mask: Option<PyReadonlyArray2<'py, bool>>,
}

/// The fusion options as `gs2m.mesh` passes them (None: the core's default).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct FusionArgs {
    voxel_size: Option<f64>,
    truncation: Option<f64>,
    depth_max: Option<f32>,
    bounds: Option<[[f64; 3]; 2]>,
    free_space: bool,
    keep_min_faces: Option<usize>,
}

impl FusionArgs {
    fn options(&self) -> FusionOptions {
        FusionOptions {
            voxel_size: self.voxel_size,
            truncation: self.truncation,
            depth_max: self.depth_max,
            bounds: self.bounds,
            free_space: self.free_space,
            keep: self.keep_min_faces.map_or(Keep::Largest, Keep::AtLeast),
            ..Default::default()
        }
    }
}

/// Fuses depth maps into a TSDF and extracts the cleaned mesh (`core::fuse`); see
/// `gs2m.extract_mesh`. `log` (a callable taking one string) receives the plan's memory report
/// before fusion starts.
#[pyfunction]
#[pyo3(signature = (views, options, out=None, adapter=None, log=None))]
pub fn fuse_depth<'py>(
    py: Python<'py>,
    views: Vec<DepthViewArgs<'py>>,
    options: FusionArgs,
    out: Option<PathBuf>,
    adapter: Option<&str>,
    log: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let cameras = views.iter().map(|v| v.camera.camera()).collect::<PyResult<Vec<Camera>>>()?;
    let depth_views = views
        .iter()
        .zip(&cameras)
        .map(|(v, camera)| {
            Ok(DepthView {
                camera,
                depth: contiguous("depth", &v.depth)?,
                color: v.color.as_ref().map(|c| contiguous("color", c)).transpose()?,
                mask: v.mask.as_ref().map(|m| contiguous("mask", m)).transpose()?,
            })
        })
        .collect::<PyResult<Vec<_>>>()?;
    let opts = options.options();
    let choice = AdapterChoice::resolve(adapter);
    let fused = py
        .detach(|| {
            let ctx = GpuContext::shared(&choice)?;
            let mut on_plan = |plan: &core::FusionPlan| match &log {
                Some(log) => Python::attach(|py| log.call1(py, (plan.memory_report(),)).map(drop))
                    .map_err(|e| gs2m_core::Error::bad_input("log", e.to_string())),
                None => Ok(()),
            };
            core::fuse(&ctx, &depth_views, &opts, &mut on_plan, out.as_deref())
        })
        .py_err()?;
    let core::Fused { mesh, stats, report, plan } = fused;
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
