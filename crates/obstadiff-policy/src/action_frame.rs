//! The frame the diffusion policy's action chunks are expressed in.
//!
//! The paper represents actions as 7-D Cartesian poses and leaves their frame open;
//! Diffusion Policy predicts absolute poses in the robot's base frame (`base`, the
//! default). With the wrist camera every observation is itself relative to the end
//! effector, so `end-effector` expresses each chunk in the frame of the end-effector pose
//! of the latest observation `e_{T_o−1}` (UMI's "relative trajectory"): the network then
//! learns "which way from here", and the base-frame pose of the target no longer has to be
//! composed from the observed pose inside it. Training converts each window's actions
//! ([`ActionFrame::express`]); the policy converts the sampled chunk back
//! ([`ActionFrame::to_base`]); normalisation statistics are those of the converted actions.
//!
//! Our addition, not the paper's: a policy may act in joint space, as LeRobot's arm
//! policies do — `joints` (absolute joint positions of a 7-joint arm, so the action stays 7
//! values wide) or `joint-offsets` (joint positions minus those of the latest observation,
//! the joint-space counterpart of `end-effector`; it needs `observed_joints = 7`). The
//! seven-joint arm reaches one tool pose with many elbow positions, and a tool command
//! leaves the elbow to the robot's IK; a joint command chooses it. The training labels are
//! joint positions then (the binary computes them from the demonstrations), and the
//! sampled chunk is returned as [`ActionChunk::joints`](obstadiff_core::policy::ActionChunk).

use obstadiff_core::pose::Pose;
use serde::{Deserialize, Serialize};

use crate::config::POSE_DIM;
use crate::{Error, Result};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionFrame {
    /// Absolute poses in the robot's base frame (Diffusion Policy).
    #[default]
    Base,
    /// Poses relative to the end-effector pose of the latest observation.
    EndEffector,
    /// Absolute joint positions, radians.
    Joints,
    /// Joint positions relative to those of the latest observation, radians.
    JointOffsets,
}

fn pose(v: &[f32], what: &str) -> Result<Pose> {
    Pose::from_vec7_f32(v).map_err(|e| Error::Data(format!("{what}: {e}")))
}

impl ActionFrame {
    /// Whether the actions are joint positions rather than tool poses.
    pub fn is_joint_space(self) -> bool {
        matches!(self, ActionFrame::Joints | ActionFrame::JointOffsets)
    }

    /// Rewrites base-frame `actions` (`n × 7`) in this frame, given the latest observed
    /// end-effector pose `pose_ref` and joint positions `joints` (base frame). Quaternions
    /// come out with `qw ≥ 0`.
    pub fn express(self, actions: &mut [f32], pose_ref: &[f32], joints: &[f32]) -> Result<()> {
        match self {
            ActionFrame::Base | ActionFrame::Joints => Ok(()),
            ActionFrame::EndEffector => {
                let r = pose(pose_ref, "reference pose")?;
                for a in actions.chunks_exact_mut(POSE_DIM) {
                    let rel = pose(a, "action")?.relative_to(&r).canonical();
                    a.copy_from_slice(&rel.to_vec7_f32());
                }
                Ok(())
            }
            ActionFrame::JointOffsets => {
                shift_joints(actions, reference_joints(joints)?, -1.0);
                Ok(())
            }
        }
    }

    /// Rewrites `batch` chunks of sampled actions in this frame (`batch × horizon × 7`)
    /// as base-frame poses or absolute joint positions; `states` holds the
    /// `n_obs_steps` observed states (pose, then any joint positions) of each sample,
    /// oldest first, and the last of them is the reference. Sampled quaternions are
    /// normalised on the way.
    pub fn to_base(
        self,
        actions: &mut [f32],
        states: &[f32],
        batch: usize,
        n_obs_steps: usize,
    ) -> Result<()> {
        if matches!(self, ActionFrame::Base | ActionFrame::Joints) {
            return Ok(());
        }
        let frames = batch * n_obs_steps;
        if frames == 0 || states.is_empty() || !states.len().is_multiple_of(frames) {
            return Err(Error::Data(format!(
                "{} state values for {batch} samples of {n_obs_steps} observations",
                states.len()
            )));
        }
        let state_dim = states.len() / frames;
        if state_dim < POSE_DIM {
            return Err(Error::Data(format!(
                "states of {state_dim} values hold no {POSE_DIM}-value pose"
            )));
        }
        let per_sample = actions.len() / batch;
        for (chunk, obs) in actions
            .chunks_exact_mut(per_sample)
            .zip(states.chunks_exact(n_obs_steps * state_dim))
        {
            let latest = &obs[(n_obs_steps - 1) * state_dim..];
            if self == ActionFrame::JointOffsets {
                shift_joints(chunk, reference_joints(&latest[POSE_DIM..])?, 1.0);
                continue;
            }
            let r = pose(&latest[..POSE_DIM], "observed pose")?;
            for a in chunk.chunks_exact_mut(POSE_DIM) {
                let abs = r.compose(&pose(a, "sampled action")?);
                a.copy_from_slice(&abs.to_vec7_f32());
            }
        }
        Ok(())
    }
}

/// Adds `sign ×` the reference joints to every action of `actions` (`n × 7`).
fn shift_joints(actions: &mut [f32], reference: &[f32], sign: f32) {
    for a in actions.chunks_exact_mut(POSE_DIM) {
        for (v, q) in a.iter_mut().zip(reference) {
            *v += sign * q;
        }
    }
}

/// The latest observed joint positions of a `joint-offsets` policy: exactly one action's
/// worth, all finite.
fn reference_joints(joints: &[f32]) -> Result<&[f32]> {
    if joints.len() != POSE_DIM {
        return Err(Error::Data(format!(
            "joint-offset actions need the {POSE_DIM} observed joint positions of the latest \
             frame; it holds {}",
            joints.len()
        )));
    }
    if joints.iter().any(|v| !v.is_finite()) {
        return Err(Error::Data(format!(
            "observed joint positions {joints:?} are not finite"
        )));
    }
    Ok(joints)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pose from a position and an unnormalised quaternion `(qx, qy, qz, qw)`.
    fn pose7(x: f64, y: f64, z: f64, qx: f64, qy: f64, qz: f64, qw: f64) -> [f32; 7] {
        Pose::from_vec7(&[x, y, z, qx, qy, qz, qw])
            .unwrap()
            .canonical()
            .to_vec7_f32()
    }

    #[test]
    fn end_effector_frame_round_trips_and_is_relative() {
        let reference = pose7(0.4, -0.1, 0.2, 0.3, -0.6, 0.2, 0.7);
        let actions: Vec<f32> = [
            pose7(0.45, -0.08, 0.21, 0.32, -0.55, 0.25, 0.7),
            pose7(0.5, 0.0, 0.3, -0.2, 0.4, 0.9, 0.1),
        ]
        .concat();
        let mut rel = actions.clone();
        ActionFrame::EndEffector
            .express(&mut rel, &reference, &[])
            .unwrap();
        // The reference itself becomes the identity.
        let mut me = reference.to_vec();
        ActionFrame::EndEffector
            .express(&mut me, &reference, &[])
            .unwrap();
        for (v, want) in me.iter().zip([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]) {
            assert!((v - want).abs() < 1e-6, "{me:?}");
        }
        // Distances from the reference are kept.
        let d = |a: &[f32], b: &[f32]| -> f32 {
            (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f32>().sqrt()
        };
        assert!((d(&rel[..3], &[0.0; 3]) - d(&actions[..3], &reference[..3])).abs() < 1e-6);
        let obs: Vec<f32> = [pose7(9.0, 9.0, 9.0, 0.0, 0.0, 0.0, 1.0), reference].concat();
        let mut back = rel.clone();
        ActionFrame::EndEffector
            .to_base(&mut back, &obs, 1, 2)
            .unwrap();
        for (a, b) in actions.chunks(7).zip(back.chunks(7)) {
            let (a, b) = (
                Pose::from_vec7_f32(a).unwrap(),
                Pose::from_vec7_f32(b).unwrap(),
            );
            assert!(
                a.distance(&b) < 1e-6 && a.angle_to(&b) < 1e-5,
                "{a:?} vs {b:?}"
            );
        }
        assert_ne!(rel, actions);
    }

    #[test]
    fn base_frame_leaves_actions_alone_and_bad_input_is_an_error() {
        let reference = pose7(0.4, -0.1, 0.2, 0.3, -0.6, 0.2, 0.7);
        let mut a = pose7(0.5, 0.0, 0.3, -0.2, 0.4, 0.9, 0.1).to_vec();
        let before = a.clone();
        ActionFrame::Base.express(&mut a, &reference, &[]).unwrap();
        ActionFrame::Base.to_base(&mut a, &[], 1, 2).unwrap();
        assert_eq!(a, before);
        let mut nan = a.clone();
        nan[0] = f32::NAN;
        assert!(
            ActionFrame::EndEffector
                .express(&mut nan, &reference, &[])
                .is_err()
        );
        assert!(
            ActionFrame::EndEffector
                .to_base(&mut a, &reference, 1, 2)
                .is_err()
        );
    }

    #[test]
    fn joint_offsets_round_trip_and_need_the_observed_joints() {
        let joints: Vec<f32> = vec![0.1, -0.4, 0.9, 1.2, -0.3, 0.5, 2.0];
        let actions: Vec<f32> = [
            joints.iter().map(|q| q + 0.01).collect::<Vec<_>>(),
            joints.iter().map(|q| q - 0.2).collect(),
        ]
        .concat();
        let mut rel = actions.clone();
        let pose = pose7(0.4, -0.1, 0.2, 0.0, 0.0, 0.0, 1.0);
        ActionFrame::JointOffsets
            .express(&mut rel, &pose, &joints)
            .unwrap();
        assert!(rel[..7].iter().all(|v| (v - 0.01).abs() < 1e-6), "{rel:?}");
        assert!(rel[7..].iter().all(|v| (v + 0.2).abs() < 1e-6), "{rel:?}");
        // Two observed states of pose + joints; the latest one is the reference.
        let states: Vec<f32> = [&pose[..], &[9.0; 7], &pose[..], &joints].concat();
        let mut back = rel.clone();
        ActionFrame::JointOffsets
            .to_base(&mut back, &states, 1, 2)
            .unwrap();
        for (a, b) in actions.iter().zip(&back) {
            assert!((a - b).abs() < 1e-6);
        }
        // Absolute joints are left alone; offsets without observed joints are an error.
        let mut same = actions.clone();
        ActionFrame::Joints.express(&mut same, &pose, &[]).unwrap();
        ActionFrame::Joints.to_base(&mut same, &pose, 1, 1).unwrap();
        assert_eq!(same, actions);
        assert!(
            ActionFrame::JointOffsets
                .express(&mut same, &pose, &[])
                .is_err()
        );
        let poses_only: Vec<f32> = [pose, pose].concat();
        assert!(
            ActionFrame::JointOffsets
                .to_base(&mut same, &poses_only, 1, 2)
                .is_err()
        );
        assert!(ActionFrame::Joints.is_joint_space() && !ActionFrame::EndEffector.is_joint_space());
    }
}
