//! Demonstrations recorded by executing the expert's commands through [`GreenhouseEnv`](crate::GreenhouseEnv).
//!
//! - Alignment ([`alignment_demo`]): home → the scene's [`bottleneck`](crate::expert::bottleneck()) pose, planned by
//!   [`plan`](crate::expert::plan), time-parameterised at the control rate with a human-like speed profile
//!   (random peak speed and acceleration, sometimes a hesitation) capped so that no joint
//!   exceeds [`DemoParams::joint_speed_fraction`] of the environment's velocity limit, plus
//!   a small hand tremor that fades out before the goal. After the path the goal is held
//!   until the tool is within tolerance. The last row is the settled frame with the goal as
//!   its action. With noise injection ([`DemoParams::disturbance_m`]) the executed commands
//!   drift off the plan while the recorded ones stay on it (`Disturbance`).
//! - Interaction ([`interaction_demo`]): the arm is first driven (not recorded) to a
//!   bottleneck pose perturbed by up to [`DemoParams::perturb_m`] /
//!   [`DemoParams::perturb_rad`]; from there the tip moves straight towards the fruit
//!   centre at constant orientation until the environment reports `TargetTouched`. Its
//!   `g0` is the core target state of its first frame with the ground-truth target box.
//!
//! - Both, and the expert's commands at test time ([`expert_commands`]), keep an
//!   execution only if the arm arrives with joints from which the interaction approach is
//!   free (the seven-joint arm reaches one tool pose with other elbows on other paths; see
//!   `arrived_with_free_approach`).
//!
//! Row `t` holds the observation before step `t` and the pose commanded at step `t`.
//! Every demonstration is accepted only if its execution reported no obstacle contact, no
//! violation and no unreachable command (an interaction may brush foliage on its way to the
//! fruit — contact events below the violation limits — recorded as `contact_depth_m`); otherwise it is planned again from a new seed
//! (at most [`DemoParams::max_attempts`] times), and the rejected attempts are counted.
//!
//! Files: `motion` (speed profile, tremor, disturbance, time parameterisation), `record`
//! (recording rows while executing a planned motion, rejections), `alignment`,
//! `interaction` (the two demonstration kinds), `commands` (the expert's commands at test
//! time).

use obstadiff_core::TargetState;
use obstadiff_core::dataset::{Frames, PlannerCounts};
use serde::Serialize;

use super::planner::PlannerParams;

mod alignment;
mod commands;
mod interaction;
mod motion;
mod record;
#[cfg(test)]
mod tests;

pub use alignment::alignment_demo;
pub use commands::{EXPERT_ATTEMPTS_PER_MAX_ATTEMPT, expert_commands};
pub use interaction::interaction_demo;

/// Settings of the demonstrator.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoParams {
    pub planner: PlannerParams,
    /// Planning + execution attempts per demonstration, each from a new seed.
    pub max_attempts: usize,
    /// Plans made per attempt, the shortest kept (1 = the first found). The planner is
    /// randomised, so two demonstrations of one scene take routes centimetres apart; the
    /// shortest of several is closer to one route per scene.
    pub plans_per_attempt: usize,
    /// Peak tool speed range of alignment, m/s.
    pub speed_m_s: (f64, f64),
    /// Tool acceleration range, m/s².
    pub accel_m_s2: (f64, f64),
    /// Slowest tool speed while under way, m/s.
    pub min_speed_m_s: f64,
    /// Fraction of each joint's environment velocity limit the plan may use.
    pub joint_speed_fraction: f64,
    /// Amplitude of the hand tremor, metres.
    pub tremor_m: f64,
    /// The tool must settle this close to the goal: metres, radians.
    pub goal_tolerance_m: f64,
    pub goal_tolerance_rad: f64,
    /// Steps the goal is held at most while settling.
    pub settle_steps: usize,
    /// Tool speed range of interaction, m/s.
    pub interaction_speed_m_s: (f64, f64),
    /// Largest perturbation of an interaction's start pose: metres per axis, radians.
    pub perturb_m: f64,
    pub perturb_rad: f64,
    /// Largest offset per axis (metres) and rotation about each axis (radians) of the slow
    /// disturbance (`motion::Disturbance`) added to executed alignment commands; the
    /// recorded actions stay the undisturbed ones. 0 = none.
    pub disturbance_m: f64,
    pub disturbance_rad: f64,
    /// Keep only executions that arrive with joints from which the interaction approach
    /// is free (`arrived_with_free_approach`).
    pub require_free_arrival: bool,
}

impl Default for DemoParams {
    fn default() -> Self {
        DemoParams {
            planner: PlannerParams::default(),
            max_attempts: 6,
            plans_per_attempt: 1,
            speed_m_s: (0.08, 0.16),
            accel_m_s2: (0.10, 0.30),
            min_speed_m_s: 0.015,
            joint_speed_fraction: 0.7,
            tremor_m: 0.0015,
            goal_tolerance_m: 0.005,
            goal_tolerance_rad: 0.03,
            settle_steps: 30,
            interaction_speed_m_s: (0.03, 0.06),
            perturb_m: 0.01,
            perturb_rad: 0.04,
            disturbance_m: 0.0,
            disturbance_rad: 0.0,
            require_free_arrival: true,
        }
    }
}

/// What a stored demonstration was made from (goes into the dataset manifest).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DemoInfo {
    pub trial: String,
    pub description: String,
    /// Everything needed to rebuild the scene.
    pub spec: crate::scene::SceneSpec,
    /// The bottleneck (alignment) or the perturbed start (interaction), `[x,y,z,qx,qy,qz,qw]`.
    pub goal_pose: [f64; 7],
    pub approach_pitch_deg: f64,
    pub approach_yaw_deg: f64,
    pub approach_roll_deg: f64,
    /// Camera–fruit distance of the bottleneck, metres.
    pub standoff_m: f64,
    /// Seed of the accepted attempt.
    pub seed: u64,
    pub attempts: usize,
    pub steps: usize,
    /// Smallest arm clearance the environment reported, metres (capped by the sim).
    pub min_clearance_m: f64,
    /// Deepest foliage contact, metres (0 for alignment, which allows none).
    pub contact_depth_m: f64,
    /// Final tool distance to the goal, metres (alignment).
    pub final_error_m: f64,
}

/// A demonstration ready to append.
#[derive(Clone, Debug)]
pub struct Demo {
    pub frames: Frames,
    pub info: DemoInfo,
    pub planner: PlannerCounts,
    /// Interaction only: `g0` of the first frame.
    pub g0: Option<TargetState>,
}
