//! Mish and its slope per element, with one exponential in `f32`: the kernels behind
//! [`super::mish()`], the GroupNorm's Mish and the inference U-Net's ([`crate::unet_infer`]).

/// Above this input Mish equals `x` (and its slope 1) to `f32` precision; it also keeps
/// `e^x` finite.
const LINEAR_ABOVE: f32 = 20.0;

/// Mish with one exponential: `tanh(ln(1 + u)) = n/(n + 2)` for `n = u(u + 2)`, `u = eˣ`.
pub(crate) fn mish_f32(x: f32) -> f32 {
    if x > LINEAR_ABOVE {
        return x;
    }
    let u = x.exp();
    let n = u * (u + 2.0);
    x * n / (n + 2.0)
}

/// `d/dx [x·tanh(sp(x))] = t + x·(1 − t²)·σ(x)` with `t = tanh(sp(x))`, `σ(x) = u/(1 + u)`.
pub(super) fn mish_slope_f32(x: f32) -> f32 {
    if x > LINEAR_ABOVE {
        return 1.0;
    }
    let u = x.exp();
    let n = u * (u + 2.0);
    let t = n / (n + 2.0);
    t + x * (1.0 - t * t) * u / (1.0 + u)
}

pub(super) fn mish_f64(x: f64) -> f64 {
    x * x.exp().ln_1p().tanh()
}

pub(super) fn mish_slope_f64(x: f64) -> f64 {
    let t = x.exp().ln_1p().tanh();
    let sigmoid = 1.0 / (1.0 + (-x).exp());
    t + x * (1.0 - t * t) * sigmoid
}
