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
}

fn pose(v: &[f32], what: &str) -> Result<Pose> {
    Pose::from_vec7_f32(v).map_err(|e| Error::Data(format!("{what}: {e}")))
}

impl ActionFrame {
    /// Rewrites base-frame `actions` (`n × 7`) in this frame, given the latest observed
    /// end-effector pose `reference` (base frame). Quaternions come out with `qw ≥ 0`.
    pub fn express(self, actions: &mut [f32], reference: &[f32]) -> Result<()> {
        if self == ActionFrame::Base {
            return Ok(());
        }
        let r = pose(reference, "reference pose")?;
        for a in actions.chunks_exact_mut(POSE_DIM) {
            let rel = pose(a, "action")?.relative_to(&r).canonical();
            a.copy_from_slice(&rel.to_vec7_f32());
        }
        Ok(())
    }

    /// Rewrites `batch` chunks of sampled actions in this frame (`batch × horizon × 7`)
    /// as base-frame poses; `poses` holds the `n_obs_steps` observed poses of each sample,
    /// oldest first, and the last of them is the reference. Sampled quaternions are
    /// normalised on the way.
    pub fn to_base(
        self,
        actions: &mut [f32],
        poses: &[f32],
        batch: usize,
        n_obs_steps: usize,
    ) -> Result<()> {
        if self == ActionFrame::Base {
            return Ok(());
        }
        if batch == 0 || poses.len() != batch * n_obs_steps * POSE_DIM {
            return Err(Error::Data(format!(
                "{} pose values for {batch} samples of {n_obs_steps} observations",
                poses.len()
            )));
        }
        let per_sample = actions.len() / batch;
        for (chunk, obs) in actions
            .chunks_exact_mut(per_sample)
            .zip(poses.chunks_exact(n_obs_steps * POSE_DIM))
        {
            let r = pose(&obs[(n_obs_steps - 1) * POSE_DIM..], "observed pose")?;
            for a in chunk.chunks_exact_mut(POSE_DIM) {
                let abs = r.compose(&pose(a, "sampled action")?);
                a.copy_from_slice(&abs.to_vec7_f32());
            }
        }
        Ok(())
    }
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
            .express(&mut rel, &reference)
            .unwrap();
        // The reference itself becomes the identity.
        let mut me = reference.to_vec();
        ActionFrame::EndEffector
            .express(&mut me, &reference)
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
        ActionFrame::Base.express(&mut a, &reference).unwrap();
        ActionFrame::Base.to_base(&mut a, &[], 1, 2).unwrap();
        assert_eq!(a, before);
        let mut nan = a.clone();
        nan[0] = f32::NAN;
        assert!(
            ActionFrame::EndEffector
                .express(&mut nan, &reference)
                .is_err()
        );
        assert!(
            ActionFrame::EndEffector
                .to_base(&mut a, &reference, 1, 2)
                .is_err()
        );
    }
}
