//! `_core.Trainer`: a training run held by Python; see `gs2m.Trainer` for the documented class.

use std::path::PathBuf;
use std::sync::Arc;

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::train::config::Field;
use gs2m_core::train::params::GROUPS;
use gs2m_core::train::{Background, Dataset, TrainConfig, Trainer, View};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{floats, Arr, CameraArgs};
use crate::errors::IntoPy;

/// Sets the fields of `TrainConfig` named in `d`; an unknown key is an error naming it.
fn config(d: &Bound<'_, PyDict>) -> PyResult<TrainConfig> {
    let mut c = TrainConfig::default();
    for (key, value) in d.iter() {
        let key: String = key.extract()?;
        match c.field_mut(&key) {
            Some(Field::U32(f)) => *f = value.extract()?,
            Some(Field::U64(f)) => *f = value.extract()?,
            Some(Field::Usize(f)) => *f = value.extract()?,
            Some(Field::F32(f)) => *f = value.extract()?,
            Some(Field::Bool(f)) => *f = value.extract()?,
            Some(Field::Background(f)) => {
                let name: String = value.extract()?;
                *f = Background::from_name(&name).ok_or_else(|| {
                    PyValueError::new_err(format!("background: expected 'black', 'white' or 'random', got {name:?}"))
                })?;
            }
            None => return Err(PyValueError::new_err(format!("TrainConfig: unknown field {key:?}"))),
        }
    }
    Ok(c)
}

/// `TrainConfig`'s fields and defaults in declaration order: the source of `gs2m.TrainConfig`'s.
#[pyfunction]
pub fn train_config_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let mut c = TrainConfig::default();
    let d = PyDict::new(py);
    for (name, field) in c.fields_mut() {
        match field {
            Field::U32(f) => d.set_item(name, *f)?,
            Field::U64(f) => d.set_item(name, *f)?,
            Field::Usize(f) => d.set_item(name, *f)?,
            // Through the shortest decimal of the f32, so Python shows 1.6e-4, not 0.000159999…
            Field::F32(f) => d.set_item(name, f.to_string().parse::<f64>().unwrap_or(f64::from(*f)))?,
            Field::Bool(f) => d.set_item(name, *f)?,
            Field::Background(f) => d.set_item(name, f.name())?,
        }
    }
    Ok(d)
}

/// One training view as Python passes it (`gs2m.training._views`): its camera, name, image
/// [H, W, 3], mask [H, W] and NCC gray image, as a dict.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct ViewArgs<'py> {
    camera: CameraArgs<'py>,
    name: String,
    image: Arr<'py>,
    mask: Option<Arr<'py>>,
    gray: Option<Arr<'py>>,
}

/// Builds the core dataset from per-view tuples; `gray` is at `ncc_scale` times the image size.
fn dataset(
    views: Vec<ViewArgs<'_>>,
    points: Option<Arr<'_>>,
    colors: Option<Arr<'_>>,
    ncc_scale: u32,
) -> PyResult<Dataset> {
    let mut data = Dataset { ncc_scale, ..Default::default() };
    for ViewArgs { camera, name, image, mask, gray } in views {
        let camera = camera.camera()?;
        let pixels = (camera.width * camera.height) as usize;
        data.views.push(View {
            camera,
            image: floats(&format!("image of view '{name}'"), &image, Some(3 * pixels))?,
            mask: mask.map(|m| floats(&format!("mask of view '{name}'"), &m, Some(pixels))).transpose()?,
            // Sized by Dataset::validate, whose error names the view and the scale.
            gray: gray.map(|g| floats(&format!("gray image of view '{name}'"), &g, None)).transpose()?,
            name,
        });
    }
    if let (Some(p), Some(c)) = (points, colors) {
        let (p, c) = (floats("points", &p, None)?, floats("point_colors", &c, None)?);
        data.points = p.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
        data.point_colors = c.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
    }
    Ok(data)
}

/// A training run (see `gs2m.Trainer`).
#[pyclass(name = "Trainer", module = "gs2m._core")]
pub struct PyTrainer {
    inner: Trainer,
}

#[pymethods]
impl PyTrainer {
    /// Starts a run (or resumes one when `checkpoint` is given); `profile` opens a device of its
    /// own that times every compute pass.
    #[new]
    #[pyo3(signature = (views, points, point_colors, config, adapter=None, checkpoint=None, ncc_scale=1, profile=false))]
    #[allow(clippy::too_many_arguments)] // the Python signature
    fn new(
        py: Python<'_>,
        views: Vec<ViewArgs<'_>>,
        points: Option<Arr<'_>>,
        point_colors: Option<Arr<'_>>,
        config: Bound<'_, PyDict>,
        adapter: Option<&str>,
        checkpoint: Option<PathBuf>,
        ncc_scale: u32,
        profile: bool,
    ) -> PyResult<Self> {
        let data = dataset(views, points, point_colors, ncc_scale)?;
        let cfg = self::config(&config)?;
        let choice = AdapterChoice::resolve(adapter);
        let inner = py
            .detach(|| {
                let ctx = match profile {
                    true => Arc::new(GpuContext::new_profiled(&choice)?),
                    false => GpuContext::shared(&choice)?,
                };
                match checkpoint {
                    Some(path) => Trainer::resume(ctx, data, cfg, &path),
                    None => Trainer::new(ctx, data, cfg),
                }
            })
            .py_err()?;
        Ok(Self { inner })
    }

    /// One iteration; a dict of loss terms.
    fn step<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = &mut self.inner;
        let r = py.detach(|| inner.step()).py_err()?;
        let d = PyDict::new(py);
        d.set_item("iteration", r.iteration)?;
        d.set_item("loss", r.loss)?;
        d.set_item("l1", r.l1)?;
        d.set_item("ssim", r.ssim)?;
        d.set_item("alpha_bce", r.alpha_bce)?;
        d.set_item("plane", r.plane)?;
        d.set_item("depth_normal", r.depth_normal)?;
        d.set_item("multiview", r.multiview)?;
        d.set_item("roughness", r.roughness)?;
        d.set_item("smoothness", r.smoothness)?;
        d.set_item("num_gaussians", r.num_gaussians)?;
        Ok(d)
    }

    /// The last step's milliseconds per pass label (GPU time summed over the passes of a kernel,
    /// "refine" the wall time of densification); empty unless the run profiles.
    fn last_profile<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (label, ms) in self.inner.last_profile() {
            let sum: f64 = d.get_item(label)?.map(|v| v.extract()).transpose()?.unwrap_or(0.0);
            d.set_item(label, sum + ms)?;
        }
        Ok(d)
    }

    /// Renders the current scene; the same maps as `gs2m.render`, plus the material maps (albedo,
    /// roughness, metallic, diffuse, specular, pbr) when the run has materials. `first_surface`:
    /// the depth map's kind (see `RenderOptions::first_surface`).
    #[pyo3(signature = (camera, background=None, first_surface=None))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        camera: CameraArgs<'py>,
        background: Option<[f32; 3]>,
        first_surface: Option<f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let cam = camera.camera()?;
        let inner = &self.inner;
        let (out, maps) =
            py.detach(|| cam.validate().and_then(|_| inner.render(&cam, background, first_surface))).py_err()?;
        let (h, w) = (out.height, out.width);
        let d = crate::render::gbuffer_dict(py, out, None)?;
        if let Some(m) = maps {
            for (key, data, c) in [
                ("albedo", m.albedo, 3),
                ("roughness", m.roughness, 1),
                ("metallic", m.metallic, 1),
                ("diffuse", m.diffuse, 3),
                ("specular", m.specular, 3),
                ("pbr", m.pbr, 3),
            ] {
                let shape: &[usize] = if c == 1 { &[h, w] } else { &[h, w, c] };
                d.set_item(key, crate::render::array(py, data, shape)?)?;
            }
        }
        Ok(d)
    }

    /// The learned environment as an equirectangular `[width/2, width, 3]` float32 array of
    /// linear radiance (+Y up in the top row), or None without materials.
    #[pyo3(signature = (width=512))]
    fn environment<'py>(&self, py: Python<'py>, width: u32) -> PyResult<Option<Bound<'py, PyAny>>> {
        let inner = &self.inner;
        let env = py.detach(|| inner.environment(width)).py_err()?;
        env.map(|e| crate::render::array(py, e, &[(width / 2) as usize, width as usize, 3])).transpose()
    }

    /// The Gaussians' raw parameters, read back: a dict of float32 arrays named as the core's
    /// groups (`means` [N, 3], `quats` [N, 4], `log_scales` [N, 3], `logits` [N], `sh_dc` [N, 3]).
    fn gaussians<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let inner = &self.inner;
        // What a viewer draws: the geometry, the opacity and the DC colour (not SH rest, materials).
        let wanted: Vec<usize> = (0..GROUPS.len())
            .filter(|&g| matches!(GROUPS[g].0, "means" | "quats" | "log_scales" | "logits" | "sh_dc"))
            .collect();
        let groups =
            py.detach(|| wanted.iter().map(|&g| inner.read_group(g)).collect::<Result<Vec<_>, _>>()).py_err()?;
        let (n, d) = (inner.num_gaussians(), PyDict::new(py));
        for (&g, data) in wanted.iter().zip(groups) {
            let (name, width) = GROUPS[g];
            let shape: &[usize] = if width == 1 { &[n] } else { &[n, width] };
            d.set_item(name, crate::render::array(py, data, shape)?)?;
        }
        Ok(d)
    }

    /// Writes a checkpoint atomically.
    fn save_checkpoint(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let inner = &self.inner;
        py.detach(|| inner.save_checkpoint(&path)).py_err()
    }

    /// Writes the scene as an INRIA 3DGS splat PLY, atomically.
    fn export_splats(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let inner = &self.inner;
        py.detach(|| inner.export_splats(&path)).py_err()
    }

    /// Iterations completed.
    #[getter]
    fn iteration(&self) -> u32 {
        self.inner.iteration()
    }

    /// Gaussians in the scene.
    #[getter]
    fn num_gaussians(&self) -> usize {
        self.inner.num_gaussians()
    }

    /// Scene extent (camera-centre radius × 1.1).
    #[getter]
    fn extent(&self) -> f32 {
        self.inner.extent()
    }
}
