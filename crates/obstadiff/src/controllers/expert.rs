//! The expert reference row (`eval --controller expert`, an upper bound): the
//! demonstrator's planner run at test time from home to the trial's bottleneck pose, its
//! commands executed through the same runtime, detector, switch and replay as a policy.
//!
//! The plan is a list of commands at the control rate (`obstadiff_sim::expert::expert_commands`,
//! no tremor), preceded by the start pose. On every re-plan the controller finds where
//! the arm is along it — the planned pose nearest to the current end-effector pose, searched
//! forward from the last one found and at most one horizon ahead, so a path that doubles
//! back near itself is not cut short — and returns the chunk of planned poses from there
//! (index `T_o − 1 = 1` = the next command), holding the last one (the bottleneck). The
//! arm lags its commands a little under the environment's acceleration limits; finding the
//! progress from the measured pose keeps the commands on the path whatever the lag.

use obstadiff_core::Pose;
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};
use obstadiff_sim::expert::planner::pose_distance;

use super::ControllerError;

/// Metres per radian in the nearest-pose search (the planner's weight).
const ROTATION_WEIGHT: f64 = 0.2;

/// Follows a planned path of poses at the control rate.
pub struct Expert {
    /// The start pose, then one command per control step; the last is the goal.
    path: Vec<Pose>,
    /// Index of the planned pose the arm was last found at.
    progress: usize,
    horizon: usize,
}

impl Expert {
    /// Follows `commands` (one per control step, the last = the goal) from `start`.
    pub fn new(start: Pose, commands: Vec<Pose>, horizon: usize) -> Self {
        let mut path = vec![start];
        path.extend(commands);
        Expert {
            path,
            progress: 0,
            horizon,
        }
    }

    /// Index of the planned pose nearest to `now`, from the last progress forward.
    fn locate(&self, now: &Pose) -> usize {
        let end = (self.progress + self.horizon).min(self.path.len() - 1);
        (self.progress..=end)
            .min_by(|&a, &b| {
                let da = pose_distance(&self.path[a], now, ROTATION_WEIGHT);
                let db = pose_distance(&self.path[b], now, ROTATION_WEIGHT);
                da.total_cmp(&db)
            })
            .unwrap_or(self.progress)
    }
}

impl Policy for Expert {
    type Error = ControllerError;

    fn n_obs_steps(&self) -> usize {
        2
    }

    fn horizon(&self) -> usize {
        self.horizon
    }

    fn reset(&mut self) {
        self.progress = 0;
    }

    fn predict_batch(
        &mut self,
        histories: &[&ObsHistory],
    ) -> Result<Vec<ActionChunk>, ControllerError> {
        let mut out = Vec::with_capacity(histories.len());
        for h in histories {
            let now = h.latest().ok_or(ControllerError::NoObservation)?.ee_pose;
            self.progress = self.locate(&now);
            let last = self.path.len() - 1;
            out.push(ActionChunk::of_poses(
                (0..self.horizon)
                    .map(|i| self.path[(self.progress + i).min(last)])
                    .collect(),
            ));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::policy::PolicyFrame;

    fn history(at: Pose) -> ObsHistory {
        let mut h = ObsHistory::new(2).unwrap();
        h.push(PolicyFrame::pose_only(at));
        h
    }

    #[test]
    fn follows_the_plan_from_where_the_arm_is_and_holds_the_goal() {
        // 1 cm per command along x to 10 cm.
        let commands: Vec<Pose> = (1..=10)
            .map(|i| Pose::from_position(0.01 * i as f64, 0.0, 0.0))
            .collect();
        let mut c = Expert::new(Pose::IDENTITY, commands, 16);
        let chunk = c.predict(&history(Pose::IDENTITY)).unwrap();
        assert_eq!(chunk.poses.len(), 16);
        // Index 1 is the first command; the goal is held after the last.
        for (i, p) in chunk.poses.iter().enumerate() {
            assert!(
                (p.position.x - (0.01 * i as f64).min(0.1)).abs() < 1e-12,
                "{i}"
            );
        }
        // The arm lagging at 3.2 cm: the chunk restarts from the nearest planned pose.
        let chunk = c
            .predict(&history(Pose::from_position(0.032, 0.0, 0.0)))
            .unwrap();
        assert!((chunk.poses[1].position.x - 0.04).abs() < 1e-12);
        // Progress never goes back.
        let chunk = c.predict(&history(Pose::IDENTITY)).unwrap();
        assert!((chunk.poses[0].position.x - 0.03).abs() < 1e-12);
        c.reset();
        assert!(c.predict(&ObsHistory::new(2).unwrap()).is_err());
    }

    /// The expert planner's commands, executed through the runtime in the simulated
    /// greenhouse (alignment only), reach the bottleneck without touching an obstacle.
    #[test]
    fn expert_reaches_the_bottleneck_through_the_runtime() {
        use crate::config::Config;
        use crate::eval::runtime_params;
        use obstadiff_core::ReplayLibrary;
        use obstadiff_core::env::Event;
        use obstadiff_runtime::Runtime;
        use obstadiff_sim::detector::{DetectorConfig, SimDetector};
        use obstadiff_sim::expert::{DemoParams, bottleneck, expert_commands};
        use obstadiff_sim::{GreenhouseEnv, Sawyer, World, trial};

        let sets = [
            "sim.image_width=32",
            "sim.image_height=24",
            "tob.width=32",
            "tob.height=24",
            "switch.image_width=32.0",
            "switch.image_height=24.0",
            "eval.switching=false",
        ];
        let cfg = Config::load("quick", &sets.map(String::from)).unwrap();
        let library = ReplayLibrary::default();
        for id in ["tpg:0", "olg:1"] {
            let t = trial(id.parse().unwrap(), cfg.sim.greenhouse_seed).unwrap();
            let b = bottleneck(&World::new(t.scene()), &Sawyer::new()).unwrap();
            let commands = expert_commands(&cfg.sim, &t, &b, 1, &DemoParams::default()).unwrap();
            let mut params = runtime_params(&cfg);
            params.max_steps = commands.len() + 40;
            let runtime = Runtime::new(params, &library);
            let mut env = GreenhouseEnv::new(cfg.sim.clone()).unwrap();
            let mut detector = SimDetector::new(DetectorConfig::perfect(), false, 0).unwrap();
            let home = obstadiff_sim::arm::home_pose();
            let mut expert = Expert::new(home, commands, cfg.policy.horizon);
            let log = runtime
                .run_episode(&mut env, &t, &mut detector, &mut expert)
                .unwrap();
            assert!(!log.collided(), "{id}: {:?}", log.ending);
            assert!(
                log.steps
                    .iter()
                    .flat_map(|s| &s.events)
                    .all(|e| !matches!(e, Event::Violation { .. } | Event::Unreachable)),
                "{id}"
            );
            let end = log.ee_path.last().unwrap();
            assert!(
                end.distance(&b.pose) < 0.01 && end.angle_to(&b.pose) < 0.05,
                "{id}: {} m, {} rad from the bottleneck",
                end.distance(&b.pose),
                end.angle_to(&b.pose)
            );
        }
    }
}
