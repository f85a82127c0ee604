//! The trainable network of the policy: the structured encoder and the U-Net, with the
//! ε-prediction loss (Eq. loss of §3.4).

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};

use crate::config::{POSE_DIM, PolicyConfig};
use crate::encoder::{EncoderConfig, StructuredObsEncoder};
use crate::unet::{ConditionalUnet1d, UnetConfig};

/// A batch in network units: TOBs in `[0, 1]`, poses and actions normalised to `[−1, 1]`.
#[derive(Clone, Debug)]
pub struct Batch {
    pub size: usize,
    /// `size · T_o` frames, `4 × H × W` each.
    pub tobs: Vec<f32>,
    /// `size · T_o` rows of 7.
    pub poses: Vec<f32>,
    /// Noisy actions `size × horizon × 7`.
    pub noisy_actions: Vec<f32>,
    /// The noise that was added, same shape.
    pub noise: Vec<f32>,
    /// Diffusion step per sample.
    pub timesteps: Vec<usize>,
}

/// Encoder + U-Net.
#[derive(Module, Debug)]
pub struct DiffusionModel {
    pub encoder: StructuredObsEncoder,
    pub unet: ConditionalUnet1d,
}

impl DiffusionModel {
    /// Fresh weights, drawn from the device's generator seeded with `config.seed`.
    pub fn new(config: &PolicyConfig, device: &Device) -> Self {
        device.seed(config.seed);
        let encoder = StructuredObsEncoder::new(
            EncoderConfig {
                mask_channels: config.mask_channels,
                depth_channels: config.depth_channels,
            },
            device,
        );
        let unet = ConditionalUnet1d::new(&unet_config(config), device);
        Self { encoder, unet }
    }

    /// Global condition `[B, T_o · 103]` from `tobs [B·T_o, 4, H, W]` and `poses [B·T_o, 7]`.
    pub fn global_cond(&self, tobs: Tensor<4>, poses: Tensor<2>, batch: usize) -> Tensor<2> {
        let feats = self.encoder.forward(tobs, poses);
        let [rows, d] = feats.dims();
        feats.reshape([batch, rows / batch.max(1) * d])
    }

    /// Mean squared error between the true and the predicted noise.
    pub fn loss(&self, batch: &Batch, config: &PolicyConfig, device: &Device) -> Tensor<1> {
        let (b, t_o, h, w) = (
            batch.size,
            config.n_obs_steps,
            config.obs_height,
            config.obs_width,
        );
        let tobs = Tensor::<4>::from_data(
            TensorData::new(batch.tobs.clone(), [b * t_o, 4, h, w]),
            device,
        );
        let poses = Tensor::<2>::from_data(
            TensorData::new(batch.poses.clone(), [b * t_o, POSE_DIM]),
            device,
        );
        let shape = [b, config.horizon, POSE_DIM];
        let noisy =
            Tensor::<3>::from_data(TensorData::new(batch.noisy_actions.clone(), shape), device);
        let noise = Tensor::<3>::from_data(TensorData::new(batch.noise.clone(), shape), device);
        let cond = self.global_cond(tobs, poses, b);
        let pred = self.unet.forward(noisy, &batch.timesteps, cond);
        (pred - noise).square().mean()
    }
}

/// The U-Net settings implied by a policy config.
pub fn unet_config(config: &PolicyConfig) -> UnetConfig {
    UnetConfig {
        input_dim: POSE_DIM,
        global_cond_dim: config.global_cond_dim(),
        step_embed_dim: config.step_embed_dim,
        down_dims: config.down_dims.clone(),
        kernel_size: config.kernel_size,
        n_groups: config.n_groups,
    }
}
