//! What a policy sees and returns, and the trait every learned controller implements.
//!
//! The history holds the last `T_o` frames; at the start of an episode it is filled with
//! copies of the first frame, as Diffusion Policy's environment runner does.

use std::collections::VecDeque;

use crate::env::Command;
use crate::frame::{DepthImage, RgbImage};
use crate::pose::Pose;
use crate::tob::Tob;
use crate::{Error, Result};

/// One time step of policy input. RGB and depth are kept for the image baselines.
#[derive(Clone, Debug)]
pub struct PolicyFrame {
    pub rgb: RgbImage,
    pub depth: DepthImage,
    /// TOB observation at the policy resolution.
    pub tob: Tob,
    /// Measured end-effector pose.
    pub ee_pose: Pose,
    /// Measured joint positions (radians; empty where not measured). Only a policy trained
    /// with `observed_joints > 0` reads them.
    pub joints: Vec<f64>,
}

impl PolicyFrame {
    /// A frame of 1×1 images (one background pixel) at `ee_pose`, for controllers and
    /// tests that read only the pose.
    pub fn pose_only(ee_pose: Pose) -> Self {
        Self {
            rgb: RgbImage::new(1, 1),
            depth: DepthImage::new(1, 1),
            tob: Tob {
                height: 1,
                width: 1,
                data: vec![1.0, 0.0, 0.0, 0.0],
            },
            ee_pose,
            joints: Vec::new(),
        }
    }
}

/// The last `T_o` frames, oldest first.
#[derive(Clone, Debug)]
pub struct ObsHistory {
    frames: VecDeque<PolicyFrame>,
    n_obs_steps: usize,
}

impl ObsHistory {
    /// An empty history of `n_obs_steps ≥ 1` frames.
    pub fn new(n_obs_steps: usize) -> Result<Self> {
        if n_obs_steps == 0 {
            return Err(Error::InvalidValue("n_obs_steps must be at least 1".into()));
        }
        Ok(Self {
            frames: VecDeque::with_capacity(n_obs_steps),
            n_obs_steps,
        })
    }

    /// Adds the newest frame; the first frame of an episode fills the whole history.
    pub fn push(&mut self, frame: PolicyFrame) {
        if self.frames.is_empty() {
            for _ in 1..self.n_obs_steps {
                self.frames.push_back(frame.clone());
            }
        } else if self.frames.len() == self.n_obs_steps {
            self.frames.pop_front();
        }
        self.frames.push_back(frame);
    }

    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// Oldest first; empty before the first push, else exactly `n_obs_steps` long.
    pub fn frames(&self) -> impl ExactSizeIterator<Item = &PolicyFrame> {
        self.frames.iter()
    }

    pub fn latest(&self) -> Option<&PolicyFrame> {
        self.frames.back()
    }

    pub fn n_obs_steps(&self) -> usize {
        self.n_obs_steps
    }

    pub fn is_ready(&self) -> bool {
        self.frames.len() == self.n_obs_steps
    }
}

/// A predicted sequence of future actions (16 in the paper), starting at the current step;
/// the runtime executes a slice of it. The paper's actions are end-effector poses; a
/// policy acting in joint space fills `joints` instead, and exactly one of the two is
/// non-empty.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ActionChunk {
    pub poses: Vec<Pose>,
    /// Joint positions, one row per step, radians.
    pub joints: Vec<Vec<f64>>,
}

impl ActionChunk {
    /// A chunk of tool poses.
    pub fn of_poses(poses: Vec<Pose>) -> Self {
        Self {
            poses,
            joints: Vec::new(),
        }
    }

    /// A chunk of joint positions.
    pub fn of_joints(joints: Vec<Vec<f64>>) -> Self {
        Self {
            poses: Vec::new(),
            joints,
        }
    }

    /// Steps in the chunk.
    pub fn len(&self) -> usize {
        self.poses.len().max(self.joints.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The commands of the steps `range` (which must lie within the chunk).
    pub fn commands(&self, range: std::ops::Range<usize>) -> Vec<Command> {
        if self.joints.is_empty() {
            self.poses[range]
                .iter()
                .copied()
                .map(Command::Pose)
                .collect()
        } else {
            self.joints[range]
                .iter()
                .cloned()
                .map(Command::Joints)
                .collect()
        }
    }
}

/// A learned alignment controller (ObstaDiff, DP, ACT, …).
pub trait Policy {
    type Error: std::error::Error + Send + Sync + 'static;

    /// Frames of history the policy needs (`T_o`).
    fn n_obs_steps(&self) -> usize;

    /// Length of a predicted chunk (prediction horizon).
    fn horizon(&self) -> usize;

    /// Predicts one chunk from a full history.
    fn predict(&mut self, history: &ObsHistory) -> std::result::Result<ActionChunk, Self::Error> {
        let mut out = self.predict_batch(&[history])?;
        Ok(out.remove(0))
    }

    /// Predicts one chunk per history, batched where the policy can.
    fn predict_batch(
        &mut self,
        histories: &[&ObsHistory],
    ) -> std::result::Result<Vec<ActionChunk>, Self::Error>;

    /// Called at the start of every episode.
    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(x: f64) -> PolicyFrame {
        PolicyFrame::pose_only(Pose::from_position(x, 0.0, 0.0))
    }

    #[test]
    fn first_frame_fills_history_then_slides() {
        let mut h = ObsHistory::new(2).unwrap();
        assert!(!h.is_ready());
        h.push(frame(1.0));
        let xs: Vec<f64> = h.frames().map(|f| f.ee_pose.position.x).collect();
        assert_eq!(xs, vec![1.0, 1.0]);
        h.push(frame(2.0));
        h.push(frame(3.0));
        let xs: Vec<f64> = h.frames().map(|f| f.ee_pose.position.x).collect();
        assert_eq!(xs, vec![2.0, 3.0]);
        assert_eq!(h.latest().unwrap().ee_pose.position.x, 3.0);
        assert!(ObsHistory::new(0).is_err());
    }
}
