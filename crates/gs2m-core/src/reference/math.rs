//! Small f64 matrix helpers for the reference: quaternion → rotation (spec §1 step 2) and the
//! backward of that map and of the quaternion normalisation.

use glam::{DMat3, DVec3};

/// A 3×3 matrix from its rows (glam stores columns).
pub(crate) fn mat3_from_rows(r: [[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols_array_2d(&r).transpose()
}

/// Element (row i, column j).
pub(crate) fn at(m: &DMat3, i: usize, j: usize) -> f64 {
    m.col(j)[i]
}

/// The outer product a·bᵀ.
pub(crate) fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

/// q / |q| and |q| for a quaternion (w, x, y, z).
pub(crate) fn normalize_quat(q: [f64; 4]) -> ([f64; 4], f64) {
    let len = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    assert!(len > 0.0, "zero quaternion");
    ([q[0] / len, q[1] / len, q[2] / len, q[3] / len], len)
}

/// Backward of q̂ = q/|q|: dq = (dq̂ − q̂ (q̂·dq̂)) / |q|.
pub(crate) fn normalize_quat_backward(qhat: [f64; 4], len: f64, dqhat: [f64; 4]) -> [f64; 4] {
    let dot: f64 = (0..4).map(|i| qhat[i] * dqhat[i]).sum();
    [0, 1, 2, 3].map(|i| (dqhat[i] - qhat[i] * dot) / len)
}

/// The spec's rotation matrix of a unit quaternion (w, x, y, z).
pub(crate) fn quat_to_rotmat(q: [f64; 4]) -> DMat3 {
    let [w, x, y, z] = q;
    mat3_from_rows([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ])
}

/// Backward of [`quat_to_rotmat`]: dL/dq̂ from dL/dRq (the formula read as a polynomial in q̂).
pub(crate) fn quat_to_rotmat_backward(q: [f64; 4], d: &DMat3) -> [f64; 4] {
    let [w, x, y, z] = q;
    let g = |i, j| at(d, i, j);
    let dw = 2.0 * (-z * g(0, 1) + y * g(0, 2) + z * g(1, 0) - x * g(1, 2) - y * g(2, 0) + x * g(2, 1));
    let dx = 2.0
        * (y * g(0, 1) + z * g(0, 2) + y * g(1, 0) - 2.0 * x * g(1, 1) - w * g(1, 2) + z * g(2, 0) + w * g(2, 1)
            - 2.0 * x * g(2, 2));
    let dy = 2.0
        * (-2.0 * y * g(0, 0) + x * g(0, 1) + w * g(0, 2) + x * g(1, 0) + z * g(1, 2) - w * g(2, 0) + z * g(2, 1)
            - 2.0 * y * g(2, 2));
    let dz = 2.0
        * (-2.0 * z * g(0, 0) - w * g(0, 1) + x * g(0, 2) + w * g(1, 0) - 2.0 * z * g(1, 1)
            + y * g(1, 2)
            + x * g(2, 0)
            + y * g(2, 1));
    [dw, dx, dy, dz]
}
