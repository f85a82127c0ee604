//! The tensor-level entry points: each takes the fused kernel on flex `f32` tensors (with or
//! without autodiff) and burn's composition elsewhere.

use burn::backend::Dispatch;
use burn::nn::conv::{Conv1d, Conv2d};
use burn::nn::{GroupNorm, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::{DType, Device, Tensor, activation};

use super::conv2d::Geometry as Conv2dGeometry;
use super::flex::ConvGeometry;
use super::{Activation, AdamWStep, ChannelAxis, Conv2dSpec, ConvSpec, FusedOps, GroupNormSpec};

/// Whether the fused kernels can run on `x`: an `f32` tensor on flex (with or without
/// autodiff).
pub(crate) fn fusable<const D: usize>(x: &Tensor<D>) -> bool {
    x.dtype() == DType::F32 && x.device() == Device::flex()
}

/// `act(norm(x))` for a GroupNorm over channel axis `axis`: one fused kernel on flex, burn's
/// composition elsewhere (and for a GroupNorm without affine parameters).
pub fn group_norm_act<const D: usize>(
    norm: &GroupNorm,
    x: Tensor<D>,
    axis: ChannelAxis,
    act: Activation,
) -> Tensor<D> {
    match (&norm.gamma, &norm.beta) {
        (Some(gamma), Some(beta)) if fusable(&x) => {
            let spec = GroupNormSpec {
                groups: norm.num_groups,
                epsilon: norm.epsilon,
                axis,
                act,
            };
            Tensor::from_dispatch(<Dispatch as FusedOps>::group_norm_act(
                x.into_dispatch(),
                gamma.val().into_dispatch(),
                beta.val().into_dispatch(),
                spec,
            ))
        }
        _ => composed_group_norm_act(norm, x, axis, act),
    }
}

/// [`group_norm_act`] from burn's ops: its fallback, and the reference of its tests.
pub(super) fn composed_group_norm_act<const D: usize>(
    norm: &GroupNorm,
    x: Tensor<D>,
    axis: ChannelAxis,
    act: Activation,
) -> Tensor<D> {
    let normed = match axis {
        ChannelAxis::First => norm.forward(x),
        ChannelAxis::Last => {
            let dims = x.dims();
            let positions = dims[1..D - 1].iter().product::<usize>();
            let seq = x.reshape([dims[0], positions, dims[D - 1]]);
            crate::unet::group_norm_last(norm, seq).reshape(dims)
        }
    };
    match act {
        Activation::Identity => normed,
        Activation::Relu => activation::relu(normed),
        Activation::Mish => activation::mish(normed),
    }
}

/// The spec of a convolution the fused kernel computes as burn's would: `f32` on flex,
/// one group, no dilation, symmetric explicit (or no) padding.
pub(super) fn fused_conv_spec(conv: &Conv2d, x: &Tensor<4>) -> Option<Conv2dSpec> {
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(top, left, bottom, right) if top == bottom && left == right => {
            [top, left]
        }
        _ => return None,
    };
    let spec = Conv2dSpec {
        stride: conv.stride,
        padding,
    };
    let fits = Conv2dGeometry::of(&x.dims(), &conv.weight.val().dims(), spec).is_some();
    (fusable(x) && conv.groups == 1 && conv.dilation == [1, 1] && fits).then_some(spec)
}

/// `conv.forward(x)`: im2col + GEMM forward and backward on flex `f32` tensors (with or
/// without autodiff), burn's convolution elsewhere (other devices, groups, dilation,
/// `Same` or asymmetric padding).
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    match fused_conv_spec(conv, &x) {
        Some(spec) => fused_conv(
            x,
            &conv.weight.val(),
            conv.bias.as_ref(),
            ConvSpec::Image(spec),
        ),
        None => conv.forward(x),
    }
}

/// `conv` on a channel-last sequence `x [B, T, C_in]` → `[B, T_out, C_out]`: im2col + GEMM
/// forward and backward on flex `f32` tensors (kernels and why: `fused/conv1d.rs`), burn's
/// channel-first convolution between two transposes elsewhere (other devices, groups,
/// dilation, `Same` or asymmetric padding).
pub fn conv1d_last(conv: &Conv1d, x: Tensor<3>) -> Tensor<3> {
    match fused_conv1d_spec(conv, &x) {
        Some(spec) => fused_conv(x, &conv.weight.val(), conv.bias.as_ref(), spec),
        None => conv.forward(x.swap_dims(1, 2)).swap_dims(1, 2),
    }
}

/// [`fused_conv_spec`] for a `Conv1d` on a channel-last `x [B, T, C_in]`.
pub(super) fn fused_conv1d_spec(conv: &Conv1d, x: &Tensor<3>) -> Option<ConvSpec> {
    let padding = match conv.padding {
        PaddingConfig1d::Valid => 0,
        PaddingConfig1d::Explicit(left, right) if left == right => left,
        _ => return None,
    };
    let spec = ConvSpec::Sequence {
        stride: conv.stride,
        padding,
    };
    let fits = ConvGeometry::of(&x.dims(), &conv.weight.val().dims(), spec).is_some();
    (fusable(x) && conv.groups == 1 && conv.dilation == 1 && fits).then_some(spec)
}

/// The fused convolution of `x` with `weight` and `bias` (zeros without one).
fn fused_conv<const D: usize>(
    x: Tensor<D>,
    weight: &Tensor<D>,
    bias: Option<&burn::module::Param<Tensor<1>>>,
    spec: ConvSpec,
) -> Tensor<D> {
    let bias = match bias {
        Some(b) => b.val(),
        None => Tensor::zeros([weight.dims()[0]], &x.device()),
    };
    Tensor::from_dispatch(<Dispatch as FusedOps>::gemm_conv(
        x.into_dispatch(),
        weight.clone().into_dispatch(),
        bias.into_dispatch(),
        spec,
    ))
}

/// One AdamW step of a parameter on flex, in `f32`, as one pass: the updated
/// `(param, moment_1, moment_2)`, equal to burn-optim's `AdamW` step (the caller takes
/// that one elsewhere).
pub fn adamw_step<const D: usize>(
    param: Tensor<D>,
    grad: Tensor<D>,
    moment_1: Tensor<D>,
    moment_2: Tensor<D>,
    step: AdamWStep,
) -> (Tensor<D>, Tensor<D>, Tensor<D>) {
    let (p, m, v) = <Dispatch as FusedOps>::adamw_step(
        param.into_dispatch(),
        grad.into_dispatch(),
        moment_1.into_dispatch(),
        moment_2.into_dispatch(),
        step,
    );
    (
        Tensor::from_dispatch(p),
        Tensor::from_dispatch(m),
        Tensor::from_dispatch(v),
    )
}

/// `average·decay + current·(1 − decay)`: one in-place pass on flex `f32` tensors, burn's
/// two scaled terms elsewhere (the same `f32` arithmetic).
pub fn ema_blend<const D: usize>(average: Tensor<D>, current: Tensor<D>, decay: f64) -> Tensor<D> {
    if fusable(&average) && fusable(&current) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::ema_blend(
            average.into_dispatch(),
            current.into_dispatch(),
            decay as f32,
            (1.0 - decay) as f32,
        ))
    } else {
        average.mul_scalar(decay) + current.mul_scalar(1.0 - decay)
    }
}

/// Mish, `x·tanh(ln(1 + eˣ))`: the fused kernel on flex `f32` tensors (with or without
/// autodiff), burn's composition elsewhere.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if fusable(&x) {
        Tensor::from_dispatch(<Dispatch as FusedOps>::mish(x.into_dispatch()))
    } else {
        activation::mish(x)
    }
}
