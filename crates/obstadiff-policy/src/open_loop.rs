//! Open-loop quality of a trained policy: on held-out demonstrations, the DDIM-sampled
//! chunk of every window against the demonstrated actions — no simulator in the loop.
//!
//! A window is a training window of [`SequenceSampler`] (same padding as training); the
//! policy sees its first `T_o` frames (images as stored in the [`TrainingSet`], raw poses)
//! and the error is taken over the executed slice `T_o − 1 .. T_o − 1 + T_a` (the steps
//! the runtime would execute) and over the whole horizon. Position error is the Euclidean
//! distance in the units of the data (metres, reported in mm); angle error is the rotation
//! angle between the sampled (re-normalised) and the demonstrated quaternion, in degrees.
//!
//! The arrival error is what the switch to the replay needs: over the windows whose horizon
//! reaches the episode's last frame, the chunk's last pose against the demonstration's
//! last (the bottleneck pose the teacher drove to).

use obstadiff_core::Pose;
use obstadiff_core::policy::Policy;
use obstadiff_core::sampler::{SequenceSampler, SequenceSpec};
use obstadiff_core::target_state::percentile;
use serde::Serialize;

use crate::config::POSE_DIM;
use crate::data::TrainingSet;
use crate::policy::DiffusionPolicy;
use crate::{Error, Result};

/// Summary of one error over all compared steps.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorStats {
    pub mean: f64,
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

impl ErrorStats {
    fn of(mut values: Vec<f64>) -> Result<Self> {
        if values.is_empty() {
            return Err(Error::Data("no step to compare".into()));
        }
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let median = percentile(&mut values, 50.0).unwrap_or(f64::NAN);
        let p95 = percentile(&mut values, 95.0).unwrap_or(f64::NAN);
        Ok(Self {
            mean,
            median,
            p95,
            max,
        })
    }
}

/// Errors over the executed slice and over the full horizon, and for scale the executed
/// slice's error of holding the last observed pose.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OpenLoopReport {
    pub episodes: usize,
    pub windows: usize,
    pub ddim_steps: usize,
    /// Chunks sampled per window (their medoid is compared).
    pub samples_per_plan: usize,
    pub executed_position_mm: ErrorStats,
    pub executed_angle_deg: ErrorStats,
    pub horizon_position_mm: ErrorStats,
    pub horizon_angle_deg: ErrorStats,
    pub hold_position_mm: ErrorStats,
    pub hold_angle_deg: ErrorStats,
    /// Windows whose horizon reaches their episode's end.
    pub arrival_windows: usize,
    pub arrival_position_mm: ErrorStats,
    pub arrival_angle_deg: ErrorStats,
}

/// Samples every `stride`-th window of `episodes` (batches of `batch` windows) and compares
/// each chunk with the demonstration.
pub fn open_loop_errors(
    policy: &mut DiffusionPolicy,
    data: &TrainingSet,
    episodes: &[usize],
    stride: usize,
    batch: usize,
) -> Result<OpenLoopReport> {
    let c = policy.config().clone();
    if c.action_frame.is_joint_space() {
        return Err(Error::Config(format!(
            "open-loop errors are tool-pose errors (mm, degrees); this policy's actions are \
             joint positions (action_frame = {:?})",
            c.action_frame
        )));
    }
    let spec = SequenceSpec::diffusion_policy(c.horizon, c.n_obs_steps, c.n_action_steps);
    let sampler = SequenceSampler::new(data.episode_ends(), episodes, spec)?;
    let windows: Vec<usize> = (0..sampler.len()).step_by(stride.max(1)).collect();
    let executed = c.n_obs_steps - 1..c.n_obs_steps - 1 + c.n_action_steps;
    let (mut exec_pos, mut exec_ang, mut all_pos, mut all_ang) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut hold_pos, mut hold_ang) = (Vec::new(), Vec::new());
    let (mut arrival_pos, mut arrival_ang) = (Vec::new(), Vec::new());
    for chunk in windows.chunks(batch.max(1)) {
        let (mut images, mut poses, mut frames) = (Vec::new(), Vec::new(), Vec::new());
        for &w in chunk {
            let (f, episode) = sampler
                .frames(w)
                .zip(sampler.episode(w))
                .ok_or_else(|| Error::Data(format!("window {w} out of range")))?;
            for &i in &f[..c.n_obs_steps] {
                data.append_image(i, &mut images);
                poses.extend_from_slice(data.ee_pose(i));
                if c.observed_joints > 0 {
                    poses.extend_from_slice(data.joints(i));
                }
            }
            frames.push((f, episode.end - 1));
        }
        // Each window is its own episode: no previous chunk to be coherent with.
        policy.reset();
        let actions = policy.plan(&images, &poses, chunk.len())?;
        for (sampled, (f, last)) in actions.chunks(c.horizon * POSE_DIM).zip(&frames) {
            let held = Pose::from_vec7_f32(data.ee_pose(f[c.n_obs_steps - 1]))?;
            for (k, (row, &i)) in sampled.chunks(POSE_DIM).zip(f).enumerate() {
                let got = Pose::from_vec7_f32(row)?;
                let want = Pose::from_vec7_f32(data.action(i))?;
                let (pos, ang) = (got.distance(&want) * 1e3, got.angle_to(&want).to_degrees());
                if executed.contains(&k) {
                    exec_pos.push(pos);
                    exec_ang.push(ang);
                    hold_pos.push(held.distance(&want) * 1e3);
                    hold_ang.push(held.angle_to(&want).to_degrees());
                }
                if k + 1 == c.horizon && i == *last {
                    arrival_pos.push(pos);
                    arrival_ang.push(ang);
                }
                all_pos.push(pos);
                all_ang.push(ang);
            }
        }
    }
    Ok(OpenLoopReport {
        episodes: episodes.len(),
        windows: windows.len(),
        ddim_steps: c.num_inference_steps,
        samples_per_plan: c.samples_per_plan,
        executed_position_mm: ErrorStats::of(exec_pos)?,
        executed_angle_deg: ErrorStats::of(exec_ang)?,
        horizon_position_mm: ErrorStats::of(all_pos)?,
        horizon_angle_deg: ErrorStats::of(all_ang)?,
        hold_position_mm: ErrorStats::of(hold_pos)?,
        hold_angle_deg: ErrorStats::of(hold_ang)?,
        arrival_windows: arrival_pos.len(),
        arrival_position_mm: ErrorStats::of(arrival_pos)?,
        arrival_angle_deg: ErrorStats::of(arrival_ang)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_summarise_values() {
        let s = ErrorStats::of(vec![4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!((s.mean, s.median, s.max), (2.5, 2.5, 4.0));
        assert!((s.p95 - 3.85).abs() < 1e-12);
        assert!(ErrorStats::of(Vec::new()).is_err());
    }
}
