//! Training (§3.4): ε-prediction MSE (or `x0`-MSE, `policy.prediction_type`), AdamW, cosine learning rate with linear warm-up, EMA
//! of the weights, per-epoch validation on held-out episodes, `last`/`best` checkpoints,
//! early stopping and resume.
//!
//! Choices where the paper is silent (Diffusion Policy's unless said): samples are
//! reshuffled every epoch by a ChaCha8 generator seeded with `(seed, epoch)`, the last batch
//! of an epoch may be smaller, the learning rate follows diffusers'
//! `get_cosine_schedule_with_warmup` over all steps of all epochs; the validation loss is
//! computed with the EMA weights (the ones saved and deployed) and a fixed noise seed, so
//! epochs compare on the same noise; `best` is the lowest validation loss (or the lowest
//! training loss when there is no validation episode). The DP baselines' random crops come
//! from a second ChaCha8 generator seeded with `(seed, epoch)` (one draw of it seeds each
//! part of a batch, [`crate::batch_grads`]), so the batch order and diffusion noise are those
//! of the ObstaDiff run with the same seed; validation uses the centre crop. Each batch's
//! gradients are computed in two parts on two threads (same gradients as one pass).
//!
//! Files in `out_dir`: `last.safetensors`, `best.safetensors`, `resume.bin` (training and
//! EMA weights, optimiser state and counters, for `resume`), `train_log.csv`, `config.toml`
//! and `normalizer.json` (the binary draws `loss.png` from `train_log.csv`). Each file is
//! written atomically, `best` before `resume.bin` before `last`, so a kill at any moment
//! loses at most the current epoch.

use std::path::{Path, PathBuf};

use burn::tensor::{Bytes, Device};
use obstadiff_core::sampler::{SequenceSampler, SequenceSpec, split_episodes};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::batch_grads::batch_gradients;
use crate::checkpoint::{CheckpointMeta, save_checkpoint};
use crate::config::{POSE_DIM, PolicyConfig, TrainConfig};
use crate::data::TrainingSet;
use crate::device::TrainDevice;
use crate::ema::{Ema, EmaConfig};
use crate::epochs::{Counters, EpochMeter, RunProgress, epoch_order, scalar};
use crate::model::{Batch, DiffusionModel};
use crate::normalizer::{MinMax, Normalizer};
use crate::resnet::Crop;
use crate::resume::{load_record, read_resume, record_bytes, write_resume};
use crate::scheduler::NoiseSchedule;
use crate::{Error, Result};

const RESUME_MAGIC: &[u8; 16] = b"OBSTADIFF-RESUME";

/// One row of `train_log.csv`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochLog {
    pub epoch: usize,
    pub step: usize,
    pub train_loss: f64,
    pub val_loss: Option<f64>,
    pub lr: f64,
    pub samples_per_s: f64,
}

/// Outcome of [`train`].
#[derive(Clone, Debug)]
pub struct TrainReport {
    pub log: Vec<EpochLog>,
    pub best_loss: f64,
    pub stopped_early: bool,
    /// Epoch a resumed run continued after, if it resumed.
    pub resumed_after: Option<usize>,
    pub best_checkpoint: PathBuf,
    pub last_checkpoint: PathBuf,
}

/// Counters saved in `resume.bin`.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct ResumeState {
    policy: PolicyConfig,
    train: TrainConfig,
    normalizer: Normalizer,
    ema_updates: usize,
    #[serde(flatten)]
    counters: Counters,
    blob_sizes: [usize; 3],
}

/// diffusers' cosine schedule with linear warm-up.
pub fn cosine_lr(base: f64, step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return base * step as f64 / warmup.max(1) as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    base * (0.5 * (1.0 + (std::f64::consts::PI * progress).cos())).max(0.0)
}

/// Min–max statistics of the actions of every window of `sampler`, in the policy's
/// action frame, and of the poses over the frames of `episodes` (the sampler's).
pub fn fit_normalizer(
    data: &TrainingSet,
    episodes: &[usize],
    sampler: &SequenceSampler,
    policy: &PolicyConfig,
) -> Result<Normalizer> {
    let frames = || episodes.iter().flat_map(|&e| data.episode_frames(e));
    let mut actions = Vec::new();
    for s in 0..sampler.len() {
        let window = sampler.frames(s).unwrap_or_default();
        let Some(&reference) = window.get(policy.n_obs_steps - 1) else {
            continue;
        };
        let start = actions.len();
        actions.extend(window.iter().flat_map(|&f| *data.action(f)));
        policy.action_frame.express(
            &mut actions[start..],
            data.ee_pose(reference),
            data.joints(reference),
        )?;
    }
    let j = policy.observed_joints;
    if j > 0 && data.joint_dim() != j {
        return Err(Error::Data(format!(
            "policy.observed_joints = {j}, but the training data hold {} joint positions per \
             frame (a dataset collected before joints were recorded has none)",
            data.joint_dim()
        )));
    }
    Ok(Normalizer {
        action: MinMax::fit(actions.chunks_exact(POSE_DIM), POSE_DIM)?,
        ee_pose: MinMax::fit(frames().map(|i| &data.ee_pose(i)[..]), POSE_DIM)?,
        joints: (j > 0)
            .then(|| MinMax::fit(frames().map(|i| data.joints(i)), j))
            .transpose()?,
    })
}

/// Turns sampler windows into noised batches.
#[derive(Clone, Copy)]
pub(crate) struct Batcher<'a> {
    pub data: &'a TrainingSet,
    pub policy: &'a PolicyConfig,
    pub normalizer: &'a Normalizer,
    pub schedule: &'a NoiseSchedule,
    /// Largest random shift of a window's images per axis (`train.shift_px`); 0 = none.
    pub shift_px: usize,
}

impl Batcher<'_> {
    /// A batch of the windows `samples` of `sampler`, noised at random diffusion steps;
    /// an error where a pose cannot be expressed in the action frame (not finite).
    pub(crate) fn batch(
        &self,
        sampler: &SequenceSampler,
        samples: &[usize],
        rng: &mut ChaCha8Rng,
    ) -> Result<Batch> {
        let (h, t_o) = (self.policy.horizon, self.policy.n_obs_steps);
        let mut batch = Batch {
            size: samples.len(),
            tobs: Vec::with_capacity(
                samples.len() * t_o * self.data.channels() * self.data.height() * self.data.width(),
            ),
            poses: Vec::with_capacity(samples.len() * t_o * self.policy.state_dim()),
            actions: Vec::with_capacity(samples.len() * h * POSE_DIM),
            noisy_actions: Vec::with_capacity(samples.len() * h * POSE_DIM),
            noise: Vec::with_capacity(samples.len() * h * POSE_DIM),
            timesteps: Vec::with_capacity(samples.len()),
        };
        let max = self.shift_px as i64;
        for &s in samples {
            let frames = sampler.frames(s).unwrap_or_default();
            // One shift for all frames of a window, so the motion between them is kept.
            let shift = if max > 0 {
                let mut draw = || rng.random_range(-max..=max) as isize;
                (draw(), draw())
            } else {
                (0, 0)
            };
            for &f in &frames[..t_o] {
                self.data.append_image_shifted(f, shift, &mut batch.tobs);
                batch.poses.extend_from_slice(self.data.ee_pose(f));
                if self.policy.observed_joints > 0 {
                    batch.poses.extend_from_slice(self.data.joints(f));
                }
            }
            let mut actions: Vec<f32> = frames.iter().flat_map(|&f| *self.data.action(f)).collect();
            let f = frames[t_o - 1];
            self.policy.action_frame.express(
                &mut actions,
                self.data.ee_pose(f),
                self.data.joints(f),
            )?;
            self.normalizer.action.normalize(&mut actions);
            let noise: Vec<f32> = (0..actions.len())
                .map(|_| rng.sample(StandardNormal))
                .collect();
            let k = rng.random_range(0..self.schedule.num_train_timesteps());
            batch.actions.extend_from_slice(&actions);
            self.schedule.add_noise(&mut actions, &noise, k);
            batch.noisy_actions.extend(actions);
            batch.noise.extend(noise);
            batch.timesteps.push(k);
        }
        self.normalizer.normalize_state(&mut batch.poses)?;
        Ok(batch)
    }
}

/// Mean loss over every window of `sampler`, with noise from a fixed seed.
fn evaluate(
    model: &DiffusionModel,
    batcher: &Batcher,
    sampler: &SequenceSampler,
    train: &TrainConfig,
    device: &Device,
) -> Result<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(train.seed ^ 0x7661_6c5f_6c6f_7373);
    let batcher = Batcher {
        shift_px: 0,
        ..*batcher
    };
    let idx: Vec<usize> = (0..sampler.len()).collect();
    let (mut sum, mut n) = (0.0, 0usize);
    for chunk in idx.chunks(train.batch_size) {
        let batch = batcher.batch(sampler, chunk, &mut rng)?;
        let loss = model.loss(&batch, batcher.policy, device, Crop::Center)?;
        sum += scalar(loss)? * chunk.len() as f64;
        n += chunk.len();
    }
    Ok(sum / n.max(1) as f64)
}

/// The training configs must agree with a resumed run's, except the stopping settings and
/// the device.
fn resume_mismatch(stored: &TrainConfig, now: &TrainConfig) -> Option<String> {
    let strip = |c: &TrainConfig| TrainConfig {
        epochs: 0,
        patience: 0,
        progress: false,
        device: TrainDevice::Cpu,
        ..c.clone()
    };
    (strip(stored) != strip(now))
        .then(|| format!("train config differs: resume.bin has {stored:?}, config is {now:?}"))
}

/// Diffusion Policy's windows, with the end padding `train.pad_after` where it is set;
/// an error when the padding does not fit the policy's horizon.
pub fn training_windows(policy: &PolicyConfig, train: &TrainConfig) -> Result<SequenceSpec> {
    let mut spec =
        SequenceSpec::diffusion_policy(policy.horizon, policy.n_obs_steps, policy.n_action_steps);
    if let Some(pad) = train.pad_after {
        let most = policy.horizon.saturating_sub(policy.n_obs_steps);
        if pad > most {
            return Err(Error::Config(format!(
                "train.pad_after = {pad} is more than horizon − n_obs_steps = {most}: \
                 the observed frames would lie past the episode's end"
            )));
        }
        spec.pad_after = pad;
    }
    Ok(spec)
}

/// How often each training window enters an epoch's pool (`train.approach_radius_m`,
/// `train.approach_repeat`): `approach_repeat` times when the tool at the window's current
/// observation is within the radius of its episode's last pose, once otherwise.
fn approach_repeats(
    data: &TrainingSet,
    sampler: &SequenceSampler,
    policy: &PolicyConfig,
    train: &TrainConfig,
) -> Result<Vec<usize>> {
    (0..sampler.len())
        .map(|i| {
            let (frames, episode) = sampler
                .frames(i)
                .zip(sampler.episode(i))
                .ok_or_else(|| Error::Data(format!("training window {i} out of range")))?;
            let now = data.ee_pose(frames[policy.n_obs_steps - 1]);
            let last = data.ee_pose(episode.end - 1);
            let d2: f32 = (0..3).map(|k| (now[k] - last[k]).powi(2)).sum();
            let near = f64::from(d2.sqrt()) <= train.approach_radius_m;
            Ok(if near { train.approach_repeat } else { 1 })
        })
        .collect()
}

/// Trains the policy on `data` and writes checkpoints and the log to `out_dir`. With
/// `resume`, continues from `out_dir/resume.bin` when it exists. Runs on `train.device`.
pub fn train(
    data: &TrainingSet,
    policy: &PolicyConfig,
    train: &TrainConfig,
    out_dir: &Path,
    resume: bool,
) -> Result<TrainReport> {
    train_on(data, policy, train, out_dir, resume, train.device.open()?)
}

/// [`train`] on a burn device the caller built (without autodiff), e.g. a wgpu device with
/// its own options; `train.device` is then only recorded.
pub fn train_on(
    data: &TrainingSet,
    policy: &PolicyConfig,
    train: &TrainConfig,
    out_dir: &Path,
    resume: bool,
    plain: Device,
) -> Result<TrainReport> {
    policy.validate()?;
    train.validate()?;
    if data.channels() != policy.image_input.channels()
        || data.height() != policy.obs_height
        || data.width() != policy.obs_width
    {
        return Err(Error::Data(format!(
            "training images are {}×{}×{}, the policy takes {:?} images of {}×{}×{}",
            data.channels(),
            data.height(),
            data.width(),
            policy.image_input,
            policy.image_input.channels(),
            policy.obs_height,
            policy.obs_width
        )));
    }
    if 4 * train.shift_px > policy.obs_height.min(policy.obs_width) {
        return Err(Error::Config(format!(
            "train.shift_px = {} is more than a quarter of the {}×{} image",
            train.shift_px, policy.obs_height, policy.obs_width
        )));
    }
    let spec = training_windows(policy, train)?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let (train_eps, val_eps) = split_episodes(data.n_episodes(), train.val_ratio, train.split_seed);
    let train_sampler = SequenceSampler::new(data.episode_ends(), &train_eps, spec)?;
    let val_sampler = SequenceSampler::new(data.episode_ends(), &val_eps, spec)?;
    if train_sampler.is_empty() {
        return Err(Error::Data(
            "no training window (episodes too short?)".into(),
        ));
    }
    let repeats = approach_repeats(data, &train_sampler, policy, train)?;
    if train.progress && train.approach_repeat > 1 {
        let near = repeats.iter().filter(|&&r| r > 1).count();
        eprintln!(
            "final approach: {near} of {} training windows within {} m of the bottleneck, drawn {}×",
            repeats.len(),
            train.approach_radius_m,
            train.approach_repeat
        );
    }
    let schedule = NoiseSchedule::squaredcos_cap_v2(policy.num_train_timesteps)?;
    let ad = plain.clone().autodiff();

    let mut model = DiffusionModel::new_on(policy, &ad)?;
    let ema_config = EmaConfig {
        power: train.ema_power,
        inv_gamma: train.ema_inv_gamma,
        max_decay: train.ema_max_decay,
    };
    let mut ema = Ema::new(&model, ema_config);
    let mut optim = train.adamw().init();
    let mut normalizer = fit_normalizer(data, &train_eps, &train_sampler, policy)?;
    let mut run = RunProgress::new(out_dir);

    let resume_path = run.path("resume.bin");
    if resume && resume_path.exists() {
        let (state, blobs) =
            read_resume::<ResumeState>(&resume_path, RESUME_MAGIC, "a resume file", |s| {
                s.blob_sizes.to_vec()
            })?;
        if let Some(m) = crate::checkpoint::config_mismatch(&state.policy, policy) {
            return Err(Error::ConfigMismatch {
                path: resume_path.clone(),
                mismatch: m,
            });
        }
        if let Some(m) = resume_mismatch(&state.train, train) {
            return Err(Error::ConfigMismatch {
                path: resume_path.clone(),
                mismatch: m,
            });
        }
        model = load_record(&resume_path, model, &blobs[0])?;
        ema.model = load_record(&resume_path, ema.model, &blobs[1])?;
        ema.updates = state.ema_updates;
        optim = optim
            .from_bytes(Bytes::from_bytes_vec(blobs[2].clone()))
            .map_err(|e| Error::checkpoint(&resume_path, format!("optimiser state: {e:?}")))?;
        normalizer = state.normalizer;
        run.resume(state.counters);
    }
    run.write_settings(
        &ConfigFile {
            policy: policy.clone(),
            train: train.clone(),
        },
        &normalizer,
    )?;

    let steps_per_epoch = train_sampler.len().div_ceil(train.batch_size);
    let total_steps = steps_per_epoch * train.epochs;
    let meta = CheckpointMeta {
        config: policy.clone(),
        train: Some(train.clone()),
        normalizer: normalizer.clone(),
    };
    let batcher = Batcher {
        data,
        policy,
        normalizer: &normalizer,
        schedule: &schedule,
        shift_px: train.shift_px,
    };
    for epoch in run.first_epoch()..=train.epochs {
        if run.best.stops(train.patience) {
            break;
        }
        let (mut rng, order) = epoch_order(train.seed, epoch, &repeats);
        let mut crop_rng = ChaCha8Rng::seed_from_u64(
            train.seed.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ epoch as u64 ^ 0x6372_6f70,
        );
        let mut meter = EpochMeter::start("", epoch, train.epochs, steps_per_epoch, train.progress);
        let mut lr = train.learning_rate(run.step, total_steps);
        for chunk in order.chunks(train.batch_size) {
            let batch = batcher.batch(&train_sampler, chunk, &mut rng)?;
            let (grads, loss) = batch_gradients(&model, &batch, policy, &ad, Some(&mut crop_rng))?;
            lr = train.learning_rate(run.step, total_steps);
            model = optim.step(lr, model, grads);
            ema.update(&model);
            run.step += 1;
            meter.add(loss, chunk.len(), lr);
        }
        let (train_loss, samples_per_s) = meter.finish()?;
        let val_loss = if val_sampler.is_empty() {
            None
        } else {
            Some(evaluate(&ema.model, &batcher, &val_sampler, train, &plain)?)
        };
        let row = EpochLog {
            epoch,
            step: run.step,
            train_loss,
            val_loss,
            lr,
            samples_per_s,
        };
        run.record(row, "", train.epochs, train.progress, |path| {
            save_checkpoint(path, &ema.model, &meta)
        })?;
        let blobs = [
            record_bytes(model.clone())?,
            record_bytes(ema.model.clone())?,
            optim
                .into_bytes()
                .map_err(|e| Error::Data(format!("serialising optimiser state: {e:?}")))?
                .to_vec(),
        ];
        let state = ResumeState {
            policy: policy.clone(),
            train: train.clone(),
            normalizer: normalizer.clone(),
            ema_updates: ema.updates,
            counters: run.counters(),
            blob_sizes: blobs.each_ref().map(|b| b.len()),
        };
        write_resume(&resume_path, RESUME_MAGIC, &state, &blobs)?;
        run.close_epoch(|path| save_checkpoint(path, &ema.model, &meta))?;
    }
    Ok(run.report(train.patience))
}

/// `config.toml` of a run directory.
#[derive(Serialize)]
struct ConfigFile {
    policy: PolicyConfig,
    train: TrainConfig,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lr_warms_up_then_decays_to_zero() {
        assert_eq!(cosine_lr(1e-4, 0, 500, 10_000), 0.0);
        assert!((cosine_lr(1e-4, 250, 500, 10_000) - 5e-5).abs() < 1e-12);
        assert!((cosine_lr(1e-4, 500, 500, 10_000) - 1e-4).abs() < 1e-12);
        assert!(cosine_lr(1e-4, 10_000, 500, 10_000).abs() < 1e-12);
    }

    #[test]
    fn the_configured_schedule_is_followed() {
        let cosine: TrainConfig = toml::from_str("lr = 1e-3\nwarmup_steps = 100").unwrap();
        assert_eq!(
            cosine.learning_rate(50, 1000),
            cosine_lr(1e-3, 50, 100, 1000)
        );
        assert_eq!(
            cosine.learning_rate(700, 1000),
            cosine_lr(1e-3, 700, 100, 1000)
        );
        let constant: TrainConfig = toml::from_str(
            "lr = 1e-3\nwarmup_steps = 100\nlr_scheduler = \"constant_with_warmup\"",
        )
        .unwrap();
        assert!((constant.learning_rate(50, 1000) - 5e-4).abs() < 1e-12);
        for step in [100, 700, 1000] {
            assert_eq!(constant.learning_rate(step, 1000), 1e-3);
        }
        assert!(toml::from_str::<TrainConfig>("lr_scheduler = \"linear\"").is_err());
    }

    #[test]
    fn a_shifted_batch_moves_both_frames_of_a_window_alike_and_keeps_the_actions() {
        let policy = PolicyConfig::tiny();
        let (n, px) = (24, 8 * 8);
        let tobs: Vec<f32> = (0..n * 4 * px)
            .map(|i| (i * 37 % 255) as f32 / 255.0)
            .collect();
        let poses: Vec<[f32; POSE_DIM]> = (0..n)
            .map(|i| [0.01 * i as f32, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
            .collect();
        let data = TrainingSet::new(8, 8, tobs, poses.clone(), poses, vec![n as u64]).unwrap();
        let spec = SequenceSpec::diffusion_policy(policy.horizon, 2, policy.n_action_steps);
        let sampler = SequenceSampler::new(data.episode_ends(), &[0], spec).unwrap();
        let normalizer = fit_normalizer(&data, &[0], &sampler, &policy).unwrap();
        let schedule = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
        let plain = Batcher {
            data: &data,
            policy: &policy,
            normalizer: &normalizer,
            schedule: &schedule,
            shift_px: 0,
        };
        let shifted = Batcher {
            shift_px: 2,
            ..plain
        };
        let samples: Vec<usize> = (0..sampler.len()).collect();
        let seed = || ChaCha8Rng::seed_from_u64(5);
        let a = plain.batch(&sampler, &samples, &mut seed()).unwrap();
        let b = shifted.batch(&sampler, &samples, &mut seed()).unwrap();
        assert_eq!((&a.actions, &a.poses), (&b.actions, &b.poses));
        let frame = 4 * px;
        let mut moved = 0;
        for (w, &s) in samples.iter().enumerate() {
            let frames = sampler.frames(s).unwrap();
            let got = |t: usize| &b.tobs[(2 * w + t) * frame..][..frame];
            let shift = (-2..=2)
                .flat_map(|dy| (-2..=2).map(move |dx| (dy, dx)))
                .find(|&sh| {
                    let mut want = Vec::new();
                    data.append_image_shifted(frames[0], sh, &mut want);
                    want == got(0)
                })
                .expect("the first frame is its stored image shifted by at most 2 px");
            let mut second = Vec::new();
            data.append_image_shifted(frames[1], shift, &mut second);
            assert_eq!(second, got(1), "window {w}: the frames moved differently");
            moved += usize::from(shift != (0, 0));
        }
        assert!(
            moved > samples.len() / 2,
            "{moved} of {} moved",
            samples.len()
        );
    }

    #[test]
    fn windows_near_the_last_pose_are_repeated_only_when_asked() {
        let policy = PolicyConfig::tiny();
        // One episode of 24 steps along x, 1 cm apart: the last pose at x = 0.23.
        let n = 24;
        let poses: Vec<[f32; POSE_DIM]> = (0..n)
            .map(|i| [0.01 * i as f32, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0])
            .collect();
        let data = TrainingSet::new(
            8,
            8,
            vec![0.0; n * 4 * 64],
            poses.clone(),
            poses,
            vec![n as u64],
        )
        .unwrap();
        let spec = SequenceSpec::diffusion_policy(policy.horizon, 2, policy.n_action_steps);
        let sampler = SequenceSampler::new(data.episode_ends(), &[0], spec).unwrap();
        let off = TrainConfig::default();
        assert!(
            approach_repeats(&data, &sampler, &policy, &off)
                .unwrap()
                .iter()
                .all(|&r| r == 1)
        );
        let near = TrainConfig {
            approach_radius_m: 0.085,
            approach_repeat: 3,
            ..TrainConfig::default()
        };
        let repeats = approach_repeats(&data, &sampler, &policy, &near).unwrap();
        for (i, &r) in repeats.iter().enumerate() {
            let now = sampler.frames(i).unwrap()[1];
            // Steps 15.. are within 8.5 cm of step 23 (the latest current step of a window is
            // 16: the chunk runs 7 steps past it, padded by at most 7).
            assert_eq!(r, if now >= 15 { 3 } else { 1 }, "window {i}, step {now}");
        }
        assert!(repeats.contains(&3));
    }

    #[test]
    fn end_padding_reaches_the_last_frame_only_when_asked() {
        let policy = PolicyConfig::tiny();
        let (h, to) = (policy.horizon, policy.n_obs_steps);
        let ends = [40u64];
        let last_observed = |train: &TrainConfig| {
            let spec = training_windows(&policy, train).unwrap();
            let sampler = SequenceSampler::new(&ends, &[0], spec).unwrap();
            (0..sampler.len())
                .map(|i| sampler.frames(i).unwrap()[to - 1])
                .max()
                .unwrap()
        };
        let dp = last_observed(&TrainConfig::default());
        assert_eq!(dp, 40 - (h - policy.n_action_steps - to + 1) - 1);
        let all = TrainConfig {
            pad_after: Some(h - to),
            ..TrainConfig::default()
        };
        assert_eq!(last_observed(&all), 39);
        let too_far = TrainConfig {
            pad_after: Some(h - to + 1),
            ..TrainConfig::default()
        };
        let err = training_windows(&policy, &too_far).unwrap_err().to_string();
        assert!(err.contains("train.pad_after"), "{err}");
    }
}
