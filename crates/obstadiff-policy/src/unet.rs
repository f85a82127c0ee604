//! Conditional 1-D U-Net of Diffusion Policy (`ConditionalUnet1D`), predicting the noise ε of
//! an action sequence given the diffusion step and a global condition (the encoded
//! observations).
//!
//! As the reference: sinusoidal step embedding → Linear(d, 4d) → Mish → Linear(4d, d);
//! condition = [step embedding, global condition]; residual blocks with FiLM (scale and
//! bias); two blocks per level then a stride-2 conv (not after the last level); two mid
//! blocks; up path over the reversed levels but the first, each concatenating the skip of
//! the same resolution, then a transposed conv; final conv block + 1×1 conv. The finest
//! skip is left unused, exactly as in the reference.
//!
//! This burn module is what trains and what checkpoints store; inference runs the same
//! arithmetic in plain Rust ([`crate::unet_infer`], built from this module's weights).
//!
//! The U-Net runs channel-last (`[B, T, C]`, the layout of the action sequence itself) so
//! that each convolution is a product over all `B·T` positions at once
//! ([`crate::fused::conv1d_last`]): its weight gradient is then one product with inner size
//! `B·T` instead of a per-sample `[B, C_out, C·k]` tensor summed over the batch (that
//! tensor, ~40 MB per convolution at batch 32, was most of the training time of burn's
//! channel-first `Conv1d`). The weights stay in burn's `Conv1d` modules, so checkpoints
//! are unchanged.

use crate::fused::{Activation, ChannelAxis, conv1d_last, group_norm_act, mish};
use burn::module::Module;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::tensor::{Device, Tensor, TensorData};

/// U-Net architecture.
#[derive(Clone, Debug, PartialEq)]
pub struct UnetConfig {
    /// Action dimension (7).
    pub input_dim: usize,
    pub global_cond_dim: usize,
    pub step_embed_dim: usize,
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub n_groups: usize,
}

impl UnetConfig {
    fn cond_dim(&self) -> usize {
        self.step_embed_dim + self.global_cond_dim
    }
}

/// A burn convolution module (channel-first) applied to a channel-last sequence.
fn channel_first<F: FnOnce(Tensor<3>) -> Tensor<3>>(x: Tensor<3>, f: F) -> Tensor<3> {
    f(x.swap_dims(1, 2)).swap_dims(1, 2)
}

/// burn's `GroupNorm` (same statistics: biased variance over the group's channels and all
/// steps, then `γ·x̂ + β`) on a channel-last sequence `x [B, T, C]`.
pub fn group_norm_last(norm: &GroupNorm, x: Tensor<3>) -> Tensor<3> {
    let [b, t, c] = x.dims();
    let g = norm.num_groups;
    let x = x.reshape([b, t, g, c / g]);
    // Mean over the group's channels, then over the steps: equal counts, so the mean of
    // the means is the group mean.
    let mean = x.clone().mean_dim(3).mean_dim(1);
    let centred = x - mean;
    let var = centred.clone().square().mean_dim(3).mean_dim(1);
    let normed = (centred / var.add_scalar(norm.epsilon).sqrt()).reshape([b, t, c]);
    match (&norm.gamma, &norm.beta) {
        (Some(gamma), Some(beta)) => {
            normed * gamma.val().reshape([1, 1, c]) + beta.val().reshape([1, 1, c])
        }
        _ => normed,
    }
}

/// Conv1d (padding k/2) → GroupNorm → Mish.
#[derive(Module, Debug)]
pub struct Conv1dBlock {
    pub(crate) conv: Conv1d,
    pub(crate) norm: GroupNorm,
}

impl Conv1dBlock {
    pub fn new(c_in: usize, c_out: usize, kernel: usize, n_groups: usize, device: &Device) -> Self {
        let p = kernel / 2;
        Self {
            conv: Conv1dConfig::new(c_in, c_out, kernel)
                .with_padding(PaddingConfig1d::Explicit(p, p))
                .init(device),
            norm: GroupNormConfig::new(n_groups, c_out).init(device),
        }
    }

    /// `[B, T, C_in] → [B, T, C_out]`.
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        group_norm_act(
            &self.norm,
            conv1d_last(&self.conv, x),
            ChannelAxis::Last,
            Activation::Mish,
        )
    }
}

/// Two conv blocks with FiLM between them and a residual path.
#[derive(Module, Debug)]
pub struct ConditionalResidualBlock1d {
    pub(crate) block1: Conv1dBlock,
    pub(crate) block2: Conv1dBlock,
    /// `Linear(cond, 2C)`: first half scale, second half bias.
    pub(crate) cond_encoder: Linear,
    pub(crate) residual: Option<Conv1d>,
    pub(crate) channels: usize,
}

impl ConditionalResidualBlock1d {
    pub fn new(
        c_in: usize,
        c_out: usize,
        cond_dim: usize,
        config: &UnetConfig,
        device: &Device,
    ) -> Self {
        let (k, g) = (config.kernel_size, config.n_groups);
        Self {
            block1: Conv1dBlock::new(c_in, c_out, k, g, device),
            block2: Conv1dBlock::new(c_out, c_out, k, g, device),
            cond_encoder: LinearConfig::new(cond_dim, 2 * c_out).init(device),
            residual: (c_in != c_out).then(|| Conv1dConfig::new(c_in, c_out, 1).init(device)),
            channels: c_out,
        }
    }

    /// FiLM vector `[B, 2C]` from the full condition `[B, cond_dim]`.
    pub fn film(&self, cond: Tensor<2>) -> Tensor<2> {
        self.cond_encoder.forward(mish(cond))
    }

    /// `x [B, T, C_in]`, `film [B, 2C]` → `[B, T, C]`.
    pub fn forward(&self, x: Tensor<3>, film: Tensor<2>) -> Tensor<3> {
        let [b, _] = film.dims();
        let c = self.channels;
        let film = film.reshape([b, 2, c]);
        let scale = film.clone().slice([0..b, 0..1, 0..c]);
        let bias = film.slice([0..b, 1..2, 0..c]);
        let out = self.block1.forward(x.clone()) * scale + bias;
        let out = self.block2.forward(out);
        let res = match &self.residual {
            Some(conv) => conv1d_last(conv, x),
            None => x,
        };
        out + res
    }
}

/// One resolution level: two residual blocks and an optional resampling conv.
#[derive(Module, Debug)]
pub struct DownLevel {
    pub(crate) res1: ConditionalResidualBlock1d,
    pub(crate) res2: ConditionalResidualBlock1d,
    pub(crate) downsample: Option<Conv1d>,
}

#[derive(Module, Debug)]
pub struct UpLevel {
    pub(crate) res1: ConditionalResidualBlock1d,
    pub(crate) res2: ConditionalResidualBlock1d,
    pub(crate) upsample: ConvTranspose1d,
}

/// Sinusoidal embedding `[sin(t·f), cos(t·f)]`, `f_i = exp(−i·ln(10000)/(half − 1))`.
pub fn sinusoidal_embedding(timesteps: &[usize], dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half as f64 - 1.0);
    let mut out = Vec::with_capacity(timesteps.len() * dim);
    for &t in timesteps {
        let args: Vec<f64> = (0..half)
            .map(|i| t as f64 * (-(i as f64) * scale).exp())
            .collect();
        out.extend(args.iter().map(|a| a.sin() as f32));
        out.extend(args.iter().map(|a| a.cos() as f32));
    }
    out
}

/// The noise-prediction network.
#[derive(Module, Debug)]
pub struct ConditionalUnet1d {
    pub(crate) step_mlp1: Linear,
    pub(crate) step_mlp2: Linear,
    pub(crate) down: Vec<DownLevel>,
    pub(crate) mid: Vec<ConditionalResidualBlock1d>,
    pub(crate) up: Vec<UpLevel>,
    pub(crate) final_block: Conv1dBlock,
    pub(crate) final_conv: Conv1d,
    pub(crate) step_embed_dim: usize,
}

impl ConditionalUnet1d {
    pub fn new(config: &UnetConfig, device: &Device) -> Self {
        let d = config.step_embed_dim;
        let cond = config.cond_dim();
        let mut dims = vec![config.input_dim];
        dims.extend(&config.down_dims);
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let crb = |i, o| ConditionalResidualBlock1d::new(i, o, cond, config, device);
        let down = pairs
            .iter()
            .enumerate()
            .map(|(i, &(c_in, c_out))| DownLevel {
                res1: crb(c_in, c_out),
                res2: crb(c_out, c_out),
                downsample: (i + 1 < pairs.len()).then(|| {
                    Conv1dConfig::new(c_out, c_out, 3)
                        .with_stride(2)
                        .with_padding(PaddingConfig1d::Explicit(1, 1))
                        .init(device)
                }),
            })
            .collect();
        let mid_dim = *dims.last().unwrap_or(&config.input_dim);
        let mid = vec![crb(mid_dim, mid_dim), crb(mid_dim, mid_dim)];
        let up = pairs[1..]
            .iter()
            .rev()
            .map(|&(c_in, c_out)| UpLevel {
                res1: crb(2 * c_out, c_in),
                res2: crb(c_in, c_in),
                upsample: ConvTranspose1dConfig::new([c_in, c_in], 4)
                    .with_stride(2)
                    .with_padding(1)
                    .init(device),
            })
            .collect();
        let start = config.down_dims[0];
        Self {
            step_mlp1: LinearConfig::new(d, 4 * d).init(device),
            step_mlp2: LinearConfig::new(4 * d, d).init(device),
            down,
            mid,
            up,
            final_block: Conv1dBlock::new(
                start,
                start,
                config.kernel_size,
                config.n_groups,
                device,
            ),
            final_conv: Conv1dConfig::new(start, config.input_dim, 1).init(device),
            step_embed_dim: d,
        }
    }

    /// Residual blocks in the order [`Self::forward_film`] consumes FiLM terms.
    fn blocks(&self) -> Vec<&ConditionalResidualBlock1d> {
        let mut v = Vec::new();
        for l in &self.down {
            v.extend([&l.res1, &l.res2]);
        }
        v.extend(self.mid.iter());
        for l in &self.up {
            v.extend([&l.res1, &l.res2]);
        }
        v
    }

    /// Step embedding after the MLP: `[B, d]`.
    pub fn step_embedding(&self, timesteps: &[usize], device: &Device) -> Tensor<2> {
        let d = self.step_embed_dim;
        let sin = sinusoidal_embedding(timesteps, d);
        let x = Tensor::<2>::from_data(TensorData::new(sin, [timesteps.len(), d]), device);
        self.step_mlp2.forward(mish(self.step_mlp1.forward(x)))
    }

    /// ε prediction for `sample [B, T, A]` at `timesteps` (one per row) and
    /// `global_cond [B, G]` → `[B, T, A]`. Used in training.
    pub fn forward(
        &self,
        sample: Tensor<3>,
        timesteps: &[usize],
        global_cond: Tensor<2>,
    ) -> Tensor<3> {
        let step = self.step_embedding(timesteps, &sample.device());
        let cond = Tensor::cat(vec![step, global_cond], 1);
        let films: Vec<Tensor<2>> = self.blocks().iter().map(|b| b.film(cond.clone())).collect();
        self.forward_film(sample, &films)
    }

    fn forward_film(&self, sample: Tensor<3>, films: &[Tensor<2>]) -> Tensor<3> {
        let mut films = films.iter().cloned();
        let mut next = || films.next().expect("one FiLM term per residual block");
        let mut x = sample;
        let mut skips = Vec::with_capacity(self.down.len());
        for l in &self.down {
            x = l.res1.forward(x, next());
            x = l.res2.forward(x, next());
            skips.push(x.clone());
            if let Some(ds) = &l.downsample {
                x = conv1d_last(ds, x);
            }
        }
        for m in &self.mid {
            x = m.forward(x, next());
        }
        for l in &self.up {
            let skip = skips.pop().expect("one skip per up level");
            x = Tensor::cat(vec![x, skip], 2);
            x = l.res1.forward(x, next());
            x = l.res2.forward(x, next());
            x = channel_first(x, |x| l.upsample.forward(x));
        }
        conv1d_last(&self.final_conv, self.final_block.forward(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> UnetConfig {
        UnetConfig {
            input_dim: 7,
            global_cond_dim: 10,
            step_embed_dim: 16,
            down_dims: vec![16, 32, 64],
            kernel_size: 5,
            n_groups: 8,
        }
    }

    #[test]
    fn blocks_keep_shapes() {
        let device = Device::flex();
        let c = config();
        let b = Conv1dBlock::new(7, 16, 5, 8, &device);
        assert_eq!(
            b.forward(Tensor::zeros([2, 12, 7], &device)).dims(),
            [2, 12, 16]
        );
        let r = ConditionalResidualBlock1d::new(7, 16, 26, &c, &device);
        let y = r.forward(
            Tensor::zeros([2, 12, 7], &device),
            Tensor::zeros([2, 32], &device),
        );
        assert_eq!(y.dims(), [2, 12, 16]);
        assert_eq!(sinusoidal_embedding(&[0, 5], 16).len(), 32);
    }

    fn max_diff(a: Tensor<3>, b: Tensor<3>) -> f32 {
        let a: Vec<f32> = a.into_data().try_to_vec().unwrap();
        let b: Vec<f32> = b.into_data().try_to_vec().unwrap();
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(&b)
            .map(|(p, q)| (p - q).abs())
            .fold(0.0, f32::max)
    }

    fn normal(shape: [usize; 3], device: &Device) -> Tensor<3> {
        Tensor::<3>::random(shape, burn::tensor::Distribution::Normal(0.0, 1.0), device)
    }

    /// The U-Net's convolutions: "same" with kernels 1 and 5, the stride-2 downsample.
    fn convs(c: usize, c_out: usize, device: &Device) -> Vec<Conv1d> {
        [(1, 1, 0), (5, 1, 2), (3, 2, 1)]
            .into_iter()
            .map(|(k, stride, p)| {
                Conv1dConfig::new(c, c_out, k)
                    .with_stride(stride)
                    .with_padding(PaddingConfig1d::Explicit(p, p))
                    .init(device)
            })
            .collect()
    }

    #[test]
    fn channel_last_conv_and_norm_match_burn() {
        let device = Device::flex();
        for conv in convs(6, 4, &device) {
            let x = normal([2, 6, 8], &device);
            let want = conv.forward(x.clone());
            let got = conv1d_last(&conv, x.swap_dims(1, 2)).swap_dims(1, 2);
            assert!(max_diff(want, got) < 1e-5, "k = {}", conv.kernel_size);
        }
        let mut norm = GroupNormConfig::new(2, 8).init(&device);
        norm.gamma = norm.gamma.map(|g| g.map(|g| g.add_scalar(0.5)));
        norm.beta = norm.beta.map(|b| b.map(|b| b.add_scalar(-0.25)));
        let x = normal([3, 8, 5], &device).mul_scalar(3.0).add_scalar(1.0);
        let want = norm.forward(x.clone());
        let got = group_norm_last(&norm, x.swap_dims(1, 2)).swap_dims(1, 2);
        assert!(max_diff(want, got) < 1e-5);
    }

    /// Input, weight and bias gradients equal burn's `Conv1d` for each of the U-Net's
    /// convolutions, on a batch whose positions outweigh the weight and on one of two
    /// positions.
    #[test]
    fn channel_last_conv_gradients_match_burn() {
        let device = Device::flex().autodiff();
        for (b, t, c, c_out) in [(4, 8, 6, 4), (1, 2, 16, 32)] {
            for conv in convs(c, c_out, &device) {
                let x = normal([b, c, t], &device).require_grad();
                let loss = |y: Tensor<3>| (y.clone() * y).sum();
                let want = loss(conv.forward(x.clone())).backward();
                let got =
                    loss(conv1d_last(&conv, x.clone().swap_dims(1, 2)).swap_dims(1, 2)).backward();
                let (w, bias) = (conv.weight.val(), conv.bias.as_ref().unwrap().val());
                let as3 = |t: Tensor<1>| t.reshape([1, 1, c_out]);
                let pairs = [
                    (x.grad(&want), x.grad(&got)),
                    (w.grad(&want), w.grad(&got)),
                    (bias.grad(&want).map(as3), bias.grad(&got).map(as3)),
                ];
                for (i, (want, got)) in pairs.into_iter().enumerate() {
                    let d = max_diff(want.unwrap(), got.unwrap());
                    assert!(
                        d < 1e-3,
                        "{b}×{t}, k {}, gradient {i}: {d}",
                        conv.kernel_size
                    );
                }
            }
        }
    }

    #[test]
    fn unet_maps_sequences_to_sequences() {
        let device = Device::flex();
        let net = ConditionalUnet1d::new(&config(), &device);
        assert_eq!(net.down.len(), 3);
        assert_eq!(net.up.len(), 2);
        let x = normal([2, 16, 7], &device);
        let g = Tensor::<2>::random(
            [2, 10],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &device,
        );
        assert_eq!(net.forward(x, &[7, 7], g).dims(), [2, 16, 7]);
    }
}
