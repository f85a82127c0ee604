//! The fused wrappers against burn's compositions, values and gradients.

use burn::backend::Dispatch;
use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::{Device, Distribution, Tensor, TensorData, Tolerance, activation};

use super::wrappers::{composed_group_norm_act, fused_conv_spec, fused_conv1d_spec};
use super::*;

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

/// [`group_norm_act`] of `x` equals burn's composition.
fn assert_fused_norm_matches<const D: usize>(
    norm: &GroupNorm,
    x: Tensor<D>,
    axis: ChannelAxis,
    act: Activation,
) {
    let fused = group_norm_act(norm, x.clone(), axis, act);
    let reference = composed_group_norm_act(norm, x, axis, act);
    fused
        .into_data()
        .assert_approx_eq::<f32>(&reference.into_data(), Tolerance::absolute(1e-4));
}

#[test]
fn fused_group_norm_matches_burns_composition() {
    let device = Device::flex();
    device.seed(6);
    for act in ACTS {
        // Channels first, [N, C, H, W], 2 groups of 4 channels; an offset mean and a
        // large scale check the centring.
        let x = Tensor::<4>::random([3, 8, 5, 6], Distribution::Normal(3.0, 4.0), &device);
        let norm = random_norm(2, 8, &device);
        assert_fused_norm_matches(&norm, x, ChannelAxis::First, act);
        // Channels last, [B, T, C], 8 groups of 2 channels.
        let x = Tensor::<3>::random([4, 16, 16], Distribution::Normal(-1.0, 2.0), &device);
        let norm = random_norm(8, 16, &device);
        assert_fused_norm_matches(&norm, x, ChannelAxis::Last, act);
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
