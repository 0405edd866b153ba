//! Image decoding for the Python loaders (PNG, JPEG) through the `image` crate.

use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;

use crate::errors::IntoPy;

/// Decodes an 8-bit image file into a `(H, W, C)` uint8 array, C in {1, 3, 4}.
#[pyfunction]
pub fn read_image<'py>(py: Python<'py>, path: std::path::PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let (data, h, w, c) = py.detach(|| gs2m_core::io::read_image(&path)).py_err()?;
    Ok(PyArray1::from_vec(py, data).reshape([h, w, c])?.into_any())
}
