//! ACT behind core's [`Policy`] trait: one observation step, `z = 0`, a chunk of
//! `chunk_size` absolute end-effector poses after de-normalisation (quaternions
//! re-normalised by [`Pose::from_vec7_f32`]). No temporal ensembling (see [`super`]).

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};
use obstadiff_core::pose::Pose;

use super::config::ActConfig;
use super::data::ActNormalizer;
use super::model::ActModel;
use crate::checkpoint::Trained;
use crate::config::POSE_DIM;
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
        let channels = c.image_input.channels();
        let frame = channels * c.obs_height * c.obs_width;
        if batch == 0 || images.len() != batch * frame || poses.len() != batch * POSE_DIM {
            return Err(Error::Data(format!(
                "expected {batch} images of {channels}×{}×{} and {batch} poses, got {} image values and {} pose values",
                c.obs_height,
                c.obs_width,
                images.len(),
                poses.len()
            )));
        }
        let mut poses = poses.to_vec();
        self.net.normalizer.ee_pose.normalize(&mut poses);
        let images = Tensor::<4>::from_data(
            TensorData::new(
                images.to_vec(),
                [batch, channels, c.obs_height, c.obs_width],
            ),
            &self.net.device,
        );
        let state =
            Tensor::<2>::from_data(TensorData::new(poses, [batch, POSE_DIM]), &self.net.device);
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
            poses.extend_from_slice(&frame.ee_pose.to_vec7_f32());
        }
        let actions = self.plan(&images, &poses, histories.len())?;
        actions
            .chunks(c.chunk_size * POSE_DIM)
            .map(|chunk| {
                let poses = chunk
                    .chunks(POSE_DIM)
                    .map(Pose::from_vec7_f32)
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                Ok(ActionChunk { poses })
            })
            .collect()
    }
}
