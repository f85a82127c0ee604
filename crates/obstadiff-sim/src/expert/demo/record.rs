//! Executing a planned motion through the environment: rows recorded as it goes, contact
//! bookkeeping, and the rejections that make an attempt start again from a new seed.

use obstadiff_core::Pose;
use obstadiff_core::dataset::{Frames, PlannerCounts, Step};
use obstadiff_core::env::{Environment, Event, Observation};
use rand_chacha::ChaCha8Rng;

use super::DemoParams;
use super::motion::{Disturbance, time_parameterise};
use crate::arm::{DOF, IkParams};
use crate::env::GreenhouseEnv;
use crate::expert::ExpertError;
use crate::expert::bottleneck::approach_is_free;
use crate::expert::planner::{Checker, plan};
use crate::noise::splitmix64;

/// Why one attempt was rejected.
pub(super) enum Reject {
    NoPath,
    Execution,
}

/// Records rows while stepping the environment and watches for forbidden events.
pub(super) struct Recorder {
    pub(super) frames: Frames,
    /// Moves the commands executed while recording (alignment only).
    pub(super) disturbance: Option<Disturbance>,
}

impl Recorder {
    pub(super) fn new(env: &GreenhouseEnv) -> Self {
        let c = env.config();
        Recorder {
            frames: Frames::with_joints(c.image_width, c.image_height, DOF),
            disturbance: None,
        }
    }

    pub(super) fn push(&mut self, obs: &Observation, action: &Pose) -> Result<(), ExpertError> {
        let seg = obs.seg.as_ref().ok_or(ExpertError::NoSegmentation)?;
        self.frames.push(&Step {
            rgb: &obs.rgb,
            depth: &obs.depth,
            seg,
            target_box: obs.target_box,
            ee_pose: obs.ee_pose,
            joints: &obs.joints,
            // One rotation, one sign: the quaternion nearest the observed one's.
            action: action.canonical_to(&obs.ee_pose),
        })?;
        Ok(())
    }
}

/// Contact bookkeeping of one execution.
pub(super) struct Contact {
    /// Interaction only: foliage may be brushed (contact events without a violation), as
    /// the fruit hangs among the target plant's own leaves.
    allow_brushing: bool,
    pub(super) min_clearance: f64,
    pub(super) max_depth: f64,
}

impl Contact {
    pub(super) fn new(allow_brushing: bool) -> Self {
        Contact {
            allow_brushing,
            min_clearance: f64::INFINITY,
            max_depth: 0.0,
        }
    }
}

/// Steps the environment with `action`; `Ok(None)` if the step reported a contact, a
/// violation or an unreachable command, else the new observation and whether the target
/// was touched.
pub(super) fn step(
    env: &mut GreenhouseEnv,
    action: &Pose,
    contact: &mut Contact,
) -> Result<Option<(Observation, bool)>, ExpertError> {
    let r = env.step(action)?;
    if let Some(c) = r.min_clearance_m {
        contact.min_clearance = contact.min_clearance.min(c);
    }
    let mut touched = false;
    for e in &r.events {
        match e {
            Event::TargetTouched => touched = true,
            Event::ObstacleCollision { depth_m, .. } if contact.allow_brushing => {
                contact.max_depth = contact.max_depth.max(*depth_m);
            }
            Event::ObstacleCollision { .. } | Event::Violation { .. } | Event::Unreachable => {
                return Ok(None);
            }
        }
    }
    if r.done && !touched {
        return Ok(None);
    }
    Ok(Some((r.observation, touched)))
}

/// Whether the arm at the joints the environment reached has a free interaction approach
/// ([`approach_is_free`]). The arm has seven joints, so one tool pose is reached with
/// different elbow and wrist positions depending on the path taken to it; the bottleneck
/// search checked the approach for the joints of a straight path from home only. An
/// execution that arrives with joints from which the approach is not free (links striking
/// stems or pushing deep into foliage on the way to the fruit) is rejected and planned
/// again from a new seed. Measured on the quick preset's expert evaluation before this
/// check: in 18 of the 29 trials whose replay touched an obstacle the arm reached the switch
/// with joints up to 3 rad from the bottleneck's and the approach from there was not free;
/// from the bottleneck's own joints it was free in all 29. The joints of the planned path
/// itself are no guide: the environment tracks the 10 Hz commands with its own IK seeds and
/// ends on other joints.
pub(super) fn arrived_with_free_approach(env: &GreenhouseEnv) -> Result<bool, ExpertError> {
    let q = env.joints().ok_or(crate::SimError::NoEpisode)?;
    let world = env.world().ok_or(crate::SimError::NoEpisode)?;
    Ok(approach_is_free(world, env.arm(), &q))
}

/// The seed of attempt `attempt` of a demonstration (or expert run) seeded `seed`.
pub(super) fn attempt_seed(seed: u64, attempt: usize) -> u64 {
    splitmix64(seed ^ (attempt as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// The planner's collision checker in `env`'s running episode, with `p`'s settings.
pub(super) fn checker<'a>(
    env: &'a GreenhouseEnv,
    p: &'a DemoParams,
) -> Result<Checker<'a>, ExpertError> {
    Ok(Checker {
        world: env.world().ok_or(crate::SimError::NoEpisode)?,
        arm: env.arm(),
        ik: IkParams::default(),
        params: &p.planner,
        wide_from: None,
    })
}

/// Plans and executes one motion from the current state of `env` to `goal`, recording
/// rows into `rec` when given; the observation at the end, or a rejection.
pub(super) fn drive(
    env: &mut GreenhouseEnv,
    mut obs: Observation,
    goal: &Pose,
    p: &DemoParams,
    rng: &mut ChaCha8Rng,
    mut rec: Option<&mut Recorder>,
    contact: &mut Contact,
) -> Result<Result<Observation, Reject>, ExpertError> {
    let q0 = env.joints().ok_or(crate::SimError::NoEpisode)?;
    let start = obs.ee_pose;
    let path = {
        let checker = checker(env, p)?;
        let w = p.planner.rotation_weight;
        (0..p.plans_per_attempt.max(1))
            .filter_map(|_| plan(&checker, &q0, &start, goal, rng))
            .min_by(|a, b| a.length(w).total_cmp(&b.length(w)))
    };
    let Some(path) = path else {
        return Ok(Err(Reject::NoPath));
    };
    let commands = time_parameterise(&path, env, p, rng);
    let dt = 1.0 / env.config().control_rate_hz;
    let settled = |o: &Observation| {
        o.ee_pose.distance(goal) <= p.goal_tolerance_m
            && o.ee_pose.angle_to(goal) <= p.goal_tolerance_rad
    };
    let mut settle = 0;
    let mut i = 0;
    loop {
        let cmd = if i < commands.len() {
            commands[i]
        } else if settled(&obs) {
            break;
        } else if settle < p.settle_steps {
            settle += 1;
            *goal
        } else {
            return Ok(Err(Reject::Execution));
        };
        // Executed as it is stored (one quaternion sign), so a replay of the stored actions
        // reproduces the demonstration exactly.
        let cmd = Pose::from_vec7(&cmd.canonical_to(&obs.ee_pose).to_vec7())?;
        if let Some(r) = rec.as_deref_mut() {
            r.push(&obs, &cmd)?;
        }
        let disturbance = rec.as_deref().and_then(|r| r.disturbance.as_ref());
        let executed = match disturbance {
            Some(d) if i < commands.len() => {
                let moved = d.apply(&cmd, i, commands.len(), dt);
                Pose::from_vec7(&moved.canonical_to(&obs.ee_pose).to_vec7())?
            }
            _ => cmd,
        };
        i += 1;
        match step(env, &executed, contact)? {
            Some((o, false)) => obs = o,
            _ => return Ok(Err(Reject::Execution)),
        }
    }
    if p.require_free_arrival && !arrived_with_free_approach(env)? {
        return Ok(Err(Reject::Execution));
    }
    Ok(Ok(obs))
}

/// Counts of rejected attempts: planner failures (no path) and retries (all rejections).
pub(super) fn counts(failures: u64, attempts: usize) -> PlannerCounts {
    PlannerCounts {
        failures,
        retries: attempts.saturating_sub(1) as u64,
    }
}
