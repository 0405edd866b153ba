//! gs2m-core errors → the Python exception classes defined in `gs2m/errors.py`.

use gs2m_core::Error;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError};
use pyo3::prelude::*;
use pyo3::types::PyType;

/// The `gs2m.errors` class name for each failure kind.
fn class_name(err: &Error) -> &'static str {
    match err {
        Error::NoAdapter { .. } | Error::AdapterNotFound { .. } | Error::RequestDevice { .. } => "AdapterError",
        Error::OutOfMemory { .. } => "GpuMemoryError",
        Error::DeviceLost(_) => "DeviceLostError",
        Error::Validation { .. } | Error::Shader { .. } => "GpuError",
        Error::BadInput { .. } => "InputError",
        Error::Io { .. } => "OSError",
    }
}

/// Converts a core error into the matching Python exception.
pub fn to_py(err: Error) -> PyErr {
    let message = err.to_string();
    if let Error::Io { source, .. } = &err {
        return match source.kind() {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(message),
            _ => PyOSError::new_err(message),
        };
    }
    let name = class_name(&err);
    Python::attach(|py| {
        let class = py.import("gs2m.errors").and_then(|m| m.getattr(name)).and_then(|c| Ok(c.cast_into::<PyType>()?));
        match class {
            Ok(class) => PyErr::from_type(class, message),
            Err(_) => PyRuntimeError::new_err(message),
        }
    })
}

/// `?`-friendly conversion of core results.
pub trait IntoPy<T> {
    /// Maps the error to its Python exception.
    fn py_err(self) -> PyResult<T>;
}

impl<T> IntoPy<T> for gs2m_core::Result<T> {
    fn py_err(self) -> PyResult<T> {
        self.map_err(to_py)
    }
}
