//! In-memory training data: per frame a TOB at the policy resolution, the end-effector pose
//! and the action, plus the cumulative `episode_ends` of Diffusion Policy's ReplayBuffer.

use obstadiff_core::sampler::check_episode_ends;
use obstadiff_core::tob::Tob;

use crate::config::POSE_DIM;
use crate::{Error, Result};

/// Frames of every episode, concatenated over time.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    height: usize,
    width: usize,
    /// `n_frames × 4 × height × width`, channel-major per frame, values in `[0, 1]`.
    tobs: Vec<f32>,
    ee_poses: Vec<[f32; POSE_DIM]>,
    actions: Vec<[f32; POSE_DIM]>,
    episode_ends: Vec<u64>,
}

impl TrainingSet {
    /// Checks that every array has one entry per frame and that `episode_ends` ends at the
    /// frame count.
    pub fn new(
        height: usize,
        width: usize,
        tobs: Vec<f32>,
        ee_poses: Vec<[f32; POSE_DIM]>,
        actions: Vec<[f32; POSE_DIM]>,
        episode_ends: Vec<u64>,
    ) -> Result<Self> {
        let n = ee_poses.len();
        let frame = Tob::CHANNELS * height * width;
        if height == 0 || width == 0 {
            return Err(Error::Data(format!("TOB size {height}×{width} is empty")));
        }
        if tobs.len() != n * frame {
            return Err(Error::Data(format!(
                "tobs hold {} values, expected {n} frames × 4 × {height} × {width} = {}",
                tobs.len(),
                n * frame
            )));
        }
        if actions.len() != n {
            return Err(Error::Data(format!(
                "{} actions for {n} frames",
                actions.len()
            )));
        }
        check_episode_ends(&episode_ends)?;
        if episode_ends.last().copied() != Some(n as u64) {
            return Err(Error::Data(format!(
                "episode_ends must end at the frame count {n}, got {:?}",
                episode_ends.last()
            )));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !finite(&tobs)
            || !ee_poses.iter().all(|p| finite(p))
            || !actions.iter().all(|a| finite(a))
        {
            return Err(Error::Data("non-finite value in the training data".into()));
        }
        Ok(Self {
            height,
            width,
            tobs,
            ee_poses,
            actions,
            episode_ends,
        })
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn n_frames(&self) -> usize {
        self.ee_poses.len()
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    pub fn episode_ends(&self) -> &[u64] {
        &self.episode_ends
    }

    /// TOB of frame `i`, `4 × H × W`.
    pub fn tob(&self, i: usize) -> &[f32] {
        let n = Tob::CHANNELS * self.height * self.width;
        &self.tobs[i * n..(i + 1) * n]
    }

    pub fn ee_pose(&self, i: usize) -> &[f32; POSE_DIM] {
        &self.ee_poses[i]
    }

    pub fn action(&self, i: usize) -> &[f32; POSE_DIM] {
        &self.actions[i]
    }

    /// Frame index range of `episode`.
    pub fn episode_frames(&self, episode: usize) -> std::ops::Range<usize> {
        let start = if episode == 0 {
            0
        } else {
            self.episode_ends[episode - 1] as usize
        };
        start..self.episode_ends[episode] as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_are_validated() {
        let ok = TrainingSet::new(
            2,
            3,
            vec![0.0; 2 * 24],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![1, 2],
        );
        assert_eq!(ok.unwrap().episode_frames(1), 1..2);
        let short = TrainingSet::new(
            2,
            3,
            vec![0.0; 24],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![2],
        );
        assert!(short.unwrap_err().to_string().contains("tobs"));
        let ends = TrainingSet::new(
            2,
            3,
            vec![0.0; 48],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![1],
        );
        assert!(ends.is_err());
    }
}
