//! What ACT trains on: a [`Demonstrations`] source (the crate's [`TrainingSet`] or any
//! other), mean/std normalisation of state and actions, and batches of sampler windows.

use std::ops::Range;

use obstadiff_core::sampler::SequenceSampler;
use serde::{Deserialize, Serialize};

use crate::config::POSE_DIM;
use crate::data::TrainingSet;
use crate::{Error, Result};

/// Frames of concatenated episodes with an image, the end-effector pose and the action.
pub trait Demonstrations {
    fn n_episodes(&self) -> usize;
    /// Cumulative episode ends (Diffusion Policy's ReplayBuffer layout).
    fn episode_ends(&self) -> &[u64];
    fn episode_frames(&self, episode: usize) -> Range<usize>;
    /// `[channels, height, width]` of every image.
    fn image_shape(&self) -> [usize; 3];
    /// Appends frame `i`'s image, channel-major, values in `[0, 1]`.
    fn append_image(&self, i: usize, out: &mut Vec<f32>);
    fn ee_pose(&self, i: usize) -> [f32; POSE_DIM];
    fn action(&self, i: usize) -> [f32; POSE_DIM];
}

/// The crate's training set: TOBs for ACT(TOB), RGB for ACT(RGB), by its channel count.
impl Demonstrations for TrainingSet {
    fn n_episodes(&self) -> usize {
        TrainingSet::n_episodes(self)
    }
    fn episode_ends(&self) -> &[u64] {
        TrainingSet::episode_ends(self)
    }
    fn episode_frames(&self, episode: usize) -> Range<usize> {
        TrainingSet::episode_frames(self, episode)
    }
    fn image_shape(&self) -> [usize; 3] {
        [self.channels(), self.height(), self.width()]
    }
    fn append_image(&self, i: usize, out: &mut Vec<f32>) {
        TrainingSet::append_image(self, i, out);
    }
    fn ee_pose(&self, i: usize) -> [f32; POSE_DIM] {
        *TrainingSet::ee_pose(self, i)
    }
    fn action(&self, i: usize) -> [f32; POSE_DIM] {
        *TrainingSet::action(self, i)
    }
}

/// Lower bound of a standard deviation (original ACT clips at 1e-2).
pub const MIN_STD: f32 = 1e-2;

/// `y = (x − mean) / std` per dimension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

impl MeanStd {
    pub fn fit<I: IntoIterator<Item = [f32; POSE_DIM]>>(rows: I) -> Result<Self> {
        let (mut sum, mut sq, mut n) = ([0f64; POSE_DIM], [0f64; POSE_DIM], 0usize);
        for r in rows {
            for (i, &v) in r.iter().enumerate() {
                if !v.is_finite() {
                    return Err(Error::Data(format!(
                        "non-finite value {v} in dimension {i}"
                    )));
                }
                sum[i] += f64::from(v);
                sq[i] += f64::from(v) * f64::from(v);
            }
            n += 1;
        }
        if n == 0 {
            return Err(Error::Data("no rows to fit the normaliser on".into()));
        }
        let mean: Vec<f32> = sum.iter().map(|s| (s / n as f64) as f32).collect();
        let std = sq
            .iter()
            .zip(&sum)
            .map(|(q, s)| {
                let m = s / n as f64;
                ((q / n as f64 - m * m).max(0.0).sqrt() as f32).max(MIN_STD)
            })
            .collect();
        Ok(Self { mean, std })
    }

    /// In place, over consecutive rows of 7.
    pub fn normalize(&self, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = (*v - self.mean[i % POSE_DIM]) / self.std[i % POSE_DIM];
        }
    }

    pub fn unnormalize(&self, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            *v = *v * self.std[i % POSE_DIM] + self.mean[i % POSE_DIM];
        }
    }

    fn validate(&self, name: &str) -> Result<()> {
        if self.mean.len() != POSE_DIM
            || self.std.len() != POSE_DIM
            || self.std.iter().any(|s| !(s.is_finite() && *s >= MIN_STD))
            || self.mean.iter().any(|m| !m.is_finite())
        {
            return Err(Error::Data(format!(
                "{name} normaliser needs {POSE_DIM} finite means and stds ≥ {MIN_STD}"
            )));
        }
        Ok(())
    }
}

/// ACT's normalisers, stored with the checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActNormalizer {
    pub action: MeanStd,
    pub ee_pose: MeanStd,
}

impl ActNormalizer {
    /// Statistics over the frames of `episodes`.
    pub fn fit<D: Demonstrations + ?Sized>(data: &D, episodes: &[usize]) -> Result<Self> {
        let frames = || episodes.iter().flat_map(|&e| data.episode_frames(e));
        Ok(Self {
            action: MeanStd::fit(frames().map(|i| data.action(i)))?,
            ee_pose: MeanStd::fit(frames().map(|i| data.ee_pose(i)))?,
        })
    }

    pub fn validate(&self) -> Result<()> {
        self.action.validate("action")?;
        self.ee_pose.validate("ee_pose")
    }
}

/// A batch in network units: images `size × C × H × W` in `[0, 1]`, the current normalised
/// pose `size × 7`, the normalised chunk `size × chunk × 7`.
#[derive(Clone, Debug)]
pub struct ActBatch {
    pub size: usize,
    pub images: Vec<f32>,
    pub states: Vec<f32>,
    pub actions: Vec<f32>,
}

/// The windows `samples` of `sampler` (each `chunk` frames from the current one).
pub fn make_batch<D: Demonstrations + ?Sized>(
    data: &D,
    normalizer: &ActNormalizer,
    sampler: &SequenceSampler,
    samples: &[usize],
) -> ActBatch {
    let [c, h, w] = data.image_shape();
    let chunk = sampler.spec().horizon;
    let mut batch = ActBatch {
        size: samples.len(),
        images: Vec::with_capacity(samples.len() * c * h * w),
        states: Vec::with_capacity(samples.len() * POSE_DIM),
        actions: Vec::with_capacity(samples.len() * chunk * POSE_DIM),
    };
    for &s in samples {
        let frames = sampler.frames(s).unwrap_or_default();
        let Some(&now) = frames.first() else { continue };
        data.append_image(now, &mut batch.images);
        batch.states.extend(data.ee_pose(now));
        batch
            .actions
            .extend(frames.iter().flat_map(|&f| data.action(f)));
    }
    batch.size = batch.states.len() / POSE_DIM;
    normalizer.ee_pose.normalize(&mut batch.states);
    normalizer.action.normalize(&mut batch.actions);
    batch
}
