//! Reference controllers of the evaluation table, in the place of the learned alignment
//! policy: they run through the same runtime, detector, switch and replay.
//!
//! - [`Straight`]: a straight line in tool space from wherever the arm is to the scene's
//!   bottleneck pose at a constant speed (a lower bound that shows the obstacles matter).
//! - [`Expert`]: the demonstrator's planner run at test time (an upper bound).

mod expert;

pub use expert::Expert;

use obstadiff_core::Pose;
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};

/// Error of a reference controller.
#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error("the controller needs at least one observation")]
    NoObservation,
}

/// Moves in a straight line to `goal` at `step_m` per control step (positions linear,
/// rotation slerped in proportion), then holds.
pub struct Straight {
    pub goal: Pose,
    pub step_m: f64,
    pub horizon: usize,
}

impl Straight {
    /// Pose `i` of the line from `from`: `i` steps along it, the goal at most.
    fn along(&self, from: &Pose, i: usize) -> Pose {
        let dist = from.distance(&self.goal).max(1e-9);
        from.interpolate(&self.goal, (i as f64 * self.step_m / dist).min(1.0))
    }
}

impl Policy for Straight {
    type Error = ControllerError;

    fn n_obs_steps(&self) -> usize {
        2
    }

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn predict_batch(
        &mut self,
        histories: &[&ObsHistory],
    ) -> Result<Vec<ActionChunk>, ControllerError> {
        histories
            .iter()
            .map(|h| {
                // Index `T_o − 1 = 1` is the current step's command: one step along.
                let now = h.latest().ok_or(ControllerError::NoObservation)?.ee_pose;
                Ok(ActionChunk::of_poses(
                    (0..self.horizon).map(|i| self.along(&now, i)).collect(),
                ))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::policy::PolicyFrame;

    #[test]
    fn straight_line_reaches_the_goal_at_constant_speed_and_holds() {
        let goal = Pose::from_position(0.1, 0.0, 0.0);
        let mut c = Straight {
            goal,
            step_m: 0.02,
            horizon: 16,
        };
        let mut h = ObsHistory::new(2).unwrap();
        h.push(PolicyFrame::pose_only(Pose::IDENTITY));
        let chunk = c.predict(&h).unwrap();
        assert_eq!(chunk.poses.len(), 16);
        // Index 1 (the current step) is 2 cm along, then 2 cm per step to 10 cm, then holds.
        for (i, p) in chunk.poses.iter().enumerate() {
            let x = p.position.x;
            assert!((x - (0.02 * i as f64).min(0.1)).abs() < 1e-9, "{i}: {x}");
        }
        assert!(c.predict(&ObsHistory::new(2).unwrap()).is_err());
    }
}
