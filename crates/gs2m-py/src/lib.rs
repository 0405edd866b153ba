//! `gs2m._core`: the native module behind the `gs2m` package. Thin conversions only: every
//! function extracts numpy arrays, runs the gs2m-core call with the GIL released, and converts
//! back; errors become the exception classes of `gs2m.errors`.

mod convert;
mod device;
mod errors;
mod image;
mod mesh;
mod render;
mod train;

use pyo3::prelude::*;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(device::adapter_info, m)?)?;
    m.add_function(wrap_pyfunction!(device::list_adapters, m)?)?;
    m.add_function(wrap_pyfunction!(render::render, m)?)?;
    m.add_function(wrap_pyfunction!(render::render_backward, m)?)?;
    m.add_function(wrap_pyfunction!(image::read_image, m)?)?;
    m.add_class::<train::PyTrainer>()?;
    m.add_function(wrap_pyfunction!(train::train_config_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(mesh::fuse_depth, m)?)?;
    m.add_function(wrap_pyfunction!(mesh::marching_cubes, m)?)?;
    Ok(())
}
