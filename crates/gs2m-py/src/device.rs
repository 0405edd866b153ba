//! Adapter listing and the report of the adapter gs2m uses.

use gs2m_core::gpu::{list_adapters as core_list, AdapterChoice, AdapterReport, GpuContext};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::IntoPy;

fn to_dict<'py>(py: Python<'py>, r: &AdapterReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &r.name)?;
    d.set_item("backend", &r.backend)?;
    d.set_item("device_type", &r.device_type)?;
    d.set_item("driver", &r.driver)?;
    d.set_item("features_available", &r.features_available)?;
    d.set_item("features_enabled", &r.features_enabled)?;
    let limits = PyDict::new(py);
    for (k, v) in &r.limits {
        limits.set_item(k, v)?;
    }
    d.set_item("limits", limits)?;
    Ok(d)
}

/// Report of the adapter `adapter` (or `GS2M_ADAPTER`, or auto) resolves to; opens it if needed.
#[pyfunction]
#[pyo3(signature = (adapter=None))]
pub fn adapter_info<'py>(py: Python<'py>, adapter: Option<&str>) -> PyResult<Bound<'py, PyDict>> {
    let choice = AdapterChoice::resolve(adapter);
    let ctx = py.detach(|| GpuContext::shared(&choice)).py_err()?;
    to_dict(py, &ctx.report)
}

/// Reports of every adapter found on the native backends.
#[pyfunction]
pub fn list_adapters(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    let all = py.detach(core_list);
    all.iter().map(|r| to_dict(py, r)).collect()
}
