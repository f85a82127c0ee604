//! `[act]` and `[act_train]` settings. `Default` is LeRobot's ACT with the paper's chunk of
//! 16 and receding horizon of 8.

use serde::{Deserialize, Serialize};

use crate::adamw::AdamWParams;
use crate::config::check_training_loop;
use crate::device::TrainDevice;
use crate::resnet::{ImageInput, ResnetConfig};
use crate::{Error, Result};

/// ACT's architecture (Zhao et al. 2023, LeRobot defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActConfig {
    /// Camera input: `rgb` for ACT(RGB), `tob` for ACT(TOB) (`rgbd` also works).
    pub image_input: ImageInput,
    /// Image size at the policy input (paper 240×320).
    pub obs_height: usize,
    pub obs_width: usize,
    /// ResNet-18 base width (64); 16 or 32 only for tests.
    pub resnet_base_width: usize,
    /// Actions per predicted chunk = learned decoder queries (paper 16).
    pub chunk_size: usize,
    /// Actions executed per re-plan (paper 8, as the diffusion policies).
    pub n_action_steps: usize,
    /// Transformer width, heads, feed-forward width.
    pub dim_model: usize,
    pub n_heads: usize,
    pub dim_feedforward: usize,
    /// Layers of the CVAE encoder, the transformer encoder and the decoder (4, 4, 1).
    pub n_vae_encoder_layers: usize,
    pub n_encoder_layers: usize,
    pub n_decoder_layers: usize,
    /// CVAE latent width (32).
    pub latent_dim: usize,
    pub dropout: f64,
    /// Weight of the KL term (10).
    pub kl_weight: f64,
    /// Seed of the weight initialisation.
    pub seed: u64,
}

impl Default for ActConfig {
    fn default() -> Self {
        Self {
            image_input: ImageInput::Rgb,
            obs_height: 240,
            obs_width: 320,
            resnet_base_width: 64,
            chunk_size: 16,
            n_action_steps: 8,
            dim_model: 512,
            n_heads: 8,
            dim_feedforward: 3200,
            n_vae_encoder_layers: 4,
            n_encoder_layers: 4,
            n_decoder_layers: 1,
            latent_dim: 32,
            dropout: 0.1,
            kl_weight: 10.0,
            seed: 0,
        }
    }
}

impl ActConfig {
    /// The quick preset's size: 96×128 images, everything else as the paper.
    pub fn quick() -> Self {
        Self {
            obs_height: 96,
            obs_width: 128,
            ..Self::default()
        }
    }

    pub fn resnet(&self) -> ResnetConfig {
        ResnetConfig {
            in_channels: self.image_input.channels(),
            base_width: self.resnet_base_width,
        }
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        self.resnet().validate()?;
        if self.obs_height < 1 || self.obs_width < 1 {
            return bad(format!(
                "act obs size {}×{} is empty",
                self.obs_height, self.obs_width
            ));
        }
        if self.chunk_size == 0 || self.n_action_steps == 0 || self.n_action_steps > self.chunk_size
        {
            return bad(format!(
                "act needs 1 ≤ n_action_steps ({}) ≤ chunk_size ({})",
                self.n_action_steps, self.chunk_size
            ));
        }
        if self.n_heads == 0 || self.dim_model == 0 || !self.dim_model.is_multiple_of(self.n_heads)
        {
            return bad(format!(
                "act dim_model {} must be a positive multiple of n_heads {}",
                self.dim_model, self.n_heads
            ));
        }
        if !self.dim_model.is_multiple_of(4) {
            return bad(format!(
                "act dim_model {} must be a multiple of 4 (2-D sine embedding)",
                self.dim_model
            ));
        }
        if self.dim_feedforward == 0
            || self.latent_dim == 0
            || self.n_vae_encoder_layers == 0
            || self.n_encoder_layers == 0
            || self.n_decoder_layers == 0
        {
            return bad("act widths and layer counts must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.dropout) || self.kl_weight.is_nan() || self.kl_weight < 0.0 {
            return bad(format!(
                "act dropout {} must be in [0, 1) and kl_weight {} non-negative",
                self.dropout, self.kl_weight
            ));
        }
        Ok(())
    }
}

/// ACT's optimisation (LeRobot): AdamW with a constant learning rate of 1e-5 for the
/// backbone and the transformer alike (so one parameter group), weight decay 1e-4,
/// PyTorch's betas (0.9, 0.999), epsilon 1e-8; batch 8; no EMA.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActTrainConfig {
    pub batch_size: usize,
    pub epochs: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub adam_eps: f64,
    /// Held-out episode fraction and split seed (as the diffusion policies: 10 %, 42).
    pub val_ratio: f64,
    pub split_seed: u64,
    /// Stop after this many epochs without a lower validation loss; 0 disables.
    pub patience: usize,
    /// Seed of batch order and of the CVAE's reparameterisation noise.
    pub seed: u64,
    pub progress: bool,
    /// Where the optimiser steps run ([`TrainDevice`]); a resumed run may change it.
    pub device: TrainDevice,
}

impl Default for ActTrainConfig {
    fn default() -> Self {
        Self {
            batch_size: 8,
            epochs: 2000,
            lr: 1e-5,
            weight_decay: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            adam_eps: 1e-8,
            val_ratio: 0.1,
            split_seed: 42,
            patience: 0,
            seed: 0,
            progress: true,
            device: TrainDevice::Cpu,
        }
    }
}

impl ActTrainConfig {
    /// The optimiser's constants.
    pub fn adamw(&self) -> AdamWParams {
        AdamWParams::from_f64(self.beta1, self.beta2, self.adam_eps, self.weight_decay)
    }

    pub fn validate(&self) -> Result<()> {
        check_training_loop(
            "act ",
            self.device,
            self.batch_size,
            self.epochs,
            self.lr,
            self.val_ratio,
        )
    }
}
