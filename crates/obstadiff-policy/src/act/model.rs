//! ACT's network as LeRobot implements it (`ACT` in `modeling_act.py`), post-norm layers
//! with ReLU feed-forward; positions are added to queries and keys in every layer (DETR).
//!
//! - CVAE encoder (training only): tokens `[CLS, Linear(state), Linear(action)×chunk]` with a
//!   fixed 1-D sinusoidal table → `n_vae_encoder_layers` → `Linear(CLS) → (μ, log σ²)`;
//!   `z = μ + exp(log σ² / 2)·ε` in training and `z = 0` at inference and validation.
//! - Observation side: ResNet-18 `layer4` map → 1×1 conv to `dim_model` → `h·w` tokens with
//!   2-D sine positions (DETR's, normalised to `2π`, temperature 10 000, `y` half then `x`
//!   half); plus `Linear(z)` and `Linear(state)` tokens with two learned positions →
//!   transformer encoder.
//! - Decoder: `chunk_size` zero inputs whose learned positions are the queries → decoder
//!   layers → final LayerNorm → `Linear(dim_model, 7)`.
//!
//! Initialisation as LeRobot: Xavier-uniform for the transformer layers, PyTorch's default
//! (uniform ±1/√fan_in) for the projections, N(0, 1) for the learned embeddings; the
//! backbone as [`crate::resnet`].

use burn::module::{Module, Param};
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    Dropout, DropoutConfig, Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig,
};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use super::config::ActConfig;
use crate::Result;
use crate::config::POSE_DIM;
use crate::resnet::{Resnet18, to_signed};

const XAVIER: Initializer = Initializer::XavierUniform { gain: 1.0 };

fn linear(d_in: usize, d_out: usize, init: Option<Initializer>, device: &Device) -> Linear {
    let c = LinearConfig::new(d_in, d_out);
    match init {
        Some(i) => c.with_initializer(i),
        None => c,
    }
    .init(device)
}

fn layer_norm(d: usize, device: &Device) -> LayerNorm {
    LayerNormConfig::new(d).with_epsilon(1e-5).init(device)
}

fn attention(config: &ActConfig, device: &Device) -> MultiHeadAttention {
    MultiHeadAttentionConfig::new(config.dim_model, config.n_heads)
        .with_dropout(config.dropout)
        .with_initializer(XAVIER)
        .init(device)
}

/// `linear2(dropout(relu(linear1(x))))`.
#[derive(Module, Debug)]
pub struct FeedForward {
    linear1: Linear,
    linear2: Linear,
}

impl FeedForward {
    fn new(config: &ActConfig, device: &Device) -> Self {
        Self {
            linear1: linear(
                config.dim_model,
                config.dim_feedforward,
                Some(XAVIER),
                device,
            ),
            linear2: linear(
                config.dim_feedforward,
                config.dim_model,
                Some(XAVIER),
                device,
            ),
        }
    }

    fn forward(&self, x: Tensor<3>, dropout: &Dropout) -> Tensor<3> {
        self.linear2
            .forward(dropout.forward(relu(self.linear1.forward(x))))
    }
}

/// Post-norm encoder layer: `x = norm1(x + drop(attn(x+pos, x+pos, x)))`,
/// `x = norm2(x + drop(ff(x)))`.
#[derive(Module, Debug)]
pub struct EncoderLayer {
    self_attn: MultiHeadAttention,
    ff: FeedForward,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout: Dropout,
}

impl EncoderLayer {
    fn new(config: &ActConfig, device: &Device) -> Self {
        Self {
            self_attn: attention(config, device),
            ff: FeedForward::new(config, device),
            norm1: layer_norm(config.dim_model, device),
            norm2: layer_norm(config.dim_model, device),
            dropout: DropoutConfig::new(config.dropout).init(),
        }
    }

    fn forward(&self, x: Tensor<3>, pos: Tensor<3>) -> Tensor<3> {
        let qk = x.clone() + pos;
        let a = self
            .self_attn
            .forward(MhaInput::new(qk.clone(), qk, x.clone()))
            .context;
        let x = self.norm1.forward(x + self.dropout.forward(a));
        let f = self.ff.forward(x.clone(), &self.dropout);
        self.norm2.forward(x + self.dropout.forward(f))
    }
}

/// Post-norm decoder layer: self-attention over the queries, cross-attention to the
/// encoder output, feed-forward; each followed by residual + LayerNorm.
#[derive(Module, Debug)]
pub struct DecoderLayer {
    self_attn: MultiHeadAttention,
    cross_attn: MultiHeadAttention,
    ff: FeedForward,
    norm1: LayerNorm,
    norm2: LayerNorm,
    norm3: LayerNorm,
    dropout: Dropout,
}

impl DecoderLayer {
    fn new(config: &ActConfig, device: &Device) -> Self {
        Self {
            self_attn: attention(config, device),
            cross_attn: attention(config, device),
            ff: FeedForward::new(config, device),
            norm1: layer_norm(config.dim_model, device),
            norm2: layer_norm(config.dim_model, device),
            norm3: layer_norm(config.dim_model, device),
            dropout: DropoutConfig::new(config.dropout).init(),
        }
    }

    fn forward(
        &self,
        x: Tensor<3>,
        memory: Tensor<3>,
        query_pos: Tensor<3>,
        memory_pos: Tensor<3>,
    ) -> Tensor<3> {
        let qk = x.clone() + query_pos.clone();
        let a = self
            .self_attn
            .forward(MhaInput::new(qk.clone(), qk, x.clone()))
            .context;
        let x = self.norm1.forward(x + self.dropout.forward(a));
        let c = self
            .cross_attn
            .forward(MhaInput::new(
                x.clone() + query_pos,
                memory.clone() + memory_pos,
                memory,
            ))
            .context;
        let x = self.norm2.forward(x + self.dropout.forward(c));
        let f = self.ff.forward(x.clone(), &self.dropout);
        self.norm3.forward(x + self.dropout.forward(f))
    }
}

/// Fixed 1-D sinusoidal table `[n, d]`: `pos / 10000^(2⌊j/2⌋/d)`, sin at even `j`, cos at odd.
pub fn sinusoidal_table(n: usize, d: usize) -> Vec<f32> {
    let mut t = Vec::with_capacity(n * d);
    for pos in 0..n {
        for j in 0..d {
            let angle = pos as f64 / 10000f64.powf(2.0 * (j / 2) as f64 / d as f64);
            t.push(if j % 2 == 0 { angle.sin() } else { angle.cos() } as f32);
        }
    }
    t
}

/// DETR / LeRobot 2-D sine position embedding of an `h × w` map as `[h·w, d]` (row-major
/// tokens): the first `d/2` values encode the row, the last `d/2` the column.
pub fn sine_2d(h: usize, w: usize, d: usize) -> Vec<f32> {
    let half = d / 2;
    let two_pi = 2.0 * std::f64::consts::PI;
    let eps = 1e-6;
    let encode = |coord: usize, len: usize, out: &mut Vec<f32>| {
        let v = (coord + 1) as f64 / (len as f64 + eps) * two_pi;
        for j in 0..half {
            let x = v / 10000f64.powf(2.0 * (j / 2) as f64 / half as f64);
            out.push(if j % 2 == 0 { x.sin() } else { x.cos() } as f32);
        }
    };
    let mut t = Vec::with_capacity(h * w * d);
    for y in 0..h {
        for x in 0..w {
            encode(y, h, &mut t);
            encode(x, w, &mut t);
        }
    }
    t
}

/// `KL(N(μ, σ²) ‖ N(0, 1))` summed over the latent and averaged over the batch.
pub fn kl_divergence(mu: Tensor<2>, logvar: Tensor<2>) -> Tensor<1> {
    let terms = logvar.clone().add_scalar(1.0) - mu.square() - logvar.exp();
    terms.sum_dim(1).mul_scalar(-0.5).mean()
}

/// Predicted actions and, when the CVAE encoder ran, its posterior.
#[derive(Clone, Debug)]
pub struct ActOutput {
    /// Normalised actions `[B, chunk, 7]`.
    pub actions: Tensor<3>,
    /// `(μ, log σ²)`, each `[B, latent]`.
    pub posterior: Option<(Tensor<2>, Tensor<2>)>,
}

/// The ACT network.
#[derive(Module, Debug)]
pub struct ActModel {
    vae_cls: Param<Tensor<2>>,
    vae_state_proj: Linear,
    vae_action_proj: Linear,
    vae_encoder: Vec<EncoderLayer>,
    vae_latent_proj: Linear,
    pub backbone: Resnet18,
    image_proj: Conv2d,
    latent_proj: Linear,
    state_proj: Linear,
    /// Learned positions of the latent and state tokens.
    pos_1d: Param<Tensor<2>>,
    encoder: Vec<EncoderLayer>,
    decoder: Vec<DecoderLayer>,
    decoder_norm: LayerNorm,
    /// Learned decoder queries, one per action of the chunk.
    queries: Param<Tensor<2>>,
    action_head: Linear,
}

impl ActModel {
    /// Fresh weights, drawn from the device's generator seeded with `config.seed`.
    pub fn new(config: &ActConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        device.seed(config.seed);
        let d = config.dim_model;
        let normal = Initializer::Normal {
            mean: 0.0,
            std: 1.0,
        };
        let layers = |n: usize| (0..n).map(|_| EncoderLayer::new(config, device)).collect();
        let resnet = config.resnet();
        Ok(Self {
            vae_cls: normal.init([1, d], device),
            vae_state_proj: linear(POSE_DIM, d, None, device),
            vae_action_proj: linear(POSE_DIM, d, None, device),
            vae_encoder: layers(config.n_vae_encoder_layers),
            vae_latent_proj: linear(d, 2 * config.latent_dim, None, device),
            backbone: Resnet18::new(resnet, device)?,
            image_proj: Conv2dConfig::new([resnet.feature_dim(), d], [1, 1]).init(device),
            latent_proj: linear(config.latent_dim, d, None, device),
            state_proj: linear(POSE_DIM, d, None, device),
            pos_1d: normal.init([2, d], device),
            encoder: layers(config.n_encoder_layers),
            decoder: (0..config.n_decoder_layers)
                .map(|_| DecoderLayer::new(config, device))
                .collect(),
            decoder_norm: layer_norm(d, device),
            queries: normal.init([config.chunk_size, d], device),
            action_head: linear(d, POSE_DIM, None, device),
        })
    }

    /// `(μ, log σ²)` of the CVAE posterior from the state `[B, 7]` and actions `[B, chunk, 7]`.
    pub fn posterior(&self, state: Tensor<2>, actions: Tensor<3>) -> (Tensor<2>, Tensor<2>) {
        let [b, chunk, _] = actions.dims();
        let [_, d] = self.vae_cls.dims();
        let device = state.device();
        let cls = self.vae_cls.val().reshape([1, 1, d]).expand([b, 1, d]);
        let s = self.vae_state_proj.forward(state).reshape([b, 1, d]);
        let a = self.vae_action_proj.forward(actions);
        let mut x = Tensor::cat(vec![cls, s, a], 1);
        let n = chunk + 2;
        let pos =
            Tensor::<3>::from_data(TensorData::new(sinusoidal_table(n, d), [1, n, d]), &device)
                .expand([b, n, d]);
        for layer in &self.vae_encoder {
            x = layer.forward(x, pos.clone());
        }
        let params = self
            .vae_latent_proj
            .forward(x.slice([0..b, 0..1, 0..d]).reshape([b, d]));
        let latent = params.dims()[1] / 2;
        (
            params.clone().slice([0..b, 0..latent]),
            params.slice([0..b, latent..2 * latent]),
        )
    }

    /// `images [B, C, H, W]` in `[0, 1]`, normalised `state [B, 7]`; with normalised
    /// `actions [B, chunk, 7]` the CVAE encoder gives `z = μ + exp(log σ²/2)·noise`
    /// (`z = μ` without `noise`), without actions `z = 0`.
    pub fn forward(
        &self,
        images: Tensor<4>,
        state: Tensor<2>,
        actions: Option<Tensor<3>>,
        noise: Option<Tensor<2>>,
    ) -> ActOutput {
        let [b, _] = state.dims();
        let device = state.device();
        let [latent_dim, d] = self.latent_proj.weight.dims();
        let (z, posterior) = match actions {
            Some(actions) => {
                let (mu, logvar) = self.posterior(state.clone(), actions);
                let z = match noise {
                    Some(eps) => mu.clone() + logvar.clone().mul_scalar(0.5).exp() * eps,
                    None => mu.clone(),
                };
                (z, Some((mu, logvar)))
            }
            None => (Tensor::zeros([b, latent_dim], &device), None),
        };
        let feats = self
            .image_proj
            .forward(self.backbone.feature_map(to_signed(images)));
        let [_, _, h, w] = feats.dims();
        let img_tokens = feats.reshape([b, d, h * w]).swap_dims(1, 2);
        let latent_tok = self.latent_proj.forward(z).reshape([b, 1, d]);
        let state_tok = self.state_proj.forward(state).reshape([b, 1, d]);
        let mut x = Tensor::cat(vec![latent_tok, state_tok, img_tokens], 1);
        let n = 2 + h * w;
        let pos_2d = Tensor::<2>::from_data(TensorData::new(sine_2d(h, w, d), [h * w, d]), &device);
        let pos = Tensor::cat(vec![self.pos_1d.val(), pos_2d], 0)
            .reshape([1, n, d])
            .expand([b, n, d]);
        for layer in &self.encoder {
            x = layer.forward(x, pos.clone());
        }
        let [chunk, _] = self.queries.dims();
        let query_pos = self
            .queries
            .val()
            .reshape([1, chunk, d])
            .expand([b, chunk, d]);
        let mut y = Tensor::zeros([b, chunk, d], &device);
        for layer in &self.decoder {
            y = layer.forward(y, x.clone(), query_pos.clone(), pos.clone());
        }
        let actions = self.action_head.forward(self.decoder_norm.forward(y));
        ActOutput { actions, posterior }
    }

    /// `L1(actions) + kl_weight · KL`, and the two terms.
    pub fn loss(
        &self,
        images: Tensor<4>,
        state: Tensor<2>,
        actions: Tensor<3>,
        noise: Option<Tensor<2>>,
        kl_weight: f64,
    ) -> ActLoss {
        let out = self.forward(images, state, Some(actions.clone()), noise);
        let l1 = (out.actions - actions).abs().mean();
        let kl = match out.posterior {
            Some((mu, logvar)) => kl_divergence(mu, logvar),
            None => l1.zeros_like(),
        };
        ActLoss {
            total: l1.clone() + kl.clone().mul_scalar(kl_weight),
            l1,
            kl,
        }
    }
}

impl ActModel {
    /// L1 error of the inference prediction (`z = 0`): the validation loss.
    pub fn deployed_l1(
        &self,
        images: Tensor<4>,
        state: Tensor<2>,
        actions: Tensor<3>,
    ) -> Tensor<1> {
        (self.forward(images, state, None, None).actions - actions)
            .abs()
            .mean()
    }
}

/// The training objective and its parts.
#[derive(Clone, Debug)]
pub struct ActLoss {
    pub total: Tensor<1>,
    pub l1: Tensor<1>,
    pub kl: Tensor<1>,
}
