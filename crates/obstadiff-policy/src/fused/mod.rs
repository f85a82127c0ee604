//! Fused kernels for training on the flex backend, through burn's backend extension
//! (`#[backend_extension]`) with handwritten backwards for `Autodiff`: Mish, and GroupNorm
//! followed by ReLU or Mish ([`group_norm_act`], the encoders' and the U-Net's blocks).
//!
//! burn's `activation::mish` is composed of nine tensor ops (softplus with its overflow
//! mask, `exp`, `log1p`, `tanh`, the product), each one pass over the tensor in the forward
//! and one or more in the backward, with scalar `expf`/`log1pf`/`tanhf` calls. In a profile of
//! quick-preset training (`perf record` on `obstadiff train`) those libm calls were
//! 8 % of the samples, besides the element-wise passes. [`mish()`] here is one pass forward
//! (one exponential per element) and one backward, the derivative recomputed from the saved
//! input. burn's `GroupNorm` is eleven ops (reshapes, two means, the centring, the square,
//! the square root, the division, the affine), each with its backward; [`group_norm_act`]
//! is one kernel forward and one backward (module `group_norm`). Devices other than flex,
//! dtypes other than `f32` and GroupNorms without affine parameters take burn's
//! composition, so the GPU features keep working. [`conv2d()`] replaces burn-flex's direct
//! convolution in the image encoders and ResNets by im2col + GEMM, forward and backward
//! (the kernels and why: `fused/conv2d.rs`); [`conv1d_last()`] does the same for the
//! U-Net's channel-last sequences (`fused/conv1d.rs`). Both are one backend op,
//! [`FusedOps::gemm_conv`], whose [`ConvSpec`] names the layout.
//!
//! The optimiser's updates are here too: [`adamw_step`] (behind [`crate::adamw`]) and
//! [`ema_blend`] write a parameter, its moments or its average in one pass, in place where
//! the buffer is not shared, with burn's `f32` arithmetic in burn's order (`fused/update.rs`).
//!
//! The trait and its specs are in `fused/ops.rs`, the flex implementation in `fused/flex.rs`,
//! the handwritten backwards in `fused/autodiff.rs`, and the tensor-level functions, which
//! choose between the fused kernel and burn's composition, in `fused/wrappers.rs`.

mod autodiff;
mod conv1d;
mod conv2d;
mod flex;
mod group_norm;
mod mish;
mod ops;
mod product;
#[cfg(test)]
mod tests;
mod update;
mod wrappers;

pub(crate) use mish::mish_f32;
use mish::mish_slope_f32;
pub use ops::{Activation, AdamWStep, ChannelAxis, Conv2dSpec, ConvSpec, FusedOps, GroupNormSpec};
pub(crate) use wrappers::fusable;
pub use wrappers::{adamw_step, conv1d_last, conv2d, ema_blend, group_norm_act, mish};
