//! f64 reference of the Adam step (method §1.2): PyTorch's `torch.optim.Adam` without weight decay
//! or amsgrad, plus gs2m's rule that untouched fresh elements stay untouched.

/// Adam hyper-parameters and the 1-based step count (for bias correction).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β1 (0.9).
    pub beta1: f64,
    /// Second-moment decay β2 (0.999).
    pub beta2: f64,
    /// Denominator floor ε (1e-15 for the Gaussians, 1e-8 for the cubemap).
    pub eps: f64,
    /// Step number t ≥ 1 of this update.
    pub step: u32,
}

/// One update in place: m ← β1·m + (1 − β1)·g, v ← β2·v + (1 − β2)·g²,
/// param ← param − lr/(1 − β1ᵗ) · m / (√v / √(1 − β2ᵗ) + ε).
/// Elements with g = 0, m = 0 and v = 0 are left as they are.
pub fn adam_step(param: &mut [f64], grad: &[f64], m: &mut [f64], v: &mut [f64], p: &AdamParams) {
    assert!(p.step >= 1, "adam_step: step is 1-based");
    let n = param.len();
    assert!(grad.len() == n && m.len() == n && v.len() == n, "adam_step: lengths differ");
    let t = f64::from(p.step);
    let step_size = p.lr / (1.0 - p.beta1.powf(t));
    let bc2_sqrt = (1.0 - p.beta2.powf(t)).sqrt();
    for i in 0..n {
        let g = grad[i];
        if g == 0.0 && m[i] == 0.0 && v[i] == 0.0 {
            continue;
        }
        m[i] = p.beta1 * m[i] + (1.0 - p.beta1) * g;
        v[i] = p.beta2 * v[i] + (1.0 - p.beta2) * g * g;
        param[i] -= step_size * m[i] / (v[i].sqrt() / bc2_sqrt + p.eps);
    }
}
