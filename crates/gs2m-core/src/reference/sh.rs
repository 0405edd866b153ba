//! Real spherical harmonics up to degree 3 with the basis, ordering and signs of 3DGS's
//! `eval_sh` (spec §1 step 8), and their analytic backward.

/// Y0.
pub const SH_C0: f64 = 0.282_094_791_773_878_14;
/// Degree-1 constant.
pub const SH_C1: f64 = 0.488_602_511_902_919_9;
/// Degree-2 constants.
pub const SH_C2: [f64; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
/// Degree-3 constants.
pub const SH_C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// Number of coefficients (deg+1)² used by an SH degree.
pub fn num_sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// The basis values Y_k(dir), k < (deg+1)², for a direction (taken as given: callers normalise).
pub fn sh_basis(degree: u32, dir: [f64; 3]) -> Vec<f64> {
    assert!(degree <= 3, "SH degree {degree} > 3");
    let [x, y, z] = dir;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let mut b = vec![SH_C0];
    if degree >= 1 {
        b.extend([-SH_C1 * y, SH_C1 * z, -SH_C1 * x]);
    }
    if degree >= 2 {
        b.extend([
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]);
    }
    if degree >= 3 {
        b.extend([
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]);
    }
    b
}

/// ∂Y_k/∂(x, y, z) of [`sh_basis`], the components taken as independent variables.
pub fn sh_basis_grad(degree: u32, dir: [f64; 3]) -> Vec<[f64; 3]> {
    assert!(degree <= 3, "SH degree {degree} > 3");
    let [x, y, z] = dir;
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let mut g = vec![[0.0; 3]];
    if degree >= 1 {
        g.extend([[0.0, -SH_C1, 0.0], [0.0, 0.0, SH_C1], [-SH_C1, 0.0, 0.0]]);
    }
    if degree >= 2 {
        let c = SH_C2;
        g.extend([
            [c[0] * y, c[0] * x, 0.0],
            [0.0, c[1] * z, c[1] * y],
            [-2.0 * c[2] * x, -2.0 * c[2] * y, 4.0 * c[2] * z],
            [c[3] * z, 0.0, c[3] * x],
            [2.0 * c[4] * x, -2.0 * c[4] * y, 0.0],
        ]);
    }
    if degree >= 3 {
        let c = SH_C3;
        g.extend([
            [c[0] * 6.0 * x * y, c[0] * 3.0 * (xx - yy), 0.0],
            [c[1] * y * z, c[1] * x * z, c[1] * x * y],
            [-2.0 * c[2] * x * y, c[2] * (4.0 * zz - xx - 3.0 * yy), 8.0 * c[2] * y * z],
            [-6.0 * c[3] * x * z, -6.0 * c[3] * y * z, c[3] * (6.0 * zz - 3.0 * xx - 3.0 * yy)],
            [c[4] * (4.0 * zz - 3.0 * xx - yy), -2.0 * c[4] * x * y, 8.0 * c[4] * x * z],
            [2.0 * c[5] * x * z, -2.0 * c[5] * y * z, c[5] * (xx - yy)],
            [c[6] * 3.0 * (xx - yy), -6.0 * c[6] * x * y, 0.0],
        ]);
    }
    g
}

/// Σ_k coeffs\[k\]·Y_k(dir) per channel, without the +0.5 offset and the clamp.
/// `coeffs` holds at least (deg+1)² RGB triples (row-major `[K, 3]`); extra ones are ignored.
pub fn eval_sh(degree: u32, coeffs: &[f64], dir: [f64; 3]) -> [f64; 3] {
    let basis = sh_basis(degree, dir);
    assert!(coeffs.len() >= 3 * basis.len(), "too few SH coefficients");
    let mut out = [0.0; 3];
    for (k, yk) in basis.iter().enumerate() {
        for (c, o) in out.iter_mut().enumerate() {
            *o += coeffs[3 * k + c] * yk;
        }
    }
    out
}

/// Backward of [`eval_sh`]: (dL/dcoeffs with `coeffs.len()` entries, zero past (deg+1)²;
/// dL/ddir with the components as independent variables).
pub fn eval_sh_backward(degree: u32, coeffs: &[f64], dir: [f64; 3], dout: [f64; 3]) -> (Vec<f64>, [f64; 3]) {
    let basis = sh_basis(degree, dir);
    let grads = sh_basis_grad(degree, dir);
    assert!(coeffs.len() >= 3 * basis.len(), "too few SH coefficients");
    let mut dcoeffs = vec![0.0; coeffs.len()];
    let mut ddir = [0.0; 3];
    for (k, (yk, gk)) in basis.iter().zip(&grads).enumerate() {
        let mut s = 0.0; // Σ_c dout_c · coeffs[k][c]
        for c in 0..3 {
            dcoeffs[3 * k + c] = dout[c] * yk;
            s += dout[c] * coeffs[3 * k + c];
        }
        for a in 0..3 {
            ddir[a] += s * gk[a];
        }
    }
    (dcoeffs, ddir)
}
