//! `render` and `render_backward`: numpy arrays in, dicts of numpy arrays out.

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::render::{self as core, Camera, GBufferGrads, RenderOptions, Splats};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{slice, Arr, CameraArgs};
use crate::errors::IntoPy;

/// A scene as `gs2m.rendering` passes it: a dict of the splats' arrays (float32, C order, shapes
/// checked there) and how their colours read (`sh_degree`: None for RGB).
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct SceneArgs<'py> {
    means: Arr<'py>,
    quats: Arr<'py>,
    scales: Arr<'py>,
    opacities: Arr<'py>,
    colors: Arr<'py>,
    sh_degree: Option<u32>,
    features: Option<Arr<'py>>,
}

/// A view as `gs2m.rendering` passes it: the camera and the render options.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct ViewArgs<'py> {
    camera: CameraArgs<'py>,
    background: Option<[f32; 3]>,
    near: f32,
    far: f32,
}

impl<'py> SceneArgs<'py> {
    /// The core's view of the arrays (SH coefficients per Gaussian from the colours' shape).
    fn splats(&self) -> PyResult<Splats<'_>> {
        let (features, num_features) = match &self.features {
            Some(f) => (slice("features", f)?, f.shape().last().copied().unwrap_or(0)),
            None => (&[][..], 0),
        };
        Ok(Splats {
            means: slice("means", &self.means)?,
            quats: slice("quats", &self.quats)?,
            scales: slice("scales", &self.scales)?,
            opacities: slice("opacities", &self.opacities)?,
            colors: slice("colors", &self.colors)?,
            num_coeffs: if self.sh_degree.is_some() { self.colors.shape().get(1).copied().unwrap_or(1) } else { 1 },
            sh_degree: self.sh_degree,
            features,
            num_features,
        })
    }
}

impl ViewArgs<'_> {
    fn camera(&self) -> PyResult<Camera> {
        self.camera.camera()
    }

    fn options(&self) -> RenderOptions {
        RenderOptions {
            near: self.near,
            far: self.far,
            background: self.background,
            observe: true,
            first_surface: None,
        }
    }
}

pub fn array<'py>(py: Python<'py>, data: Vec<f32>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data).reshape(shape.to_vec())?.into_any())
}

/// Renders the G-buffer; see `gs2m.render` for the documented public function.
#[pyfunction]
#[pyo3(signature = (scene, view, adapter=None))]
pub fn render<'py>(
    py: Python<'py>,
    scene: SceneArgs<'py>,
    view: ViewArgs<'py>,
    adapter: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let (splats, camera, opts) = (scene.splats()?, view.camera()?, view.options());
    let choice = AdapterChoice::resolve(adapter);
    let out = py
        .detach(|| GpuContext::shared(&choice).and_then(|ctx| core::render_host(&ctx, &splats, &camera, &opts)))
        .py_err()?;
    gbuffer_dict(py, out, scene.features.is_some().then_some(splats.num_features))
}

/// The G-buffer maps as a dict of numpy arrays (`features` only when `num_features` is given).
pub fn gbuffer_dict<'py>(
    py: Python<'py>,
    out: core::GBuffer,
    num_features: Option<usize>,
) -> PyResult<Bound<'py, PyDict>> {
    let (h, w) = (out.height, out.width);
    let d = PyDict::new(py);
    d.set_item("color", array(py, out.color, &[h, w, 3])?)?;
    d.set_item("alpha", array(py, out.alpha, &[h, w])?)?;
    d.set_item("depth", array(py, out.depth, &[h, w])?)?;
    d.set_item("normal", array(py, out.normal, &[h, w, 3])?)?;
    d.set_item("distance", array(py, out.distance, &[h, w])?)?;
    if let Some(f) = num_features {
        d.set_item("features", array(py, out.features, &[h, w, f])?)?;
    }
    d.set_item("radii", PyArray1::from_vec(py, out.radii.iter().map(|&r| r as i32).collect()))?;
    d.set_item("visible", PyArray1::from_vec(py, out.visible.iter().map(|&v| v as i32).collect()))?;
    Ok(d)
}

/// The gradient maps of `grad_outputs` (float32 arrays by map name; a missing or None map is
/// zero), each checked to have its map's shape.
fn grad_maps(grad_outputs: &Bound<'_, PyDict>, height: u32, width: u32, num_features: usize) -> PyResult<GBufferGrads> {
    let mut grads = GBufferGrads::default();
    let names = || GBufferGrads::MAPS.map(|(n, _)| n).join(", ");
    for (key, value) in grad_outputs.iter() {
        let key: String = key.extract()?;
        let Some((map, per)) = grads.map_mut(&key) else {
            return Err(PyValueError::new_err(format!(
                "grad_outputs: unknown key '{key}' (expected one of {})",
                names()
            )));
        };
        if value.is_none() {
            continue;
        }
        let a: Arr<'_> = value
            .extract()
            .map_err(|_| PyValueError::new_err(format!("grad_outputs['{key}']: expected a float32 array")))?;
        // One-channel maps are [H, W]; the others (features too, even at one) [H, W, C].
        let want: Vec<usize> = match per {
            Some(1) => vec![height as usize, width as usize],
            per => vec![height as usize, width as usize, per.unwrap_or(num_features)],
        };
        if a.shape() != want.as_slice() {
            return Err(PyValueError::new_err(format!(
                "grad_outputs['{key}']: expected shape {want:?}, got {:?}",
                a.shape()
            )));
        }
        *map = slice(&key, &a)?.to_vec();
    }
    Ok(grads)
}

/// Gradients of Σ grad_outputs ⊙ outputs; see `gs2m.render_backward`.
#[pyfunction]
#[pyo3(signature = (scene, view, grad_outputs, adapter=None))]
pub fn render_backward<'py>(
    py: Python<'py>,
    scene: SceneArgs<'py>,
    view: ViewArgs<'py>,
    grad_outputs: Bound<'py, PyDict>,
    adapter: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let (splats, camera, opts) = (scene.splats()?, view.camera()?, view.options());
    let grads = grad_maps(&grad_outputs, camera.height, camera.width, splats.num_features)?;
    let choice = AdapterChoice::resolve(adapter);
    let g = py
        .detach(|| {
            GpuContext::shared(&choice)
                .and_then(|ctx| core::render_backward_host(&ctx, &splats, &camera, &opts, &grads))
        })
        .py_err()?;
    let n = splats.len();
    let d = PyDict::new(py);
    d.set_item("means", array(py, g.means, &[n, 3])?)?;
    d.set_item("quats", array(py, g.quats, &[n, 4])?)?;
    d.set_item("scales", array(py, g.scales, &[n, 3])?)?;
    d.set_item("opacities", array(py, g.opacities, &[n])?)?;
    let colors_shape = if scene.sh_degree.is_some() { vec![n, splats.num_coeffs, 3] } else { vec![n, 3] };
    d.set_item("colors", array(py, g.colors, &colors_shape)?)?;
    if scene.features.is_some() {
        d.set_item("features", array(py, g.features, &[n, splats.num_features])?)?;
    }
    d.set_item("means2d", array(py, g.means2d, &[n, 2])?)?;
    d.set_item("means2d_abs", array(py, g.means2d_abs, &[n, 2])?)?;
    Ok(d)
}
