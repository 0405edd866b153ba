//! `render` and `render_backward`: numpy arrays in, dicts of numpy arrays out.

use gs2m_core::gpu::{AdapterChoice, GpuContext};
use gs2m_core::render::{self as core, Camera, GBufferGrads, RenderOptions, Splats};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{camera, slice, Arr};
use crate::errors::IntoPy;

/// The arguments both functions share, converted.
struct Inputs<'a> {
    splats: Splats<'a>,
    camera: Camera,
    opts: RenderOptions,
}

#[allow(clippy::too_many_arguments)]
fn inputs<'a>(
    means: &'a Arr<'_>,
    quats: &'a Arr<'_>,
    scales: &'a Arr<'_>,
    opacities: &'a Arr<'_>,
    colors: &'a Arr<'_>,
    num_coeffs: usize,
    sh_degree: Option<u32>,
    features: &'a Option<Arr<'_>>,
    viewmat: &Arr<'_>,
    k: &Arr<'_>,
    width: u32,
    height: u32,
    background: Option<[f32; 3]>,
    near: f32,
    far: f32,
) -> PyResult<Inputs<'a>> {
    let (features, num_features) = match features {
        Some(f) => (slice("features", f)?, f.shape().last().copied().unwrap_or(0)),
        None => (&[][..], 0),
    };
    Ok(Inputs {
        splats: Splats {
            means: slice("means", means)?,
            quats: slice("quats", quats)?,
            scales: slice("scales", scales)?,
            opacities: slice("opacities", opacities)?,
            colors: slice("colors", colors)?,
            num_coeffs,
            sh_degree,
            features,
            num_features,
        },
        camera: camera(k, viewmat, width, height)?,
        opts: RenderOptions { near, far, background, observe: true },
    })
}

pub fn array<'py>(py: Python<'py>, data: Vec<f32>, shape: &[usize]) -> PyResult<Bound<'py, PyAny>> {
    Ok(PyArray1::from_vec(py, data).reshape(shape.to_vec())?.into_any())
}

/// Renders the G-buffer; see `gs2m.render` for the documented public function.
#[pyfunction]
#[pyo3(signature = (means, quats, scales, opacities, colors, num_coeffs, sh_degree, features, viewmat, k, width, height, background, near, far, adapter))]
#[allow(clippy::too_many_arguments)]
pub fn render<'py>(
    py: Python<'py>,
    means: Arr<'py>,
    quats: Arr<'py>,
    scales: Arr<'py>,
    opacities: Arr<'py>,
    colors: Arr<'py>,
    num_coeffs: usize,
    sh_degree: Option<u32>,
    features: Option<Arr<'py>>,
    viewmat: Arr<'py>,
    k: Arr<'py>,
    width: u32,
    height: u32,
    background: Option<[f32; 3]>,
    near: f32,
    far: f32,
    adapter: Option<&str>,
) -> PyResult<Bound<'py, PyDict>> {
    let inp = inputs(
        &means, &quats, &scales, &opacities, &colors, num_coeffs, sh_degree, &features, &viewmat, &k, width, height,
        background, near, far,
    )?;
    let choice = AdapterChoice::resolve(adapter);
    let out = py
        .detach(|| {
            GpuContext::shared(&choice).and_then(|ctx| core::render_host(&ctx, &inp.splats, &inp.camera, &inp.opts))
        })
        .py_err()?;
    gbuffer_dict(py, out, features.is_some().then_some(inp.splats.num_features))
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

fn grad_map(grads: &Bound<'_, PyDict>, key: &str) -> PyResult<Vec<f32>> {
    match grads.get_item(key)? {
        None => Ok(Vec::new()),
        Some(v) if v.is_none() => Ok(Vec::new()),
        Some(v) => {
            let a: Arr<'_> = v
                .extract()
                .map_err(|_| PyValueError::new_err(format!("grad_outputs['{key}']: expected a float32 array")))?;
            Ok(slice(key, &a)?.to_vec())
        }
    }
}

/// Gradients of Σ grad_outputs ⊙ outputs; see `gs2m.render_backward`.
#[pyfunction]
#[pyo3(signature = (means, quats, scales, opacities, colors, num_coeffs, sh_degree, features, viewmat, k, width, height, background, near, far, adapter, grad_outputs))]
#[allow(clippy::too_many_arguments)]
pub fn render_backward<'py>(
    py: Python<'py>,
    means: Arr<'py>,
    quats: Arr<'py>,
    scales: Arr<'py>,
    opacities: Arr<'py>,
    colors: Arr<'py>,
    num_coeffs: usize,
    sh_degree: Option<u32>,
    features: Option<Arr<'py>>,
    viewmat: Arr<'py>,
    k: Arr<'py>,
    width: u32,
    height: u32,
    background: Option<[f32; 3]>,
    near: f32,
    far: f32,
    adapter: Option<&str>,
    grad_outputs: Bound<'py, PyDict>,
) -> PyResult<Bound<'py, PyDict>> {
    let inp = inputs(
        &means, &quats, &scales, &opacities, &colors, num_coeffs, sh_degree, &features, &viewmat, &k, width, height,
        background, near, far,
    )?;
    for key in grad_outputs.keys() {
        let key: String = key.extract()?;
        if !["color", "alpha", "depth", "normal", "distance", "features"].contains(&key.as_str()) {
            return Err(PyValueError::new_err(format!(
                "grad_outputs: unknown key '{key}' (expected color, alpha, depth, normal, distance, features)"
            )));
        }
    }
    let grads = GBufferGrads {
        color: grad_map(&grad_outputs, "color")?,
        alpha: grad_map(&grad_outputs, "alpha")?,
        depth: grad_map(&grad_outputs, "depth")?,
        normal: grad_map(&grad_outputs, "normal")?,
        distance: grad_map(&grad_outputs, "distance")?,
        features: grad_map(&grad_outputs, "features")?,
    };
    let choice = AdapterChoice::resolve(adapter);
    let g = py
        .detach(|| {
            GpuContext::shared(&choice)
                .and_then(|ctx| core::render_backward_host(&ctx, &inp.splats, &inp.camera, &inp.opts, &grads))
        })
        .py_err()?;
    let n = inp.splats.len();
    let d = PyDict::new(py);
    d.set_item("means", array(py, g.means, &[n, 3])?)?;
    d.set_item("quats", array(py, g.quats, &[n, 4])?)?;
    d.set_item("scales", array(py, g.scales, &[n, 3])?)?;
    d.set_item("opacities", array(py, g.opacities, &[n])?)?;
    let colors_shape = if sh_degree.is_some() { vec![n, num_coeffs, 3] } else { vec![n, 3] };
    d.set_item("colors", array(py, g.colors, &colors_shape)?)?;
    if features.is_some() {
        d.set_item("features", array(py, g.features, &[n, inp.splats.num_features])?)?;
    }
    d.set_item("means2d", array(py, g.means2d, &[n, 2])?)?;
    d.set_item("means2d_abs", array(py, g.means2d_abs, &[n, 2])?)?;
    Ok(d)
}
