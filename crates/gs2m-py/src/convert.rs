//! numpy ↔ core conversions shared by the binding files.

use gs2m_core::render::Camera;
use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// A read-only float32 array of any shape.
pub type Arr<'py> = PyReadonlyArrayDyn<'py, f32>;

/// The array's values; it must be C-contiguous (the Python layer makes it so).
pub fn slice<'a>(name: &str, a: &'a Arr<'_>) -> PyResult<&'a [f32]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name}: must be a C-contiguous float32 array")))
}

/// The array's values, checked to hold `len` of them when given.
pub fn floats(name: &str, a: &Arr<'_>, len: Option<usize>) -> PyResult<Vec<f32>> {
    let s = slice(name, a)?;
    if let Some(n) = len {
        if s.len() != n {
            return Err(PyValueError::new_err(format!("{name}: expected {n} values, got shape {:?}", a.shape())));
        }
    }
    Ok(s.to_vec())
}

/// A camera as Python passes it (`gs2m.cameras.core_camera`): a dict of K (3, 3) and viewmat
/// (4, 4) as float32 arrays, width and height: the one camera type across the boundary.
#[derive(FromPyObject)]
#[pyo3(from_item_all)]
pub struct CameraArgs<'py> {
    #[pyo3(item("K"))]
    k: Arr<'py>,
    viewmat: Arr<'py>,
    width: u32,
    height: u32,
}

impl CameraArgs<'_> {
    /// The core's camera.
    pub fn camera(&self) -> PyResult<Camera> {
        let (k, v) = (floats("K", &self.k, Some(9))?, floats("viewmat", &self.viewmat, Some(16))?);
        Ok(Camera {
            viewmat: std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c])),
            k: std::array::from_fn(|r| std::array::from_fn(|c| k[3 * r + c])),
            width: self.width,
            height: self.height,
        })
    }
}
