//! The fused ops as backend primitives ([`FusedOps`]) and the specs they take besides their
//! tensors.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, backend_extension};

/// The activation after a fused GroupNorm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// None: the GroupNorm alone.
    Identity,
    Relu,
    Mish,
}

/// Where a GroupNorm input keeps its channels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChannelAxis {
    /// `[N, C, S…]`, burn's convolution layout (the image encoders).
    First,
    /// `[N, S, C]`, the U-Net's channel-last sequences.
    Last,
}

/// What a fused GroupNorm computes besides its tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupNormSpec {
    pub groups: usize,
    pub epsilon: f64,
    pub axis: ChannelAxis,
    pub act: Activation,
}

/// Stride and zero padding (the same on both sides) of a fused [`super::conv2d()`], per axis
/// `[height, width]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dSpec {
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

/// A fused convolution: its layout, stride and zero padding (the same on both sides).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvSpec {
    /// [`super::conv2d()`]: `x [N, C_in, H, W]`, weight `[C_out, C_in, kh, kw]`.
    Image(Conv2dSpec),
    /// [`super::conv1d_last()`]: `x [B, T, C_in]` (channel-last), weight `[C_out, C_in, k]`.
    Sequence { stride: usize, padding: usize },
}

/// The constants of one AdamW step at step `t` (burn-optim's `AdamW`, no AMSGrad).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamWStep {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    /// The bias corrections `1 − β₁ᵗ` and `1 − β₂ᵗ`.
    pub correction_1: f32,
    pub correction_2: f32,
    pub lr: f32,
    /// The decoupled weight decay's factor `1 − lr·λ`.
    pub decay: f32,
}

/// Mish, GroupNorm → activation and Conv2d, with their derivatives, and the optimiser's
/// parameter updates, as backend primitives (flex kernels, autodiff backwards).
#[backend_extension(Flex, Autodiff)]
pub trait FusedOps: Backend {
    /// `x·tanh(ln(1 + eˣ))` element-wise.
    fn mish(x: FloatTensor<Self>) -> FloatTensor<Self>;
    /// `grad · mish'(x)` element-wise, `mish'(x) = t + x·(1 − t²)·σ(x)` with
    /// `t = tanh(ln(1 + eˣ))`: the gradient of the loss with respect to `x`. The default
    /// composes differentiable primitives (autodiff uses it only for second derivatives).
    fn mish_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        let t = Self::float_tanh(Self::float_log1p(Self::float_exp(x.clone())));
        let sech2 = Self::float_neg(Self::float_sub_scalar(
            Self::float_mul(t.clone(), t.clone()),
            1.0.into(),
        ));
        let sigmoid = Self::sigmoid(x.clone());
        let slope = Self::float_add(t, Self::float_mul(Self::float_mul(x, sech2), sigmoid));
        Self::float_mul(grad, slope)
    }
    /// `act(GroupNorm(x))` with the affine `γ`, `β` (`[C]`).
    fn group_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> FloatTensor<Self>;
    /// The gradients `(dx, dγ, dβ)` of [`FusedOps::group_norm_act`] for the output
    /// gradient `grad`.
    fn group_norm_act_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
    /// `x` convolved with `weight` plus `bias [C_out]`, in the layout of `spec`.
    fn gemm_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self>;
    /// The gradient of [`FusedOps::gemm_conv`] with respect to `x` for the output gradient
    /// `grad` (`x` gives only its shape).
    fn gemm_conv_input_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self>;
    /// The gradients `(dweight, dbias)` of [`FusedOps::gemm_conv`] for the output gradient
    /// `grad`.
    fn gemm_conv_params_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>);
    /// One AdamW step: the updated `(param, moment_1, moment_2)` (not differentiable).
    fn adamw_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        moment_1: FloatTensor<Self>,
        moment_2: FloatTensor<Self>,
        step: AdamWStep,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
    /// `average·keep + current·take`, the EMA update (not differentiable).
    fn ema_blend(
        average: FloatTensor<Self>,
        current: FloatTensor<Self>,
        keep: f32,
        take: f32,
    ) -> FloatTensor<Self>;
}
