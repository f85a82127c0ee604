//! Speed measurements on synthetic inputs (random weights, random TOBs): one denoising
//! step and one full re-plan at batch 1, and training throughput — what
//! `obstadiff bench policy` prints and the criterion benches time.

use std::time::Instant;

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use obstadiff_core::sampler::{SequenceSampler, SequenceSpec};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::Result;
use crate::batch_grads::batch_gradients;
use crate::config::{InferenceWeights, POSE_DIM, PolicyConfig, TrainConfig};
use crate::data::TrainingSet;
use crate::device::TrainDevice;
use crate::ema::{Ema, EmaConfig};
use crate::model::DiffusionModel;
use crate::normalizer::{MinMax, Normalizer};
use crate::policy::DiffusionPolicy;
use crate::scheduler::NoiseSchedule;
use crate::train::Batcher;

/// Measured figures; field names are the keys of `obstadiff bench policy --json`.
#[derive(Clone, Debug, Serialize)]
pub struct SpeedReport {
    pub down_dims: Vec<usize>,
    pub obs_hw: [usize; 2],
    pub ddim_steps: usize,
    pub batch: usize,
    pub threads: usize,
    pub unet_params: usize,
    pub encoder_params: usize,
    /// Storage of the inference U-Net's convolution weights in the timed policy.
    pub inference_weights: InferenceWeights,
    /// Median of one DDIM step (U-Net forward + scheduler update), batch 1.
    pub step_ms: f64,
    /// Median of one re-plan: encoder on `T_o` frames + `ddim_steps` steps, batch 1.
    pub replan_ms: f64,
    /// Training throughput at `batch`: forward, backward, AdamW and EMA update.
    pub train_samples_per_s: f64,
    /// Where the training steps ran (`train.device`); inference always runs on the CPU.
    pub train_device: TrainDevice,
}

/// Threads the flex backend's rayon pool uses.
pub fn threads() -> usize {
    std::env::var("RAYON_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n| n > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Random frames: `n` TOBs (masks one-hot per pixel, depth uniform) and poses.
pub fn synthetic_frames(
    config: &PolicyConfig,
    n: usize,
    seed: u64,
) -> (Vec<f32>, Vec<[f32; POSE_DIM]>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let hw = config.obs_height * config.obs_width;
    let mut tobs = vec![0.0f32; n * 4 * hw];
    for f in 0..n {
        let t = &mut tobs[f * 4 * hw..(f + 1) * 4 * hw];
        for p in 0..hw {
            t[rng.random_range(0..3) * hw + p] = 1.0;
            t[3 * hw + p] = rng.random();
        }
    }
    let poses = (0..n)
        .map(|_| {
            let mut p = [0.0f32; POSE_DIM];
            for v in &mut p[..3] {
                *v = rng.random_range(-0.5..0.5);
            }
            p[6] = 1.0;
            p
        })
        .collect();
    (tobs, poses)
}

/// Normaliser mapping `[−1, 1]` to itself in every dimension, with `joints` joint
/// dimensions.
fn unit_normalizer(joints: usize) -> Result<Normalizer> {
    let unit = |d: usize| MinMax::fit([&vec![-1.0f32; d][..], &vec![1.0f32; d][..]], d);
    Ok(Normalizer {
        action: unit(POSE_DIM)?,
        ee_pose: unit(POSE_DIM)?,
        joints: (joints > 0).then(|| unit(joints)).transpose()?,
    })
}

/// Raw states of synthetic `poses` (the pose, then `config.observed_joints` zero joint
/// positions per frame).
fn synthetic_states(config: &PolicyConfig, poses: &[[f32; POSE_DIM]]) -> Vec<f32> {
    let zeros = std::iter::repeat_n(0.0, config.observed_joints);
    poses
        .iter()
        .flat_map(|p| p.iter().copied().chain(zeros.clone()))
        .collect()
}

/// A policy with freshly initialised weights, for timing.
pub fn synthetic_policy(config: &PolicyConfig) -> Result<DiffusionPolicy> {
    let device = Device::flex();
    let model = DiffusionModel::new(config, &device)?;
    DiffusionPolicy::new(
        model,
        config.clone(),
        unit_normalizer(config.observed_joints)?,
        device,
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Runs the measurements: `step_reps` timed denoising steps, `replans` timed re-plans and
/// `train_steps` timed optimiser steps (each after one untimed warm-up).
pub fn measure(
    config: &PolicyConfig,
    train: &TrainConfig,
    step_reps: usize,
    replans: usize,
    train_steps: usize,
) -> Result<SpeedReport> {
    config.validate()?;
    let mut policy = synthetic_policy(config)?;
    let (tobs, poses) = synthetic_frames(config, config.n_obs_steps, 1);
    let flat_poses = synthetic_states(config, &poses);

    let cond = policy.condition(&tobs, &flat_poses, 1)?;
    let mut x = policy.initial_noise(1);
    policy.denoise_step(&cond, &mut x, 0)?;
    let n = config.num_inference_steps;
    let mut steps = Vec::new();
    for r in 0..step_reps.max(1) {
        let t = Instant::now();
        policy.denoise_step(&cond, &mut x, r % n)?;
        steps.push(t.elapsed().as_secs_f64() * 1e3);
    }
    policy.plan(&tobs, &flat_poses, 1)?;
    let mut plans = Vec::new();
    for _ in 0..replans.max(1) {
        let t = Instant::now();
        policy.plan(&tobs, &flat_poses, 1)?;
        plans.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let model = DiffusionModel::new(config, &Device::flex())?;
    let report = SpeedReport {
        down_dims: config.down_dims.clone(),
        obs_hw: [config.obs_height, config.obs_width],
        ddim_steps: n,
        batch: 1,
        threads: threads(),
        unet_params: model.unet.num_params(),
        encoder_params: model.encoder.num_params(),
        inference_weights: policy.inference_weights(),
        step_ms: median(steps),
        replan_ms: median(plans),
        train_samples_per_s: train_throughput(config, train, train_steps)?,
        train_device: train.device,
    };
    Ok(report)
}

/// One training step of a fresh model on synthetic data, repeatable: what
/// [`train_throughput`] and the criterion bench time.
pub struct TrainStepBench {
    config: PolicyConfig,
    lr: f64,
    data: TrainingSet,
    sampler: SequenceSampler,
    schedule: NoiseSchedule,
    normalizer: Normalizer,
    samples: Vec<usize>,
    rng: ChaCha8Rng,
    device: Device,
    model: Option<DiffusionModel>,
    ema: Ema,
    optim: ModuleOptimizer,
}

impl TrainStepBench {
    pub fn new(config: &PolicyConfig, train: &TrainConfig) -> Result<Self> {
        let frames = config.horizon + 4;
        let (tobs, poses) = synthetic_frames(config, frames, 2);
        let data = TrainingSet::new(
            config.obs_height,
            config.obs_width,
            tobs,
            poses.clone(),
            poses,
            vec![frames as u64],
        )?
        .with_joints(
            config.observed_joints,
            vec![0.0; frames * config.observed_joints],
        )?;
        let spec = SequenceSpec::diffusion_policy(
            config.horizon,
            config.n_obs_steps,
            config.n_action_steps,
        );
        let sampler = SequenceSampler::new(data.episode_ends(), &[0], spec)?;
        let device = train.device.open()?.autodiff();
        let model = DiffusionModel::new_on(config, &device)?;
        let ema = Ema::new(
            &model,
            EmaConfig {
                power: train.ema_power,
                inv_gamma: train.ema_inv_gamma,
                max_decay: train.ema_max_decay,
            },
        );
        let optim = train.adamw().init();
        let samples = (0..train.batch_size).map(|i| i % sampler.len()).collect();
        Ok(Self {
            config: config.clone(),
            lr: train.lr,
            data,
            sampler,
            schedule: NoiseSchedule::squaredcos_cap_v2(config.num_train_timesteps)?,
            normalizer: unit_normalizer(config.observed_joints)?,
            samples,
            rng: ChaCha8Rng::seed_from_u64(3),
            device,
            model: Some(model),
            ema,
            optim,
        })
    }

    /// Batch assembly, forward, backward, AdamW and EMA update; returns the loss.
    pub fn step(&mut self) -> Result<f32> {
        let batcher = Batcher {
            data: &self.data,
            policy: &self.config,
            normalizer: &self.normalizer,
            schedule: &self.schedule,
            shift_px: 0,
        };
        let batch = batcher.batch(&self.sampler, &self.samples, &mut self.rng)?;
        let model = self
            .model
            .take()
            .ok_or_else(|| crate::Error::Data("a previous step failed".into()))?;
        let (grads, loss) = batch_gradients(&model, &batch, &self.config, &self.device, None)?;
        let model = self.optim.step(self.lr, model, grads);
        self.ema.update(&model);
        self.model = Some(model);
        Ok(loss as f32)
    }
}

/// Samples per second of full training steps at `train.batch_size` (after one untimed
/// warm-up step).
pub fn train_throughput(config: &PolicyConfig, train: &TrainConfig, steps: usize) -> Result<f64> {
    let mut bench = TrainStepBench::new(config, train)?;
    bench.step()?;
    let t = Instant::now();
    for _ in 0..steps.max(1) {
        bench.step()?;
    }
    Ok((steps.max(1) * train.batch_size) as f64 / t.elapsed().as_secs_f64())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::half_gemm;

    #[test]
    fn reports_finite_figures_and_the_weights_used() {
        let mut config = PolicyConfig::tiny();
        config.inference_weights = InferenceWeights::F16;
        let train = TrainConfig {
            batch_size: 2,
            ..TrainConfig::default()
        };
        let r = measure(&config, &train, 2, 1, 1).unwrap();
        for v in [r.step_ms, r.replan_ms, r.train_samples_per_s] {
            assert!(v.is_finite() && v > 0.0, "{r:?}");
        }
        assert_eq!(r.ddim_steps, config.num_inference_steps);
        assert_eq!(
            r.inference_weights == InferenceWeights::F16,
            half_gemm::available()
        );
    }
}
