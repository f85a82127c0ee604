//! The fused ops on flex: contiguous `f32` buffers handed to the kernels of the sibling
//! modules, their results wrapped as flex tensors.

use burn::backend::tensor::FloatTensor;
use burn::backend::{Flex, TensorMetadata};
use burn::tensor::{Bytes, DType};
use burn_flex::{FlexTensor, Layout};

use super::group_norm::{self, Geometry};
use super::mish::{mish_f32, mish_f64, mish_slope_f32, mish_slope_f64};
use super::{AdamWStep, ConvSpec, FusedOps, GroupNormSpec, conv1d, conv2d, update};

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
pub(super) enum ConvGeometry {
    Image(conv2d::Geometry),
    Sequence(conv1d::Geometry),
}

impl ConvGeometry {
    pub(super) fn of(x: &[usize], weight: &[usize], spec: ConvSpec) -> Option<Self> {
        match spec {
            ConvSpec::Image(s) => conv2d::Geometry::of(x, weight, s).map(Self::Image),
            ConvSpec::Sequence { stride, padding } => {
                conv1d::Geometry::of(x, weight, stride, padding).map(Self::Sequence)
            }
        }
    }
}

/// The geometry of a fused convolution; its shapes were checked by [`super::conv2d()`]
/// or [`super::conv1d_last()`] before.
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
