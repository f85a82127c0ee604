//! The plain-Rust U-Net against burn's, in `f32` and with half-float weights.

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::InferenceUnet;
use super::panels::PanelData;
use crate::config::InferenceWeights;
use crate::half_gemm;
use crate::unet::{ConditionalUnet1d, UnetConfig};

/// Adds seeded noise to every parameter, so that norms and biases are not the identity.
struct Perturb(ChaCha8Rng);
impl ModuleMapper for Perturb {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        p.map(|t| {
            let shape = t.dims();
            let noise: Vec<f32> = (0..shape.iter().product::<usize>())
                .map(|_| 0.2 * self.0.sample::<f32, _>(StandardNormal))
                .collect();
            let noise = Tensor::<D>::from_data(TensorData::new(noise, shape), &t.device());
            t + noise
        })
    }
}

/// Rounds every parameter to the nearest half float, so that `f16` storage loses
/// nothing and the `f16` forward must match burn's as closely as the `f32` one.
struct RoundToHalf;
impl ModuleMapper for RoundToHalf {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        p.map(|t| {
            let shape = t.dims();
            let v: Vec<f32> = t
                .into_data()
                .iter::<f32>()
                .map(|v| half::f16::from_f32(v).to_f32())
                .collect();
            Tensor::<D>::from_data(TensorData::new(v, shape), &Device::flex())
        })
    }
}

fn normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.sample(StandardNormal)).collect()
}

/// Largest `|a − b| / max(1, |b|)`.
fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q).abs() / q.abs().max(1.0))
        .fold(0.0, f32::max)
}

fn check(down_dims: &[usize], kernel_size: usize, batch: usize, weights: InferenceWeights) {
    let device = Device::flex();
    device.seed(7);
    let config = UnetConfig {
        input_dim: 7,
        global_cond_dim: 12,
        step_embed_dim: 16,
        down_dims: down_dims.to_vec(),
        kernel_size,
        n_groups: 8,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut net = ConditionalUnet1d::new(&config, &device).map(&mut Perturb(rng.clone()));
    if weights == InferenceWeights::F16 {
        net = net.map(&mut RoundToHalf);
    }
    let horizon = 16;
    let x = normal(&mut rng, batch * horizon * 7);
    let g = normal(&mut rng, batch * 12);
    let timesteps = [90, 57, 3];
    let mut fast = InferenceUnet::new(&net, weights).unwrap();
    let step = fast.step_film(&timesteps);
    let global = fast.global_film(&g, batch).unwrap();
    for (index, &t) in timesteps.iter().enumerate() {
        let want: Vec<f32> = net
            .forward(
                Tensor::<3>::from_data(TensorData::new(x.clone(), [batch, horizon, 7]), &device),
                &vec![t; batch],
                Tensor::<2>::from_data(TensorData::new(g.clone(), [batch, 12]), &device),
            )
            .into_data()
            .try_to_vec()
            .unwrap();
        let mut got = vec![0.0; want.len()];
        // Twice: the second forward runs on recycled buffers.
        for _ in 0..2 {
            fast.forward(&x, &step, index, &global, &mut got).unwrap();
            let d = max_rel_diff(&got, &want);
            assert!(
                d <= 1e-4,
                "{weights:?} dims {down_dims:?} k {kernel_size} batch {batch} t {t}: differs by {d}"
            );
        }
        assert!(want.iter().any(|v| v.abs() > 0.1), "a trivial output");
    }
}

#[test]
fn matches_the_burn_unet() {
    for dims in [&[16, 32][..], &[64, 128, 256]] {
        for kernel in [3, 5] {
            for batch in [1, 3] {
                check(dims, kernel, batch, InferenceWeights::F32);
            }
        }
    }
}

#[test]
fn half_weights_match_the_burn_unet_with_the_same_rounded_weights() {
    if !half_gemm::available() {
        eprintln!("no AVX2/FMA/F16C on this CPU: f16 weights fall back to f32 here");
    }
    for dims in [&[16, 32][..], &[64, 128, 256]] {
        for batch in [1, 3] {
            check(dims, 5, batch, InferenceWeights::F16);
        }
    }
    let device = Device::flex();
    let config = UnetConfig {
        input_dim: 7,
        global_cond_dim: 4,
        step_embed_dim: 16,
        down_dims: vec![16, 32],
        kernel_size: 5,
        n_groups: 8,
    };
    let net = ConditionalUnet1d::new(&config, &device);
    let fast = InferenceUnet::new(&net, InferenceWeights::F16).unwrap();
    let conv = &fast.down[0].res1.block1.conv.w;
    assert_eq!(
        matches!(conv.data, PanelData::F16(_)),
        half_gemm::available(),
        "the convolutions are stored in f16 exactly where the kernel runs"
    );
    assert_eq!(
        fast.weights() == InferenceWeights::F16,
        half_gemm::available()
    );
    assert!(matches!(
        fast.down[0].res1.film_global.data,
        PanelData::F32(_)
    ));
}

#[test]
fn rejects_wrong_shapes() {
    let device = Device::flex();
    let config = UnetConfig {
        input_dim: 7,
        global_cond_dim: 4,
        step_embed_dim: 16,
        down_dims: vec![16, 32, 64],
        kernel_size: 5,
        n_groups: 8,
    };
    let mut fast = InferenceUnet::new(
        &ConditionalUnet1d::new(&config, &device),
        InferenceWeights::F32,
    )
    .unwrap();
    assert!(fast.global_film(&[0.0; 5], 1).is_err());
    let step = fast.step_film(&[1]);
    let global = fast.global_film(&[0.0; 4], 1).unwrap();
    // T = 6 is not a multiple of 4 (two downsamplings).
    let mut out = vec![0.0; 6 * 7];
    assert!(
        fast.forward(&[0.0; 6 * 7], &step, 0, &global, &mut out)
            .is_err()
    );
    let mut out = vec![0.0; 8 * 7];
    assert!(
        fast.forward(&[0.0; 8 * 7], &step, 1, &global, &mut out)
            .is_err()
    );
    assert!(
        fast.forward(&[0.0; 8 * 7], &step, 0, &global, &mut out)
            .is_ok()
    );
}
