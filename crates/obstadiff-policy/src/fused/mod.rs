//! Fused kernels for training on the flex backend, through burn's backend extension
//! (`#[backend_extension]`) with handwritten backwards for `Autodiff`: Mish, and GroupNorm
//! followed by ReLU or Mish ([`group_norm_act`], the encoders' and the U-Net's blocks).
//!
//! burn's `activation::mish` is composed of nine tensor ops (softplus with its overflow
//! mask, `exp`, `log1p`, `tanh`, the product), each one pass over the tensor in the forward
//! and one or more in the backward, with scalar `expf`/`log1pf`/`tanhf` calls. In a profile of
//! quick-preset training (`perf record` on `obstadiff train`, 18 Dec) those libm calls were
//! 8 % of the samples, besides the element-wise passes. [`mish`] here is one pass forward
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

mod conv1d;
mod conv2d;
mod group_norm;
mod product;
mod update;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::tensor::FloatTensor;
use burn::backend::{
    Autodiff, AutodiffBackend, Backend, Dispatch, Flex, TensorMetadata, backend_extension,
};
use burn::nn::conv::{Conv1d, Conv2d};
use burn::nn::{GroupNorm, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::{Bytes, DType, Device, Tensor, activation};
use burn_flex::{FlexTensor, Layout};

use group_norm::Geometry;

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

/// Stride and zero padding (the same on both sides) of a fused [`conv2d()`], per axis
/// `[height, width]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dSpec {
    pub stride: [usize; 2],
    pub padding: [usize; 2],
}

/// A fused convolution: its layout, stride and zero padding (the same on both sides).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvSpec {
    /// [`conv2d()`]: `x [N, C_in, H, W]`, weight `[C_out, C_in, kh, kw]`.
    Image(Conv2dSpec),
    /// [`conv1d_last()`]: `x [B, T, C_in]` (channel-last), weight `[C_out, C_in, k]`.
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
fn mish_slope_f32(x: f32) -> f32 {
    if x > LINEAR_ABOVE {
        return 1.0;
    }
    let u = x.exp();
    let n = u * (u + 2.0);
    let t = n / (n + 2.0);
    t + x * (1.0 - t * t) * u / (1.0 + u)
}

fn mish_f64(x: f64) -> f64 {
    x * x.exp().ln_1p().tanh()
}

fn mish_slope_f64(x: f64) -> f64 {
    let t = x.exp().ln_1p().tanh();
    let sigmoid = 1.0 / (1.0 + (-x).exp());
    t + x * (1.0 - t * t) * sigmoid
}

impl FusedOps for Flex {
    fn mish(x: FloatTensor<Self>) -> FloatTensor<Self> {
        burn_flex::ops::unary::unary_op(x, mish_f32, mish_f64)
    }

    fn mish_backward(x: FloatTensor<Self>, grad: FloatTensor<Self>) -> FloatTensor<Self> {
        burn_flex::ops::binary::binary_op(
            x,
            grad,
            |x, g| g * mish_slope_f32(x),
            |x, g| g * mish_slope_f64(x),
            None,
        )
    }

    fn group_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> FloatTensor<Self> {
        let shape = x.shape();
        let geo = Geometry::of(&shape, spec.axis);
        let (x, gamma, beta) = (
            x.to_contiguous(),
            gamma.to_contiguous(),
            beta.to_contiguous(),
        );
        let y = group_norm::forward(values(&x), values(&gamma), values(&beta), geo, spec);
        flex_tensor(y, shape)
    }

    fn group_norm_act_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (shape, param_shape) = (x.shape(), gamma.shape());
        let geo = Geometry::of(&shape, spec.axis);
        let (x, gamma, beta, grad) = (
            x.to_contiguous(),
            gamma.to_contiguous(),
            beta.to_contiguous(),
            grad.to_contiguous(),
        );
        let (dx, dgamma, dbeta) = group_norm::backward(
            values(&x),
            values(&gamma),
            values(&beta),
            values(&grad),
            geo,
            spec,
        );
        (
            flex_tensor(dx, shape),
            flex_tensor(dgamma, param_shape.clone()),
            flex_tensor(dbeta, param_shape),
        )
    }

    fn gemm_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        let geo = conv_geometry(&x, &weight, spec);
        let (x, weight, bias) = (
            x.to_contiguous(),
            weight.to_contiguous(),
            bias.to_contiguous(),
        );
        let (x, weight, bias) = (values(&x), values(&weight), values(&bias));
        match geo {
            ConvGeometry::Image(g) => flex_tensor(
                conv2d::forward(x, weight, bias, g),
                [g.batch, g.c_out, g.ho, g.wo].into(),
            ),
            ConvGeometry::Sequence(g) => flex_tensor(
                conv1d::forward(x, weight, bias, g),
                [g.batch, g.out_len, g.c_out].into(),
            ),
        }
    }

    fn gemm_conv_input_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        let geo = conv_geometry(&x, &weight, spec);
        let (weight, grad) = (weight.to_contiguous(), grad.to_contiguous());
        let (weight, grad) = (values(&weight), values(&grad));
        let dx = match geo {
            ConvGeometry::Image(g) => conv2d::input_backward(weight, grad, g),
            ConvGeometry::Sequence(g) => conv1d::input_backward(weight, grad, g),
        };
        flex_tensor(dx, x.shape())
    }

    fn gemm_conv_params_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let geo = conv_geometry(&x, &weight, spec);
        let (x, grad) = (x.to_contiguous(), grad.to_contiguous());
        let (x, grad) = (values(&x), values(&grad));
        let ((dw, db), c_out) = match geo {
            ConvGeometry::Image(g) => (conv2d::params_backward(x, grad, g), g.c_out),
            ConvGeometry::Sequence(g) => (conv1d::params_backward(x, grad, g), g.c_out),
        };
        (
            flex_tensor(dw, weight.shape()),
            flex_tensor(db, [c_out].into()),
        )
    }

    fn adamw_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        moment_1: FloatTensor<Self>,
        moment_2: FloatTensor<Self>,
        step: AdamWStep,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (mut p, mut m, mut v) = (owned(param), owned(moment_1), owned(moment_2));
        let g = grad.to_contiguous();
        let n = g.layout().num_elements();
        assert!(
            [&p, &m, &v].iter().all(|t| t.layout().num_elements() == n),
            "adamw_step: the parameter, its gradient and its moments differ in size"
        );
        update::adamw(
            values_mut(&mut p),
            values_mut(&mut m),
            values_mut(&mut v),
            values(&g),
            step,
        );
        (p, m, v)
    }

    fn ema_blend(
        average: FloatTensor<Self>,
        current: FloatTensor<Self>,
        keep: f32,
        take: f32,
    ) -> FloatTensor<Self> {
        let mut a = owned(average);
        let c = current.to_contiguous();
        assert_eq!(
            a.layout().num_elements(),
            c.layout().num_elements(),
            "ema_blend: the average and the weights differ in size"
        );
        update::blend(values_mut(&mut a), values(&c), keep, take);
        a
    }
}

/// `t` contiguous from offset 0, to be written in place: itself where it already is (its
/// buffer is then copied on write only if shared), else a contiguous copy.
fn owned(t: FlexTensor) -> FlexTensor {
    if t.is_contiguous() && t.layout().start_offset() == 0 {
        t
    } else {
        t.to_contiguous()
    }
}

/// The `f32` elements of a tensor made by [`owned`], writable.
fn values_mut(t: &mut FlexTensor) -> &mut [f32] {
    let n = t.layout().num_elements();
    &mut t.storage_mut::<f32>()[..n]
}

/// An `f32` flex tensor of `shape` holding `values`.
fn flex_tensor(values: Vec<f32>, shape: burn::tensor::Shape) -> FlexTensor {
    FlexTensor::new(
        Bytes::from_elems(values),
        Layout::contiguous(shape),
        DType::F32,
    )
}

/// The sizes of a fused convolution of either layout.
enum ConvGeometry {
    Image(conv2d::Geometry),
    Sequence(conv1d::Geometry),
}

impl ConvGeometry {
    fn of(x: &[usize], weight: &[usize], spec: ConvSpec) -> Option<Self> {
        match spec {
            ConvSpec::Image(s) => conv2d::Geometry::of(x, weight, s).map(Self::Image),
            ConvSpec::Sequence { stride, padding } => {
                conv1d::Geometry::of(x, weight, stride, padding).map(Self::Sequence)
            }
        }
    }
}

/// The geometry of a fused convolution; its shapes were checked by [`conv2d()`] or
/// [`conv1d_last()`] before.
fn conv_geometry(x: &FlexTensor, weight: &FlexTensor, spec: ConvSpec) -> ConvGeometry {
    ConvGeometry::of(&x.shape(), &weight.shape(), spec).unwrap_or_else(|| {
        panic!(
            "fused convolution: input {:?} does not fit weight {:?} with {spec:?}",
            x.shape(),
            weight.shape()
        )
    })
}

/// The `f32` elements of a tensor made by `to_contiguous` (its whole buffer, from offset 0).
fn values(t: &FlexTensor) -> &[f32] {
    &t.storage::<f32>()[..t.layout().num_elements()]
}

impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    fn mish(x: FloatTensor<Self>) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Mish;

        impl<B: Backend + FusedOps> Backward<B, 1> for Mish {
            /// The input, from which the backward recomputes the slope.
            type State = FloatTensor<B>;

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let input = ops.state;
                unary::<B, _>(ops.parents, ops.node, grads, |grad| {
                    B::mish_backward(input, grad)
                });
            }
        }

        match Mish.prepare::<C>([x.node()]).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let input = x.into_primitive();
                let out = B::mish(input.clone());
                prep.finish(input, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::mish(x.into_primitive())),
        }
    }

    fn group_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct GroupNormAct;

        impl<B: Backend + FusedOps> Backward<B, 3> for GroupNormAct {
            /// The inputs `x`, `γ`, `β`, from which the backward recomputes the statistics.
            type State = (
                FloatTensor<B>,
                FloatTensor<B>,
                FloatTensor<B>,
                GroupNormSpec,
            );

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let (x, gamma, beta, spec) = ops.state;
                let grad = grads.consume::<B>(&ops.node);
                let (dx, dgamma, dbeta) = B::group_norm_act_backward(x, gamma, beta, grad, spec);
                let [px, pgamma, pbeta] = ops.parents.map(|p| p.map(|n| n.id));
                register::<B>(grads, [(px, dx), (pgamma, dgamma), (pbeta, dbeta)]);
            }
        }

        let nodes = [x.node(), gamma.node(), beta.node()];
        let (x, gamma, beta) = (
            x.into_primitive(),
            gamma.into_primitive(),
            beta.into_primitive(),
        );
        match GroupNormAct.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = B::group_norm_act(x.clone(), gamma.clone(), beta.clone(), spec);
                prep.finish((x, gamma, beta, spec), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::group_norm_act(x, gamma, beta, spec)),
        }
    }

    /// The inner backend's gradients as constants: not differentiable a second time
    /// (nothing here needs second derivatives).
    fn group_norm_act_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (dx, dgamma, dbeta) = B::group_norm_act_backward(
            x.into_primitive(),
            gamma.into_primitive(),
            beta.into_primitive(),
            grad.into_primitive(),
            spec,
        );
        (
            Self::from_inner(dx),
            Self::from_inner(dgamma),
            Self::from_inner(dbeta),
        )
    }

    fn gemm_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct ConvOp;

        impl<B: Backend + FusedOps> Backward<B, 3> for ConvOp {
            /// The input (for the weight gradient) and the weight (for the input gradient).
            type State = (FloatTensor<B>, FloatTensor<B>, ConvSpec);

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _checkpointer: &mut Checkpointer,
            ) {
                let (x, weight, spec) = ops.state;
                let grad = grads.consume::<B>(&ops.node);
                let [px, pweight, pbias] = ops.parents.map(|p| p.map(|n| n.id));
                // The first layer's input is data: no input gradient to compute.
                if let Some(id) = px {
                    let dx =
                        B::gemm_conv_input_backward(x.clone(), weight.clone(), grad.clone(), spec);
                    grads.register::<B>(id, dx);
                }
                if pweight.is_some() || pbias.is_some() {
                    let (dw, db) = B::gemm_conv_params_backward(x, weight, grad, spec);
                    register::<B>(grads, [(pweight, dw), (pbias, db)]);
                }
            }
        }

        let nodes = [x.node(), weight.node(), bias.node()];
        let (x, weight, bias) = (
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
        );
        match ConvOp.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let out = B::gemm_conv(x.clone(), weight.clone(), bias, spec);
                prep.finish((x, weight, spec), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(B::gemm_conv(x, weight, bias, spec)),
        }
    }

    /// As [`FusedOps::group_norm_act_backward`]: constants, not differentiable again.
    fn gemm_conv_input_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        Self::from_inner(B::gemm_conv_input_backward(
            x.into_primitive(),
            weight.into_primitive(),
            grad.into_primitive(),
            spec,
        ))
    }

    /// As [`FusedOps::group_norm_act_backward`]: constants, not differentiable again.
    fn gemm_conv_params_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let (dw, db) = B::gemm_conv_params_backward(
            x.into_primitive(),
            weight.into_primitive(),
            grad.into_primitive(),
            spec,
        );
        (Self::from_inner(dw), Self::from_inner(db))
    }

    /// Optimiser state, never tracked: computed on the inner backend.
    fn adamw_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        moment_1: FloatTensor<Self>,
        moment_2: FloatTensor<Self>,
        step: AdamWStep,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let (p, m, v) = B::adamw_step(
            param.into_primitive(),
            grad.into_primitive(),
            moment_1.into_primitive(),
            moment_2.into_primitive(),
            step,
        );
        (
            Self::from_inner(p),
            Self::from_inner(m),
            Self::from_inner(v),
        )
    }

    /// As [`FusedOps::adamw_step`]: computed on the inner backend.
    fn ema_blend(
        average: FloatTensor<Self>,
        current: FloatTensor<Self>,
        keep: f32,
        take: f32,
    ) -> FloatTensor<Self> {
        Self::from_inner(B::ema_blend(
            average.into_primitive(),
            current.into_primitive(),
            keep,
            take,
        ))
    }
}

/// Registers each gradient with its parent node, where that parent is tracked.
fn register<B: Backend>(
    grads: &mut Gradients,
    pairs: impl IntoIterator<Item = (Option<NodeId>, FloatTensor<B>)>,
) {
    for (id, g) in pairs {
        if let Some(id) = id {
            grads.register::<B>(id, g);
        }
    }
}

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
fn composed_group_norm_act<const D: usize>(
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
fn fused_conv_spec(conv: &Conv2d, x: &Tensor<4>) -> Option<Conv2dSpec> {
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
    let fits = conv2d::Geometry::of(&x.dims(), &conv.weight.val().dims(), spec).is_some();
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
fn fused_conv1d_spec(conv: &Conv1d, x: &Tensor<3>) -> Option<ConvSpec> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::nn::GroupNormConfig;
    use burn::tensor::{Distribution, TensorData, Tolerance};

    /// Inputs across the range: the saturated tails, zero and the `LINEAR_ABOVE` switch.
    fn inputs(device: &Device) -> Tensor<2> {
        let wide = Tensor::<2>::random([8, 40], Distribution::Uniform(-30.0, 30.0), device);
        let edges = Tensor::<2>::from_floats(
            [[
                -90.0, -20.0, -1.0, -1e-3, 0.0, 1e-3, 1.0, 19.99, 20.0, 20.01, 25.0, 90.0,
            ]],
            device,
        )
        .repeat_dim(0, 8);
        Tensor::cat(vec![wide, edges], 1)
    }

    #[test]
    fn fused_mish_matches_burns_composition() {
        let device = Device::flex();
        device.seed(3);
        let x = inputs(&device);
        let fused = mish(x.clone()).into_data();
        let reference = activation::mish(x).into_data();
        fused.assert_approx_eq::<f32>(&reference, Tolerance::absolute(1e-5));
    }

    #[test]
    fn fused_mish_gradient_matches_burns_composition() {
        let device = Device::flex().autodiff();
        device.seed(4);
        let x = inputs(&device);
        let weights = Tensor::<2>::random(x.dims(), Distribution::Normal(0.0, 1.0), &device);
        let grad_of = |f: &dyn Fn(Tensor<2>) -> Tensor<2>| -> TensorData {
            let x = x.clone().detach().require_grad();
            let loss = (f(x.clone()) * weights.clone()).sum();
            let grads = loss.backward();
            x.grad(&grads).expect("x is tracked").into_data()
        };
        let fused = grad_of(&|x| mish(x));
        let reference = grad_of(&|x| activation::mish(x));
        let values = fused.try_to_vec::<f32>().expect("f32 gradient");
        assert!(values.iter().all(|v| v.is_finite()), "{values:?}");
        fused.assert_approx_eq::<f32>(&reference, Tolerance::absolute(1e-4));
    }

    #[test]
    fn the_default_backward_matches_the_flex_kernel() {
        let device = Device::flex();
        device.seed(5);
        let x = inputs(&device).clamp(-30.0, 30.0);
        let grad = Tensor::<2>::random(x.dims(), Distribution::Normal(0.0, 1.0), &device);
        let kernel = <Dispatch as FusedOps>::mish_backward(
            x.clone().into_dispatch(),
            grad.clone().into_dispatch(),
        );
        let autodiff = Device::flex().autodiff();
        let on_autodiff = |t: Tensor<2>| Tensor::<2>::from_data(t.into_data(), &autodiff);
        let composed = <Dispatch as FusedOps>::mish_backward(
            on_autodiff(x).into_dispatch(),
            on_autodiff(grad).into_dispatch(),
        );
        Tensor::<2>::from_dispatch(kernel)
            .into_data()
            .assert_approx_eq::<f32>(
                &Tensor::<2>::from_dispatch(composed).into_data(),
                Tolerance::absolute(1e-4),
            );
    }

    /// A GroupNorm with random `γ`, `β` (tracked when `device` is an autodiff device).
    fn random_norm(groups: usize, channels: usize, device: &Device) -> GroupNorm {
        let mut norm = GroupNormConfig::new(groups, channels).init(device);
        let param = |mean| {
            let t = Tensor::<1>::random([channels], Distribution::Normal(mean, 0.5), device);
            Some(Param::from_tensor(t))
        };
        norm.gamma = param(1.0);
        norm.beta = param(0.0);
        norm
    }

    const ACTS: [Activation; 3] = [Activation::Identity, Activation::Relu, Activation::Mish];

    #[test]
    fn fused_group_norm_matches_burns_composition() {
        let device = Device::flex();
        device.seed(6);
        for act in ACTS {
            // Channels first, [N, C, H, W], 2 groups of 4 channels; an offset mean and a
            // large scale check the centring.
            let x = Tensor::<4>::random([3, 8, 5, 6], Distribution::Normal(3.0, 4.0), &device);
            let norm = random_norm(2, 8, &device);
            let fused = group_norm_act(&norm, x.clone(), ChannelAxis::First, act);
            let reference = composed_group_norm_act(&norm, x, ChannelAxis::First, act);
            fused
                .into_data()
                .assert_approx_eq::<f32>(&reference.into_data(), Tolerance::absolute(1e-4));
            // Channels last, [B, T, C], 8 groups of 2 channels.
            let x = Tensor::<3>::random([4, 16, 16], Distribution::Normal(-1.0, 2.0), &device);
            let norm = random_norm(8, 16, &device);
            let fused = group_norm_act(&norm, x.clone(), ChannelAxis::Last, act);
            let reference = composed_group_norm_act(&norm, x, ChannelAxis::Last, act);
            fused
                .into_data()
                .assert_approx_eq::<f32>(&reference.into_data(), Tolerance::absolute(1e-4));
        }
    }

    /// The gradients of `Σ w·f(x)` with respect to `x`, `γ` and `β`.
    fn norm_grads<const D: usize>(
        norm: &GroupNorm,
        x: &Tensor<D>,
        w: &Tensor<D>,
        f: impl Fn(&GroupNorm, Tensor<D>) -> Tensor<D>,
    ) -> [TensorData; 3] {
        let x = x.clone().detach().require_grad();
        let grads = (f(norm, x.clone()) * w.clone()).sum().backward();
        let param_grad = |p: &Option<Param<Tensor<1>>>| {
            let p = p.as_ref().expect("affine");
            p.val()
                .grad(&grads)
                .expect("parameter is tracked")
                .into_data()
        };
        [
            x.grad(&grads).expect("x is tracked").into_data(),
            param_grad(&norm.gamma),
            param_grad(&norm.beta),
        ]
    }

    #[test]
    fn fused_group_norm_gradients_match_burns_composition() {
        let device = Device::flex().autodiff();
        device.seed(7);
        for act in ACTS {
            for axis in [ChannelAxis::First, ChannelAxis::Last] {
                let x = Tensor::<3>::random([3, 12, 8], Distribution::Normal(0.5, 2.0), &device);
                let w = Tensor::<3>::random([3, 12, 8], Distribution::Normal(0.0, 1.0), &device);
                let channels = if axis == ChannelAxis::First { 12 } else { 8 };
                let norm = random_norm(4, channels, &device);
                let fused = norm_grads(&norm, &x, &w, |n, x| group_norm_act(n, x, axis, act));
                let reference = norm_grads(&norm, &x, &w, |n, x| {
                    composed_group_norm_act(n, x, axis, act)
                });
                for (got, want) in fused.iter().zip(&reference) {
                    got.assert_approx_eq::<f32>(want, Tolerance::absolute(2e-4));
                }
            }
        }
    }

    /// Conv2d layers of the encoders' and ResNets' kinds: kernel, stride, padding, bias;
    /// odd sizes check the borders.
    fn convs(device: &Device) -> Vec<Conv2d> {
        use burn::nn::conv::Conv2dConfig;
        [
            (5, 2, 2, true),
            (3, 2, 1, true),
            (3, 1, 1, true),
            (7, 2, 3, false),
            (1, 2, 0, false),
        ]
        .into_iter()
        .map(|(k, s, p, bias)| {
            let padding = if p == 0 {
                PaddingConfig2d::Valid
            } else {
                PaddingConfig2d::Explicit(p, p, p, p)
            };
            Conv2dConfig::new([3, 5], [k, k])
                .with_stride([s, s])
                .with_padding(padding)
                .with_bias(bias)
                .init(device)
        })
        .collect()
    }

    #[test]
    fn fused_conv2d_matches_burns() {
        let device = Device::flex();
        device.seed(8);
        // Odd and even sizes (the encoders see 48×64 and 240×320).
        for shape in [[2, 3, 11, 14], [2, 3, 12, 16]] {
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            for conv in convs(&device) {
                assert!(fused_conv_spec(&conv, &x).is_some());
                let fused = conv2d(&conv, x.clone()).into_data();
                let reference = conv.forward(x.clone()).into_data();
                assert_eq!(fused.shape(), reference.shape());
                fused.assert_approx_eq::<f32>(&reference, Tolerance::absolute(1e-4));
            }
        }
    }

    #[test]
    fn fused_conv2d_gradients_match_burns() {
        let device = Device::flex().autodiff();
        device.seed(9);
        for shape in [[3, 3, 9, 12], [2, 3, 8, 10]] {
            let x = Tensor::<4>::random(shape, Distribution::Normal(0.0, 1.0), &device);
            for conv in convs(&device) {
                let w = Tensor::<4>::random(
                    conv.forward(x.clone()).dims(),
                    Distribution::Normal(0.0, 1.0),
                    &device,
                );
                let grads_of = |f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
                    let x = x.clone().detach().require_grad();
                    let grads = (f(x.clone()) * w.clone()).sum().backward();
                    let mut out = vec![
                        x.grad(&grads).expect("x is tracked").into_data(),
                        conv.weight.val().grad(&grads).expect("weight").into_data(),
                    ];
                    if let Some(b) = &conv.bias {
                        out.push(b.val().grad(&grads).expect("bias").into_data());
                    }
                    out
                };
                let fused = grads_of(&|x| conv2d(&conv, x));
                let reference = grads_of(&|x| conv.forward(x));
                for (got, want) in fused.iter().zip(&reference) {
                    got.assert_approx_eq::<f32>(want, Tolerance::absolute(1e-3));
                }
            }
        }
    }

    #[test]
    fn other_convolutions_take_burns_path() {
        use burn::nn::conv::Conv2dConfig;
        let device = Device::flex();
        let x = Tensor::<4>::zeros([1, 4, 8, 8], &device);
        let grouped = Conv2dConfig::new([4, 4], [3, 3])
            .with_groups(2)
            .init(&device);
        let same = Conv2dConfig::new([4, 4], [3, 3])
            .with_padding(PaddingConfig2d::Same)
            .init(&device);
        let asymmetric = Conv2dConfig::new([4, 4], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 0, 0, 1))
            .init(&device);
        for conv in [grouped, same, asymmetric] {
            assert!(fused_conv_spec(&conv, &x).is_none());
            assert_eq!(
                conv2d(&conv, x.clone()).dims(),
                conv.forward(x.clone()).dims()
            );
        }
        use burn::nn::conv::Conv1dConfig;
        let seq = Tensor::<3>::random([2, 8, 4], burn::tensor::Distribution::Default, &device);
        let grouped = Conv1dConfig::new(4, 4, 3).with_groups(2).init(&device);
        let dilated = Conv1dConfig::new(4, 4, 3).with_dilation(2).init(&device);
        let asymmetric = Conv1dConfig::new(4, 4, 3)
            .with_padding(PaddingConfig1d::Explicit(1, 0))
            .init(&device);
        for conv in [grouped, dilated, asymmetric] {
            assert!(fused_conv1d_spec(&conv, &seq).is_none());
            let want = conv.forward(seq.clone().swap_dims(1, 2)).swap_dims(1, 2);
            let got = conv1d_last(&conv, seq.clone());
            assert_eq!(got.to_data(), want.to_data());
        }
    }

    /// Over several kernel chunks, bit for bit burn's two scaled terms; an average still
    /// shared elsewhere is copied, not written in place.
    #[test]
    fn ema_blend_equals_burns_composition_and_copies_a_shared_average() {
        let device = Device::flex();
        let values = |t: &Tensor<2>| t.to_data().try_to_vec::<f32>().unwrap();
        let average = Tensor::<2>::random([301, 227], Distribution::Normal(0.0, 1.0), &device);
        let current = Tensor::<2>::random([301, 227], Distribution::Normal(0.0, 1.0), &device);
        let before = values(&average);
        let decay = 0.987_654_321;
        let expected = average.clone().mul_scalar(decay) + current.clone().mul_scalar(1.0 - decay);
        let blended = ema_blend(average.clone(), current, decay);
        assert_eq!(values(&blended), values(&expected));
        assert_eq!(values(&average), before);
    }
}
