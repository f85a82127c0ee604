//! `[policy]` and `[train]` configuration sections. `Default` is the paper's setting.

use serde::{Deserialize, Serialize};

pub use crate::action_frame::ActionFrame;
use crate::adamw::AdamWParams;
use crate::device::TrainDevice;
use crate::resnet::{DpResnetEncoder, ImageInput, ResnetConfig};
use crate::scheduler::PredictionType;
use crate::{Error, Result};

/// Dimension of an action and of the end-effector pose: `[x, y, z, qx, qy, qz, qw]`.
pub const POSE_DIM: usize = 7;

/// Which observation encoder conditions the U-Net.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderKind {
    /// ObstaDiff's structured TOB encoder (§3.3).
    Structured,
    /// Diffusion Policy's GroupNorm ResNet-18 (the DP baselines of §4.1).
    Resnet18,
}

/// The diffusion policy's architecture and sampling settings (§3.3–3.4, App. A.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// TOB height at the policy input (paper 240).
    pub obs_height: usize,
    /// TOB width at the policy input (paper 320).
    pub obs_width: usize,
    /// Predicted actions per chunk (paper 16).
    pub horizon: usize,
    /// Observation steps `T_o` (paper 2).
    pub n_obs_steps: usize,
    /// Actions executed per re-plan (paper 8).
    pub n_action_steps: usize,
    /// The observation encoder: `structured` (ObstaDiff) or `resnet18` (DP baselines).
    pub encoder: EncoderKind,
    /// The image per frame: `tob` (ObstaDiff, DP(TOB)), `rgb` or `rgbd` (ResNet only).
    pub image_input: ImageInput,
    /// Channel widths of the mask and depth encoder branches (paper 32, 16; structured only).
    pub mask_channels: usize,
    pub depth_channels: usize,
    /// ResNet-18 stem width (64 in ResNet-18; `resnet18` encoder only).
    pub resnet_base_width: usize,
    /// U-Net channel widths per level (Diffusion Policy image configs: [512, 1024, 2048]).
    pub down_dims: Vec<usize>,
    /// U-Net temporal kernel size (5).
    pub kernel_size: usize,
    /// U-Net GroupNorm groups (8).
    pub n_groups: usize,
    /// Sinusoidal step-embedding width (128).
    pub step_embed_dim: usize,
    /// Diffusion steps `K` in training (100).
    pub num_train_timesteps: usize,
    /// DDIM steps per re-plan (paper 100).
    pub num_inference_steps: usize,
    /// Chunks sampled per re-plan (Diffusion Policy: 1). With more, the policy executes
    /// one of them, chosen by `sample_choice`.
    pub samples_per_plan: usize,
    /// Which of several samples per re-plan is executed (see [`SampleChoice`]).
    pub sample_choice: SampleChoice,
    /// Frame of the predicted actions: `base` (absolute poses, Diffusion Policy),
    /// `end-effector` (relative to the latest observed pose), or in joint space `joints` /
    /// `joint-offsets` (see [`ActionFrame`]).
    pub action_frame: ActionFrame,
    /// What the U-Net predicts: `epsilon` (the paper, Diffusion Policy) or `sample` (the
    /// clean actions; see [`PredictionType`] for why a short run needs it).
    pub prediction_type: PredictionType,
    /// How the inference U-Net stores its convolution weights: `f32` (as trained) or `f16`
    /// (half the bytes a denoising step reads; see [`InferenceWeights`]). Not a property of
    /// the checkpoint: a policy can be loaded either way.
    pub inference_weights: InferenceWeights,
    /// Joint positions appended to the observed end-effector pose per step (0: the paper's
    /// 7-D pose only). The low-dimensional robot state of LeRobot's `observation.state`;
    /// for a redundant arm it tells the policy where the elbow is, which the tool pose
    /// does not. Needs a dataset that recorded them.
    pub observed_joints: usize,
    /// Seed of the weight initialisation and of the sampling noise.
    pub seed: u64,
}

/// Which of a re-plan's `samples_per_plan` chunks the policy executes. Not a property of the
/// checkpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SampleChoice {
    /// The sample nearest the others ([`crate::policy::medoids`]).
    #[default]
    Medoid,
    /// The sample whose positions over the steps it shares with the previous chunk are
    /// nearest that chunk's (the backward coherence of Liu et al.'s bidirectional decoding),
    /// so that successive chunks keep to one way round an obstacle; the medoid at an
    /// episode's first re-plan ([`crate::policy::most_coherent`]).
    Coherent,
}

/// Storage of the inference U-Net's convolution weights. `F16` rounds each weight to the
/// nearest half float once, at load, and widens it back to `f32` inside the product
/// ([`crate::half_gemm`]): activations and sums stay `f32`, the step reads half the bytes.
/// Where the CPU lacks AVX2/FMA/F16C, `F16` falls back to `F32`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InferenceWeights {
    #[default]
    F32,
    F16,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            obs_height: 240,
            obs_width: 320,
            horizon: 16,
            n_obs_steps: 2,
            n_action_steps: 8,
            encoder: EncoderKind::Structured,
            image_input: ImageInput::Tob,
            mask_channels: 32,
            depth_channels: 16,
            resnet_base_width: 64,
            down_dims: vec![512, 1024, 2048],
            kernel_size: 5,
            n_groups: 8,
            step_embed_dim: 128,
            num_train_timesteps: 100,
            num_inference_steps: 100,
            samples_per_plan: 1,
            sample_choice: SampleChoice::Medoid,
            prediction_type: PredictionType::Epsilon,
            action_frame: ActionFrame::Base,
            inference_weights: InferenceWeights::F32,
            observed_joints: 0,
            seed: 0,
        }
    }
}

impl PolicyConfig {
    /// The size the PyTorch reference figures were measured at (96×128 TOBs, U-Net widths
    /// [64, 128, 256]: 4.1 ms per DDIM step on 2 cores), for the criterion comparison; the
    /// quick preset itself now trains at 48×64 (`configs/quick.toml`). Otherwise the paper.
    pub fn quick() -> Self {
        Self {
            obs_height: 96,
            obs_width: 128,
            down_dims: vec![64, 128, 256],
            ..Self::default()
        }
    }

    /// The ResNet's input channels and width (used by the `resnet18` encoder).
    pub fn resnet_config(&self) -> ResnetConfig {
        ResnetConfig {
            in_channels: self.image_input.channels(),
            base_width: self.resnet_base_width,
        }
    }

    /// Per-step condition width: structured, 2·mask + 2·depth keypoint coordinates + the
    /// 7-D pose (103); ResNet-18, the 512-D pooled feature + the pose (519); each plus
    /// `observed_joints`.
    pub fn obs_feature_dim(&self) -> usize {
        let image_and_pose = match self.encoder {
            EncoderKind::Structured => 2 * self.mask_channels + 2 * self.depth_channels + POSE_DIM,
            EncoderKind::Resnet18 => DpResnetEncoder::out_dim(self.resnet_config()),
        };
        image_and_pose + self.observed_joints
    }

    /// Low-dimensional values per observed frame: the pose and the observed joints.
    pub fn state_dim(&self) -> usize {
        POSE_DIM + self.observed_joints
    }

    /// Global condition width `T_o · D` (206 structured, 1038 ResNet-18).
    pub fn global_cond_dim(&self) -> usize {
        self.n_obs_steps * self.obs_feature_dim()
    }

    /// Checks every constraint the model relies on.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.obs_height < 4 || self.obs_width < 4 {
            return bad(format!(
                "obs resolution {}×{} is below 4×4",
                self.obs_height, self.obs_width
            ));
        }
        if self.n_obs_steps == 0 || self.n_obs_steps > self.horizon {
            return bad(format!(
                "n_obs_steps = {} must be in 1..=horizon ({})",
                self.n_obs_steps, self.horizon
            ));
        }
        if self.n_action_steps == 0 || self.n_obs_steps - 1 + self.n_action_steps > self.horizon {
            return bad(format!(
                "n_action_steps = {} does not fit the horizon {} after {} observation steps",
                self.n_action_steps, self.horizon, self.n_obs_steps
            ));
        }
        match self.encoder {
            EncoderKind::Structured => {
                if self.image_input != ImageInput::Tob {
                    return bad(format!(
                        "the structured encoder reads TOBs, not image_input = {:?}",
                        self.image_input
                    ));
                }
                for (name, c) in [("mask", self.mask_channels), ("depth", self.depth_channels)] {
                    if c == 0 || c % crate::encoder::GROUP_SIZE != 0 {
                        return bad(format!(
                            "{name}_channels = {c} must be a positive multiple of {}",
                            crate::encoder::GROUP_SIZE
                        ));
                    }
                }
            }
            EncoderKind::Resnet18 => self.resnet_config().validate()?,
        }
        if self.down_dims.is_empty() {
            return bad("down_dims is empty".into());
        }
        if let Some(d) = self
            .down_dims
            .iter()
            .find(|&&d| d == 0 || d % self.n_groups != 0)
        {
            return bad(format!(
                "down_dims entry {d} is not a positive multiple of n_groups = {}",
                self.n_groups
            ));
        }
        let factor = 1usize << (self.down_dims.len() - 1);
        if self.horizon == 0 || !self.horizon.is_multiple_of(factor) {
            return bad(format!(
                "horizon {} must be divisible by 2^(levels − 1) = {factor}",
                self.horizon
            ));
        }
        if self.kernel_size.is_multiple_of(2) {
            return bad(format!("kernel_size {} must be odd", self.kernel_size));
        }
        if self.step_embed_dim < 4 || !self.step_embed_dim.is_multiple_of(2) {
            return bad(format!(
                "step_embed_dim {} must be even and ≥ 4",
                self.step_embed_dim
            ));
        }
        if self.num_train_timesteps == 0
            || self.num_inference_steps == 0
            || self.num_inference_steps > self.num_train_timesteps
        {
            return bad(format!(
                "need 1 ≤ num_inference_steps ({}) ≤ num_train_timesteps ({})",
                self.num_inference_steps, self.num_train_timesteps
            ));
        }
        if self.samples_per_plan == 0 {
            return bad("samples_per_plan must be at least 1".into());
        }
        if self.action_frame.is_joint_space() && self.samples_per_plan > 1 {
            return bad(format!(
                "samples_per_plan = {} compares the samples' tool positions, which joint-space \
                 actions (action_frame = {:?}) do not hold",
                self.samples_per_plan, self.action_frame
            ));
        }
        if self.action_frame == ActionFrame::JointOffsets && self.observed_joints != POSE_DIM {
            return bad(format!(
                "joint-offset actions are relative to the observed joint positions: they need \
                 observed_joints = {POSE_DIM}, not {}",
                self.observed_joints
            ));
        }
        Ok(())
    }
}

/// The learning-rate schedule after the linear warm-up, by diffusers' names
/// (`get_scheduler`): Diffusion Policy's `cosine` decays to 0 over all epochs;
/// `constant_with_warmup` holds the base rate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LrScheduler {
    #[default]
    Cosine,
    ConstantWithWarmup,
}

/// Optimisation settings (Diffusion Policy's, App. A / REFERENCE-NOTES).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub epochs: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub beta1: f64,
    pub beta2: f64,
    /// AdamW epsilon, set explicitly (burn's default is 1e-5).
    pub adam_eps: f64,
    /// Linear warm-up steps of the learning-rate schedule.
    pub warmup_steps: usize,
    pub lr_scheduler: LrScheduler,
    pub ema_power: f64,
    pub ema_inv_gamma: f64,
    pub ema_max_decay: f64,
    /// Held-out episode fraction and split seed (paper: 10 %, 42).
    pub val_ratio: f64,
    pub split_seed: u64,
    /// Stop after this many epochs without a lower validation loss; 0 disables.
    pub patience: usize,
    /// Seed of batch order and diffusion noise.
    pub seed: u64,
    /// Draw the progress bar (it is hidden anyway when stderr is not a terminal).
    pub progress: bool,
    /// Image augmentation: every training window's frames are moved by one random shift of
    /// up to this many pixels per axis, borders repeated (DrQ's random shift); validation
    /// and inference see the images as they are. 0 = none (Diffusion Policy's ResNet
    /// methods crop instead, see `resnet`).
    #[serde(default)]
    pub shift_px: usize,
    /// Final-approach emphasis: training windows whose current observation has the tool
    /// within `approach_radius_m` of its episode's last pose (the bottleneck) are drawn
    /// `approach_repeat` times as often, at the same number of optimiser steps per epoch.
    /// The switch pose decides the replay; this spends more of the budget on it. 0 / 1 = off
    /// (Diffusion Policy draws every window once per epoch).
    pub approach_radius_m: f64,
    pub approach_repeat: usize,
    /// Frames a training window may reach past its episode's end, the last frame repeated.
    /// Unset: Diffusion Policy's `n_action_steps − 1`, which never makes the last
    /// `horizon − n_action_steps − n_obs_steps + 1` frames the current observation (LeRobot's
    /// `drop_n_last_frames`); at most `horizon − n_obs_steps`, which observes every frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pad_after: Option<usize>,
    /// Where the optimiser steps run ([`TrainDevice`]); a resumed run may change it.
    pub device: TrainDevice,
}

impl TrainConfig {
    /// The optimiser's constants.
    pub fn adamw(&self) -> AdamWParams {
        AdamWParams::from_f64(self.beta1, self.beta2, self.adam_eps, self.weight_decay)
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            batch_size: 32,
            epochs: 250,
            lr: 1e-4,
            weight_decay: 1e-6,
            beta1: 0.95,
            beta2: 0.999,
            adam_eps: 1e-8,
            warmup_steps: 500,
            lr_scheduler: LrScheduler::Cosine,
            ema_power: 0.75,
            ema_inv_gamma: 1.0,
            ema_max_decay: 0.9999,
            val_ratio: 0.1,
            split_seed: 42,
            patience: 0,
            seed: 0,
            progress: true,
            shift_px: 0,
            approach_radius_m: 0.0,
            approach_repeat: 1,
            pad_after: None,
            device: TrainDevice::Cpu,
        }
    }
}

/// The checks both trainers' configs share; `label` starts each message (`""` or `"act "`).
pub(crate) fn check_training_loop(
    label: &str,
    device: TrainDevice,
    batch_size: usize,
    epochs: usize,
    lr: f64,
    val_ratio: f64,
) -> Result<()> {
    device.check_compiled()?;
    let bad = |m: String| Err(Error::Config(format!("{label}{m}")));
    if batch_size == 0 || epochs == 0 {
        return bad("batch_size and epochs must be at least 1".into());
    }
    if !(lr > 0.0 && lr.is_finite()) {
        return bad(format!("lr = {lr} must be positive"));
    }
    if !(0.0..1.0).contains(&val_ratio) {
        return bad(format!("val_ratio = {val_ratio} must be in [0, 1)"));
    }
    Ok(())
}

impl TrainConfig {
    pub fn validate(&self) -> Result<()> {
        check_training_loop(
            "",
            self.device,
            self.batch_size,
            self.epochs,
            self.lr,
            self.val_ratio,
        )?;
        let bad = |m: String| Err(Error::Config(m));
        if !(0.0..=1.0).contains(&self.ema_max_decay) || self.ema_inv_gamma <= 0.0 {
            return bad("ema_max_decay must be in [0, 1] and ema_inv_gamma positive".into());
        }
        if !(self.approach_radius_m >= 0.0 && self.approach_radius_m.is_finite())
            || self.approach_repeat == 0
        {
            return bad(format!(
                "approach_radius_m = {} must be ≥ 0 and approach_repeat = {} at least 1",
                self.approach_radius_m, self.approach_repeat
            ));
        }
        Ok(())
    }

    /// The learning rate at optimiser step `step` of `total`.
    pub fn learning_rate(&self, step: usize, total: usize) -> f64 {
        match self.lr_scheduler {
            LrScheduler::Cosine => crate::train::cosine_lr(self.lr, step, self.warmup_steps, total),
            LrScheduler::ConstantWithWarmup => {
                self.lr * (step as f64 / self.warmup_steps.max(1) as f64).min(1.0)
            }
        }
    }
}

/// The smallest valid structured policy (8×8 TOBs, U-Net [16, 32]), for unit tests that
/// build a network.
#[cfg(test)]
impl PolicyConfig {
    pub(crate) fn tiny() -> Self {
        Self {
            obs_height: 8,
            obs_width: 8,
            mask_channels: 16,
            depth_channels: 16,
            down_dims: vec![16, 32],
            step_embed_dim: 16,
            ..Self::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_paper_setting_and_valid() {
        let p = PolicyConfig::default();
        p.validate().unwrap();
        assert_eq!(p.obs_feature_dim(), 103);
        assert_eq!(p.global_cond_dim(), 206);
        TrainConfig::default().validate().unwrap();
    }

    #[test]
    fn resnet_encoder_condition_and_checks() {
        let p: PolicyConfig =
            toml::from_str("encoder = \"resnet18\"\nimage_input = \"rgbd\"").unwrap();
        p.validate().unwrap();
        assert_eq!(p.obs_feature_dim(), 519);
        assert_eq!(p.global_cond_dim(), 1038);
        assert_eq!(p.resnet_config().in_channels, 4);
        let rgb = PolicyConfig {
            image_input: ImageInput::Rgb,
            ..PolicyConfig::default()
        };
        assert!(rgb.validate().unwrap_err().to_string().contains("TOB"));
        let narrow = PolicyConfig {
            encoder: EncoderKind::Resnet18,
            resnet_base_width: 24,
            ..PolicyConfig::default()
        };
        assert!(narrow.validate().is_err());
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(toml::from_str::<PolicyConfig>("down_dim = [1]").is_err());
        let p: PolicyConfig = toml::from_str("down_dims = [16, 32]\nhorizon = 15").unwrap();
        assert!(p.validate().unwrap_err().to_string().contains("divisible"));
    }

    #[test]
    fn both_trainers_reject_an_empty_loop_a_bad_rate_and_split() {
        use crate::act::ActTrainConfig;
        let message = |r: Result<()>| r.unwrap_err().to_string();
        TrainConfig::default().validate().unwrap();
        ActTrainConfig::default().validate().unwrap();
        let no_epochs = TrainConfig {
            epochs: 0,
            ..TrainConfig::default()
        };
        assert!(message(no_epochs.validate()).contains("batch_size and epochs"));
        let nan_lr = ActTrainConfig {
            lr: f64::NAN,
            ..ActTrainConfig::default()
        };
        assert!(message(nan_lr.validate()).contains("act lr = NaN"));
        let all_held_out = ActTrainConfig {
            val_ratio: 1.0,
            ..ActTrainConfig::default()
        };
        assert!(message(all_held_out.validate()).contains("act val_ratio = 1 must be in [0, 1)"));
    }
}
