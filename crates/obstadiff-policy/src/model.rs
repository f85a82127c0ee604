//! The trainable network of the policy: the observation encoder (ObstaDiff's structured
//! encoder, or DP's ResNet-18 for the baselines) and the U-Net, with the ε-prediction loss
//! (Eq. loss of §3.4).

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Tensor, TensorData};

use crate::config::{EncoderKind, POSE_DIM, PolicyConfig};
use crate::encoder::{EncoderConfig, StructuredObsEncoder};
use crate::resnet::{Crop, DpResnetEncoder, ObsEncoder};
use crate::scheduler::PredictionType;
use crate::unet::{ConditionalUnet1d, UnetConfig};
use crate::{Error, Result};

/// A batch in network units: images in `[0, 1]`, poses and actions normalised to `[−1, 1]`.
#[derive(Clone, Debug)]
pub struct Batch {
    pub size: usize,
    /// `size · T_o` frames, `image_input.channels() × H × W` each (the TOB for ObstaDiff).
    pub tobs: Vec<f32>,
    /// `size · T_o` rows of the state: the pose (7), then `observed_joints` joint
    /// positions ([`crate::Normalizer::normalize_state`]).
    pub poses: Vec<f32>,
    /// Clean (normalised) actions `size × horizon × 7`.
    pub actions: Vec<f32>,
    /// The same actions noised at `timesteps`.
    pub noisy_actions: Vec<f32>,
    /// The noise that was added, same shape.
    pub noise: Vec<f32>,
    /// Diffusion step per sample.
    pub timesteps: Vec<usize>,
}

impl Batch {
    /// The samples `range` of the batch, in order.
    pub fn samples(&self, range: std::ops::Range<usize>) -> Batch {
        let n = self.size.max(1);
        let rows = |v: &[f32]| {
            let per = v.len() / n;
            v[range.start * per..range.end * per].to_vec()
        };
        Batch {
            size: range.len(),
            tobs: rows(&self.tobs),
            poses: rows(&self.poses),
            actions: rows(&self.actions),
            noisy_actions: rows(&self.noisy_actions),
            noise: rows(&self.noise),
            timesteps: self.timesteps[range].to_vec(),
        }
    }

    /// A batch of `size` uniform random samples for `policy` (the tests' input).
    #[cfg(test)]
    pub(crate) fn random(policy: &PolicyConfig, size: usize, seed: u64) -> Batch {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let frames = size * policy.n_obs_steps;
        let pixels = policy.image_input.channels() * policy.obs_height * policy.obs_width;
        let actions = size * policy.horizon * POSE_DIM;
        let mut uniform = |n: usize, lo: f32| (0..n).map(|_| rng.random_range(lo..1.0)).collect();
        Batch {
            size,
            tobs: uniform(frames * pixels, 0.0),
            poses: uniform(frames * policy.state_dim(), -1.0),
            actions: uniform(actions, -1.0),
            noisy_actions: uniform(actions, -1.0),
            noise: uniform(actions, -1.0),
            timesteps: (0..size)
                .map(|_| rng.random_range(0..policy.num_train_timesteps))
                .collect(),
        }
    }
}

/// Encoder + U-Net.
#[derive(Module, Debug)]
pub struct DiffusionModel {
    pub encoder: ObsEncoder,
    pub unet: ConditionalUnet1d,
}

impl DiffusionModel {
    /// Fresh weights, drawn from the device's generator seeded with `config.seed`. The
    /// encoder is drawn first, so a structured model gets the same weights as before the
    /// encoder seam.
    pub fn new(config: &PolicyConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        device.seed(config.seed);
        let encoder = match config.encoder {
            EncoderKind::Structured => ObsEncoder::Structured(StructuredObsEncoder::new(
                EncoderConfig {
                    mask_channels: config.mask_channels,
                    depth_channels: config.depth_channels,
                },
                device,
            )),
            EncoderKind::Resnet18 => {
                ObsEncoder::Resnet(DpResnetEncoder::new(config.resnet_config(), device)?)
            }
        };
        let unet = ConditionalUnet1d::new(&unet_config(config), device);
        Ok(Self { encoder, unet })
    }

    /// [`DiffusionModel::new`] drawn on the CPU (autodiff flex) and moved to `device`, so a
    /// seed gives the same starting weights on every training device.
    pub fn new_on(config: &PolicyConfig, device: &Device) -> Result<Self> {
        Ok(moved_from_flex(
            Self::new(config, &Device::flex().autodiff())?,
            device,
        ))
    }

    /// Mean squared error of the U-Net's prediction: of the noise, or with
    /// `prediction_type = "sample"` of the clean actions.
    pub fn loss(
        &self,
        batch: &Batch,
        config: &PolicyConfig,
        device: &Device,
        crop: Crop,
    ) -> Result<Tensor<1>> {
        let (b, t_o, c, h, w) = (
            batch.size,
            config.n_obs_steps,
            config.image_input.channels(),
            config.obs_height,
            config.obs_width,
        );
        let n_actions = b * config.horizon * POSE_DIM;
        if batch.tobs.len() != b * t_o * c * h * w
            || batch.poses.len() != b * t_o * config.state_dim()
            || [&batch.actions, &batch.noisy_actions, &batch.noise]
                .iter()
                .any(|a| a.len() != n_actions)
        {
            return Err(Error::Data(format!(
                "batch of {b} holds {} image and {} state values, expected {} frames of {c}×{h}×{w}",
                batch.tobs.len(),
                batch.poses.len(),
                b * t_o
            )));
        }
        let images = Tensor::<4>::from_data(
            TensorData::new(batch.tobs.clone(), [b * t_o, c, h, w]),
            device,
        );
        let poses = Tensor::<2>::from_data(
            TensorData::new(batch.poses.clone(), [b * t_o, config.state_dim()]),
            device,
        );
        let shape = [b, config.horizon, POSE_DIM];
        let noisy =
            Tensor::<3>::from_data(TensorData::new(batch.noisy_actions.clone(), shape), device);
        let target = match config.prediction_type {
            PredictionType::Epsilon => &batch.noise,
            PredictionType::Sample => &batch.actions,
        };
        let target = Tensor::<3>::from_data(TensorData::new(target.clone(), shape), device);
        let cond = self.encoder.global_cond(images, poses, b, crop)?;
        let pred = self.unet.forward(noisy, &batch.timesteps, cond);
        Ok((pred - target).square().mean())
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

/// `model`, made on flex, on `device`. burn draws a weight lazily, on the device it is on at
/// its first use, so the weights are drawn before the move; on flex itself they stay lazy,
/// drawn as they always were.
pub(crate) fn moved_from_flex<M: Module>(model: M, device: &Device) -> M {
    if *device == Device::flex() {
        return model;
    }
    model.visit(&mut DrawWeights);
    // `fork`, not `to_device`: a moved autodiff weight stays a tracked leaf.
    model.fork(device)
}

/// Draws every lazily initialised weight of a module (the first `val()` does).
struct DrawWeights;

impl ModuleVisitor for DrawWeights {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let _ = param.val();
    }
}
