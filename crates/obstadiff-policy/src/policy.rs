//! Inference: the trained (EMA) network sampling a chunk of 16 end-effector poses by DDIM,
//! behind core's [`Policy`] trait.
//!
//! Per re-plan the encoder (burn) runs once on the `T_o` frames and the FiLM terms of the
//! global condition are computed once; the step-embedding FiLM terms are computed once per
//! scheduler. Each denoising step then runs only the U-Net's convolutions, in the plain-Rust
//! [`InferenceUnet`] built from the checkpoint's weights (burn's module stays the training
//! path). The initial noise comes from a ChaCha8 generator seeded with
//! `config.seed` (so the same seed and observations give the same chunk).

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};
use obstadiff_core::pose::Pose;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::checkpoint::Trained;
use crate::config::{InferenceWeights, POSE_DIM, PolicyConfig, SampleChoice};
use crate::model::DiffusionModel;
use crate::normalizer::Normalizer;
use crate::resnet::{Crop, ObsEncoder};
use crate::scheduler::{NoiseSchedule, Scheduler, SchedulerKind};
use crate::unet_infer::{GlobalFilm, InferenceUnet, StepFilm};
use crate::{Error, Result};

/// What stays fixed over the denoising steps of one re-plan.
#[derive(Clone, Debug)]
pub struct Conditioning {
    film: GlobalFilm,
}

/// The ObstaDiff alignment policy (and the DP baselines: the same network over the ResNet
/// encoder).
#[derive(Debug)]
pub struct DiffusionPolicy {
    /// The burn encoder, run once per re-plan; the burn U-Net is dropped once its weights
    /// are copied into `unet` (the paper preset's U-Net alone is about 1 GB).
    encoder: ObsEncoder,
    config: PolicyConfig,
    normalizer: Normalizer,
    device: Device,
    scheduler: Scheduler,
    unet: InferenceUnet,
    step_film: StepFilm,
    /// The network output of the current step (reused).
    output: Vec<f32>,
    rng: ChaCha8Rng,
    /// The last re-plan's base-frame chunks (`batch × horizon × 7`), for
    /// [`SampleChoice::Coherent`]; cleared at every episode's start.
    previous: Vec<f32>,
}

impl DiffusionPolicy {
    /// A policy from (EMA) weights; `model` must live on `device` without autodiff.
    pub fn new(
        model: DiffusionModel,
        config: PolicyConfig,
        normalizer: Normalizer,
        device: Device,
    ) -> Result<Self> {
        Self::from_trained(Trained::new(model, config, normalizer, device)?)
    }

    /// Loads a checkpoint on the flex CPU device; with `expected`, a config that differs from
    /// the checkpoint's is an error naming the differing keys, except the DDIM step count,
    /// the executed slice, the inference weights' storage and the samples per re-plan and
    /// their choice, which
    /// the weights do not depend on: the policy then takes `expected`'s.
    pub fn load(path: &Path, expected: Option<&PolicyConfig>) -> Result<Self> {
        let mut trained = Trained::load(path, expected)?;
        if let Some(e) = expected {
            let c = &mut trained.config;
            c.num_inference_steps = e.num_inference_steps;
            c.n_action_steps = e.n_action_steps;
            c.inference_weights = e.inference_weights;
            c.samples_per_plan = e.samples_per_plan;
            c.sample_choice = e.sample_choice;
        }
        Self::from_trained(trained)
    }

    /// The inference U-Net, the DDIM scheduler, its step-embedding FiLM cache and the noise
    /// generator.
    fn from_trained(net: Trained<PolicyConfig>) -> Result<Self> {
        let Trained {
            model: DiffusionModel { encoder, unet },
            config,
            normalizer,
            device,
        } = net;
        if normalizer.joint_dim() != config.observed_joints {
            return Err(Error::Data(format!(
                "the normaliser holds {} joint dimensions, the config observes {}",
                normalizer.joint_dim(),
                config.observed_joints
            )));
        }
        let schedule = NoiseSchedule::squaredcos_cap_v2(config.num_train_timesteps)?;
        let scheduler = Scheduler::new(
            schedule,
            SchedulerKind::Ddim,
            config.prediction_type,
            config.num_inference_steps,
        )?;
        let unet = InferenceUnet::new(&unet, config.inference_weights)?;
        let step_film = unet.step_film(&scheduler.timesteps);
        let rng = ChaCha8Rng::seed_from_u64(config.seed);
        Ok(Self {
            encoder,
            config,
            normalizer,
            device,
            scheduler,
            unet,
            step_film,
            output: Vec::new(),
            rng,
            previous: Vec::new(),
        })
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    /// The storage the U-Net's convolution weights actually use (`config().inference_weights`
    /// asks; `f16` falls back to `f32` on CPUs without AVX2/FMA/F16C).
    pub fn inference_weights(&self) -> InferenceWeights {
        self.unet.weights()
    }

    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// Changes the number of DDIM steps per re-plan (recomputes the step FiLM cache).
    pub fn set_inference_steps(&mut self, steps: usize) -> Result<()> {
        let scheduler = Scheduler::new(
            self.scheduler.schedule.clone(),
            SchedulerKind::Ddim,
            self.scheduler.prediction,
            steps,
        )?;
        self.step_film = self.unet.step_film(&scheduler.timesteps);
        self.scheduler = scheduler;
        self.config.num_inference_steps = steps;
        Ok(())
    }

    /// Restarts the noise generator.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Encodes `batch · T_o` frames: `tobs` (the `image_input` image, C×H×W each, `[0, 1]`)
    /// and raw states (`config.state_dim()` each: the pose's 7 values, then the observed
    /// joint positions). The ResNet encoder sees the centre crop, as DP at evaluation.
    pub fn condition(&self, tobs: &[f32], states: &[f32], batch: usize) -> Result<Conditioning> {
        self.condition_repeated(tobs, states, batch, 1)
    }

    /// [`Self::condition`] with each sample's condition repeated `repeats` times in a row
    /// (the encoder still runs once per frame).
    fn condition_repeated(
        &self,
        tobs: &[f32],
        states: &[f32],
        batch: usize,
        repeats: usize,
    ) -> Result<Conditioning> {
        let c = &self.config;
        let mut states = states.to_vec();
        self.normalizer.normalize_state(&mut states)?;
        let (tobs, poses) = frame_tensors(
            [c.image_input.channels(), c.obs_height, c.obs_width],
            tobs,
            states,
            [batch * c.n_obs_steps, c.state_dim()],
            &self.device,
        )?;
        let global: Vec<f32> = self
            .encoder
            .global_cond(tobs, poses, batch, Crop::Center)?
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Data(format!("reading the global condition: {e:?}")))?;
        let width = global.len() / batch;
        let global: Vec<f32> = global
            .chunks_exact(width)
            .flat_map(|row| std::iter::repeat_n(row, repeats).flatten().copied())
            .collect();
        Ok(Conditioning {
            film: self.unet.global_film(&global, batch * repeats)?,
        })
    }

    /// Initial noise for a batch, `batch × horizon × 7`.
    pub fn initial_noise(&mut self, batch: usize) -> Vec<f32> {
        (0..batch * self.config.horizon * POSE_DIM)
            .map(|_| self.rng.sample(StandardNormal))
            .collect()
    }

    /// One DDIM step (`index` into the scheduler's timesteps) on normalised actions `x`.
    pub fn denoise_step(&mut self, cond: &Conditioning, x: &mut [f32], index: usize) -> Result<()> {
        let want = cond.film.batch() * self.config.horizon * POSE_DIM;
        if x.len() != want {
            return Err(Error::Data(format!(
                "{} action values for a conditioning of {want}",
                x.len()
            )));
        }
        self.output.resize(want, 0.0);
        self.unet
            .forward(x, &self.step_film, index, &cond.film, &mut self.output)?;
        self.scheduler.step(&self.output, index, x, &mut self.rng);
        Ok(())
    }

    /// A full re-plan from raw states as [`Self::condition`] takes them: raw base-frame
    /// action values `batch × horizon × 7` (quaternions not
    /// yet normalised in the `base` action frame; normalised by the conversion otherwise;
    /// absolute joint positions in the joint-space frames).
    /// With `samples_per_plan` = k > 1 it samples k chunks per history and keeps one, chosen
    /// by `sample_choice` (the coherent choice against the previous call's chunks, until
    /// [`Policy::reset`]).
    pub fn plan(&mut self, tobs: &[f32], states: &[f32], batch: usize) -> Result<Vec<f32>> {
        let c = &self.config;
        let (samples, len) = (c.samples_per_plan, c.horizon * POSE_DIM);
        let cond = self.condition_repeated(tobs, states, batch, samples)?;
        let mut x = self.initial_noise(batch * samples);
        for index in 0..self.scheduler.timesteps.len() {
            self.denoise_step(&cond, &mut x, index)?;
        }
        let c = &self.config;
        let coherent = c.sample_choice == SampleChoice::Coherent
            && samples > 1
            && self.previous.len() == batch * len;
        let mut x = if coherent {
            x
        } else {
            medoids(&x, samples, len)
        };
        let rows = if coherent { batch * samples } else { batch };
        self.normalizer.action.unnormalize(&mut x);
        let frame = c.n_obs_steps * c.state_dim();
        let states: Vec<f32> = states
            .chunks_exact(frame)
            .flat_map(|p| std::iter::repeat_n(p, rows / batch).flatten().copied())
            .collect();
        c.action_frame
            .to_base(&mut x, &states, rows, c.n_obs_steps)?;
        if coherent {
            x = most_coherent(&x, &self.previous, samples, c.horizon, c.n_action_steps);
        }
        self.previous.clone_from(&x);
        Ok(x)
    }

    /// The histories' images and raw states, as [`Self::plan`] takes them.
    fn gather(&self, histories: &[&ObsHistory]) -> Result<(Vec<f32>, Vec<f32>)> {
        let c = &self.config;
        let mut tobs = Vec::new();
        let mut states = Vec::new();
        for (i, h) in histories.iter().enumerate() {
            if !h.is_ready() || h.n_obs_steps() != c.n_obs_steps {
                return Err(Error::Data(format!(
                    "history {i} holds {} of the {} frames the policy needs",
                    h.frames().len(),
                    c.n_obs_steps
                )));
            }
            for f in h.frames() {
                c.image_input
                    .append_pixels(f, c.obs_height, c.obs_width, &mut tobs)
                    .map_err(|e| match e {
                        Error::Data(m) => Error::Data(format!("history {i}: {m}")),
                        e => e,
                    })?;
                // In the sign of the training set (`qw ≥ 0`): the other sign of the same rotation
                // would be an input the network never saw.
                states.extend_from_slice(&f.ee_pose.canonical().to_vec7_f32());
                if c.observed_joints > 0 {
                    if f.joints.len() != c.observed_joints {
                        return Err(Error::Data(format!(
                            "history {i}: the policy observes {} joint positions, the frame \
                             holds {}",
                            c.observed_joints,
                            f.joints.len()
                        )));
                    }
                    states.extend(f.joints.iter().map(|&q| q as f32));
                }
            }
        }
        Ok((tobs, states))
    }
}

impl Policy for DiffusionPolicy {
    type Error = Error;

    fn n_obs_steps(&self) -> usize {
        self.config.n_obs_steps
    }

    fn horizon(&self) -> usize {
        self.config.horizon
    }

    fn predict_batch(&mut self, histories: &[&ObsHistory]) -> Result<Vec<ActionChunk>> {
        if histories.is_empty() {
            return Ok(Vec::new());
        }
        let (tobs, states) = self.gather(histories)?;
        let actions = self.plan(&tobs, &states, histories.len())?;
        if self.config.action_frame.is_joint_space() {
            return Ok(joint_chunks(&actions, self.config.horizon));
        }
        action_chunks(&actions, self.config.horizon)
    }

    fn reset(&mut self) {
        self.previous.clear();
    }
}

/// Of each run of `samples` consecutive base-frame chunks (`horizon` poses each), the one
/// whose positions over the steps it shares with its history's `previous` chunk are nearest
/// that chunk's: the new chunk starts `shift` steps after the previous one (the actions
/// executed in between), so its step `j` is the previous chunk's `j + shift`. Summed
/// Euclidean distance in metres; the first such on ties; with no shared step, the first
/// sample.
pub fn most_coherent(
    chunks: &[f32],
    previous: &[f32],
    samples: usize,
    horizon: usize,
    shift: usize,
) -> Vec<f32> {
    let len = horizon * POSE_DIM;
    fn position(c: &[f32], j: usize) -> &[f32] {
        &c[j * POSE_DIM..][..3]
    }
    // Only the runs that have a previous chunk.
    let runs = &chunks[..chunks
        .len()
        .min(previous.len() / len.max(1) * samples * len)];
    cheapest_per_run(runs, samples, len, |r, _, m| {
        let prev = &previous[r * len..][..len];
        (0..horizon.saturating_sub(shift))
            .map(|j| euclidean(position(m, j), position(prev, j + shift)))
            .sum()
    })
}

/// Of each run of `samples` consecutive chunks (`len` values each), the medoid: the chunk
/// with the smallest summed Euclidean distance to the others of its run (the first such on
/// ties). Unlike their mean it is one of the samples, so it never averages two ways round
/// an obstacle into a path between them.
pub fn medoids(chunks: &[f32], samples: usize, len: usize) -> Vec<f32> {
    if samples <= 1 {
        return chunks.to_vec();
    }
    cheapest_per_run(chunks, samples, len, |_, run, m| {
        run.chunks_exact(len).map(|b| euclidean(m, b)).sum()
    })
}

/// Of each run of `samples` consecutive chunks (`len` values each), the member with the
/// lowest `cost(run index, run, member)`, the first such on ties; the runs one after the
/// other.
fn cheapest_per_run(
    chunks: &[f32],
    samples: usize,
    len: usize,
    cost: impl Fn(usize, &[f32], &[f32]) -> f64,
) -> Vec<f32> {
    chunks
        .chunks_exact(samples * len)
        .enumerate()
        .flat_map(|(r, run)| {
            run.chunks_exact(len)
                .map(|m| (cost(r, run, m), m))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map_or(&[][..], |(_, m)| m)
                .to_vec()
        })
        .collect()
}

/// Euclidean distance between two equally long slices.
fn euclidean(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&p, &q)| f64::from(p - q).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// `rows` frames as tensors on `device`: `images` of `[channels, height, width]` each and
/// normalised `poses` (7 each); an error when the sizes do not match (both policies).
pub(crate) fn frame_tensors(
    [channels, height, width]: [usize; 3],
    images: &[f32],
    states: Vec<f32>,
    [rows, state_dim]: [usize; 2],
    device: &Device,
) -> Result<(Tensor<4>, Tensor<2>)> {
    let frame = channels * height * width;
    if rows == 0 || images.len() != rows * frame || states.len() != rows * state_dim {
        return Err(Error::Data(format!(
            "expected {rows} frames of {channels}×{height}×{width} and {rows} states of {state_dim}, got {} image values and {} state values",
            images.len(),
            states.len()
        )));
    }
    let images = Tensor::<4>::from_data(
        TensorData::new(images.to_vec(), [rows, channels, height, width]),
        device,
    );
    let states = Tensor::<2>::from_data(TensorData::new(states, [rows, state_dim]), device);
    Ok((images, states))
}

/// Raw actions, `horizon × 7` per chunk, as pose chunks (quaternions re-normalised by
/// [`Pose::from_vec7_f32`]; both policies).
pub(crate) fn action_chunks(actions: &[f32], horizon: usize) -> Result<Vec<ActionChunk>> {
    actions
        .chunks(horizon * POSE_DIM)
        .map(|chunk| {
            let poses = chunk
                .chunks(POSE_DIM)
                .map(Pose::from_vec7_f32)
                .collect::<std::result::Result<Vec<_>, _>>()?;
            Ok(ActionChunk::of_poses(poses))
        })
        .collect()
}

/// Raw joint-space actions, `horizon × 7` per chunk, as joint chunks.
fn joint_chunks(actions: &[f32], horizon: usize) -> Vec<ActionChunk> {
    actions
        .chunks(horizon * POSE_DIM)
        .map(|chunk| {
            ActionChunk::of_joints(
                chunk
                    .chunks(POSE_DIM)
                    .map(|q| q.iter().map(|&v| f64::from(v)).collect())
                    .collect(),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::{POSE_DIM, medoids, most_coherent};

    #[test]
    fn the_medoid_is_the_sample_nearest_the_others() {
        // Two runs of three one-value chunks, then a run of three two-value chunks.
        assert_eq!(
            medoids(&[0.0, 1.0, 10.0, 5.0, -4.0, 4.5], 3, 1),
            vec![1.0, 4.5]
        );
        assert_eq!(
            medoids(&[0.0, 0.0, 3.0, 4.0, 1.0, 1.0], 3, 2),
            vec![1.0, 1.0]
        );
        // One sample per run is the identity.
        assert_eq!(medoids(&[2.0, 3.0], 1, 1), vec![2.0, 3.0]);
    }

    #[test]
    fn the_coherent_sample_continues_the_previous_chunk() {
        // Chunks of 4 poses moving along x; the new chunk starts 2 steps later, so its
        // steps 0, 1 are the previous chunk's 2, 3 (x = 0.2, 0.3).
        let chunk = |xs: [f32; 4]| -> Vec<f32> {
            xs.iter()
                .flat_map(|&x| [x, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
                .collect()
        };
        let previous = chunk([0.0, 0.1, 0.2, 0.3]);
        let away = chunk([0.5, 0.6, 0.7, 0.8]);
        let on = chunk([0.21, 0.29, 0.9, 0.9]);
        let stay = chunk([0.0, 0.1, 0.2, 0.3]);
        let run: Vec<f32> = [away.clone(), on.clone(), stay].concat();
        assert_eq!(most_coherent(&run, &previous, 3, 4, 2), on);
        // Two histories: each run is compared with its own previous chunk.
        let both: Vec<f32> = [run.clone(), run].concat();
        let previous2: Vec<f32> = [previous, chunk([0.4, 0.5, 0.6, 0.7])].concat();
        let chosen = most_coherent(&both, &previous2, 3, 4, 2);
        assert_eq!(chosen.len(), 2 * 4 * POSE_DIM);
        assert_eq!(&chosen[..4 * POSE_DIM], &on[..]);
        assert_eq!(&chosen[4 * POSE_DIM..], &away[..]);
    }
}
