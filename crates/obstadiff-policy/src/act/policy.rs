//! ACT behind core's [`Policy`] trait: one observation step, `z = 0`, a chunk of
//! `chunk_size` absolute end-effector poses after de-normalisation (quaternions
//! re-normalised by [`Pose::from_vec7_f32`](obstadiff_core::pose::Pose::from_vec7_f32)). No temporal ensembling (see [`super`]).

use std::path::Path;

use burn::tensor::Device;
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};

use super::config::ActConfig;
use super::data::ActNormalizer;
use super::model::ActModel;
use crate::POSE_DIM;
use crate::checkpoint::Trained;
use crate::policy::{action_chunks, frame_tensors};
use crate::{Error, Result};

/// The ACT baseline policy.
#[derive(Debug)]
pub struct ActPolicy {
    net: Trained<ActConfig>,
}

impl ActPolicy {
    /// A policy from trained weights; `model` must live on `device` without autodiff.
    pub fn new(
        model: ActModel,
        config: ActConfig,
        normalizer: ActNormalizer,
        device: Device,
    ) -> Result<Self> {
        let net = Trained::new(model, config, normalizer, device)?;
        Ok(Self { net })
    }

    /// Loads a checkpoint on the flex CPU device; with `expected`, a differing config is an
    /// error naming the differing keys.
    pub fn load(path: &Path, expected: Option<&ActConfig>) -> Result<Self> {
        let net = Trained::load(path, expected)?;
        Ok(Self { net })
    }

    pub fn config(&self) -> &ActConfig {
        &self.net.config
    }

    /// Raw actions `batch × chunk × 7` (quaternions not yet normalised) from `batch` images
    /// (`C × H × W`, `[0, 1]`) and raw current poses.
    pub fn plan(&self, images: &[f32], poses: &[f32], batch: usize) -> Result<Vec<f32>> {
        let c = &self.net.config;
        let mut poses = poses.to_vec();
        self.net.normalizer.ee_pose.normalize(&mut poses);
        let (images, state) = frame_tensors(
            [c.image_input.channels(), c.obs_height, c.obs_width],
            images,
            poses,
            [batch, POSE_DIM],
            &self.net.device,
        )?;
        let mut actions: Vec<f32> = self
            .net
            .model
            .forward(images, state, None, None)
            .actions
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Data(format!("reading the ACT output: {e:?}")))?;
        self.net.normalizer.action.unnormalize(&mut actions);
        Ok(actions)
    }
}

impl Policy for ActPolicy {
    type Error = Error;

    /// ACT sees the current frame only.
    fn n_obs_steps(&self) -> usize {
        1
    }

    fn horizon(&self) -> usize {
        self.net.config.chunk_size
    }

    fn predict_batch(&mut self, histories: &[&ObsHistory]) -> Result<Vec<ActionChunk>> {
        if histories.is_empty() {
            return Ok(Vec::new());
        }
        let c = &self.net.config;
        let (mut images, mut poses) = (Vec::new(), Vec::new());
        for (i, h) in histories.iter().enumerate() {
            let frame = h
                .latest()
                .ok_or_else(|| Error::Data(format!("history {i} is empty")))?;
            c.image_input
                .append_pixels(frame, c.obs_height, c.obs_width, &mut images)
                .map_err(|e| Error::Data(format!("history {i}: {e}")))?;
            // In the sign of the training set (`qw ≥ 0`): the other sign of the same rotation
            // would be an input the network never saw.
            poses.extend_from_slice(&frame.ee_pose.canonical().to_vec7_f32());
        }
        let actions = self.plan(&images, &poses, histories.len())?;
        action_chunks(&actions, c.chunk_size)
    }
}
