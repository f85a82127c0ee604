//! Demonstrations recorded by executing the expert's commands through [`GreenhouseEnv`].
//!
//! - Alignment ([`alignment_demo`]): home → the scene's [`bottleneck`] pose, planned by
//!   [`plan`], time-parameterised at the control rate with a human-like speed profile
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

use obstadiff_core::dataset::{Frames, PlannerCounts, Step};
use obstadiff_core::env::{Environment, Event, Observation};
use obstadiff_core::{Pose, TargetState, TargetStateParams, target_state};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::ExpertError;
use super::bottleneck::{Bottleneck, INTERACTION_PRESS_M, approach_is_free, interaction_aim};
use super::planner::{Checker, PlannedPath, PlannerParams, plan, pose_distance};
use crate::arm::{DOF, IkParams};
use crate::config::SimConfig;
use crate::env::GreenhouseEnv;
use crate::geometry::V3;
use crate::noise::splitmix64;
use crate::trials::Trial;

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
    /// [`Disturbance`] added to executed alignment commands; the recorded actions stay the
    /// undisturbed ones. 0 = none.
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

/// Why one attempt was rejected.
enum Reject {
    NoPath,
    Execution,
}

/// Records rows while stepping the environment and watches for forbidden events.
struct Recorder {
    frames: Frames,
    /// Moves the commands executed while recording (alignment only).
    disturbance: Option<Disturbance>,
}

impl Recorder {
    fn new(env: &GreenhouseEnv) -> Self {
        let c = env.config();
        Recorder {
            frames: Frames::with_joints(c.image_width, c.image_height, DOF),
            disturbance: None,
        }
    }

    fn push(&mut self, obs: &Observation, action: &Pose) -> Result<(), ExpertError> {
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
struct Contact {
    /// Interaction only: foliage may be brushed (contact events without a violation), as
    /// the fruit hangs among the target plant's own leaves.
    allow_brushing: bool,
    min_clearance: f64,
    max_depth: f64,
}

impl Contact {
    fn new(allow_brushing: bool) -> Self {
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
fn step(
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
fn arrived_with_free_approach(env: &GreenhouseEnv) -> Result<bool, ExpertError> {
    let q = env.joints().ok_or(crate::SimError::NoEpisode)?;
    let world = env.world().ok_or(crate::SimError::NoEpisode)?;
    Ok(approach_is_free(world, env.arm(), &q))
}

fn attempt_seed(seed: u64, attempt: usize) -> u64 {
    splitmix64(seed ^ (attempt as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
}

/// Tool speed profile along a path: accelerate, cruise, decelerate (as functions of arc
/// length), optionally with one hesitation.
struct SpeedProfile {
    peak: f64,
    accel: f64,
    min: f64,
    length: f64,
    hesitation: Option<(f64, f64)>,
}

impl SpeedProfile {
    fn random(length: f64, p: &DemoParams, rng: &mut ChaCha8Rng) -> Self {
        let hesitate = rng.random_range(0.0..1.0) < 0.3;
        let at = rng.random_range(0.3..0.7) * length;
        let depth = rng.random_range(0.3..0.7);
        SpeedProfile {
            peak: rng.random_range(p.speed_m_s.0..p.speed_m_s.1),
            accel: rng.random_range(p.accel_m_s2.0..p.accel_m_s2.1),
            min: p.min_speed_m_s,
            length,
            hesitation: hesitate.then_some((at, depth)),
        }
    }

    fn at(&self, s: f64) -> f64 {
        let up = (2.0 * self.accel * s.max(0.0)).sqrt();
        let down = (2.0 * self.accel * (self.length - s).max(0.0)).sqrt();
        let mut v = self.peak.min(up).min(down);
        if let Some((at, depth)) = self.hesitation {
            let width = 0.04;
            v *= 1.0 - depth * (-((s - at) / width).powi(2)).exp();
        }
        v.max(self.min)
    }
}

/// Commanded poses at the control rate along a dense planned path.
fn time_parameterise(
    path: &PlannedPath,
    env: &GreenhouseEnv,
    p: &DemoParams,
    rng: &mut ChaCha8Rng,
) -> Vec<Pose> {
    let w = p.planner.rotation_weight;
    let dt = 1.0 / env.config().control_rate_hz;
    let vmax: Vec<f64> = (0..DOF)
        .map(|i| env.arm().velocity[i] * env.config().joint_velocity_scale * p.joint_speed_fraction)
        .collect();
    // Cumulative arc length and, per dense segment, the fastest tool speed that keeps
    // every joint under its limit.
    let mut s = vec![0.0];
    let mut cap = Vec::new();
    for k in 1..path.poses.len() {
        let ds = pose_distance(&path.poses[k - 1], &path.poses[k], w);
        s.push(s[k - 1] + ds);
        let t_min = (0..DOF)
            .map(|i| (path.joints[k][i] - path.joints[k - 1][i]).abs() / vmax[i])
            .fold(0.0, f64::max);
        cap.push(if t_min > 0.0 {
            ds / t_min
        } else {
            f64::INFINITY
        });
    }
    let length = *s.last().unwrap_or(&0.0);
    let profile = SpeedProfile::random(length, p, rng);
    let tremor = Wobble::random(p.tremor_m, TREMOR_HZ, rng);
    let mut out = Vec::new();
    let mut pos = 0.0;
    let mut t = 0.0;
    let mut seg = 0;
    while pos < length {
        while seg + 1 < cap.len() && s[seg + 1] <= pos {
            seg += 1;
        }
        let v = profile
            .at(pos)
            .min(cap.get(seg).copied().unwrap_or(f64::INFINITY));
        pos = (pos + v * dt).min(length);
        t += dt;
        while seg + 1 < cap.len() && s[seg + 1] <= pos {
            seg += 1;
        }
        let k = seg.min(path.poses.len().saturating_sub(2));
        let span = s[k + 1] - s[k];
        let f = if span > 0.0 { (pos - s[k]) / span } else { 1.0 };
        let mut pose = path.poses[k].interpolate(&path.poses[k + 1], f.clamp(0.0, 1.0));
        // Tremor fades out over the last 30 % of the path.
        let fade = ((length - pos) / (0.3 * length).max(1e-9)).clamp(0.0, 1.0);
        pose.position += tremor.at(t) * fade;
        out.push(pose);
    }
    out
}

/// A random smooth offset: a sum of three sinusoids of random direction, frequency in
/// `hz` and phase, each at most `amplitude / 3` per axis.
struct Wobble {
    waves: Vec<(V3, f64, f64)>,
}

/// Hand tremor: 0.5–3 Hz (faster ones alias at 10 Hz).
const TREMOR_HZ: (f64, f64) = (0.5, 3.0);

/// The disturbance of [`DemoParams::disturbance_m`]: 0.1–0.4 Hz, slow enough that the arm
/// follows it and drifts centimetres off the path as a policy's own errors make it drift.
const DISTURBANCE_HZ: (f64, f64) = (0.1, 0.4);

impl Wobble {
    fn random(amplitude: f64, hz: (f64, f64), rng: &mut ChaCha8Rng) -> Self {
        let waves = (0..3)
            .map(|_| {
                let dir = V3::from_fn(|_, _| rng.random_range(-1.0..1.0));
                (
                    dir * (amplitude / 3.0),
                    rng.random_range(hz.0..hz.1),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        Wobble { waves }
    }

    fn at(&self, t: f64) -> V3 {
        self.waves
            .iter()
            .map(|(a, f, ph)| a * (std::f64::consts::TAU * f * t + ph).sin())
            .sum()
    }
}

/// Noise injected while an alignment demonstration is recorded (DART, Laskey et al.
/// 2017): the environment executes each planned command moved by a slow random offset and
/// rotation, the recorded action is the planned command. The observations then show the
/// arm off its path and the labels lead back onto it — the corrections a policy needs once
/// its own errors have carried it off the demonstrated paths, which clean demonstrations
/// never show. It ramps in over the first second (the arm starts at home, as at test time)
/// and fades out over the last [`DISTURBANCE_FADE`] of the commands, so that the slide into
/// the bottleneck stays clean; the goal is held undisturbed while the tool settles.
struct Disturbance {
    offset: Wobble,
    rotation: Wobble,
}

/// Fraction of the commands at the end of a path over which the disturbance fades out.
const DISTURBANCE_FADE: f64 = 0.2;

impl Disturbance {
    /// Drawn from its own generator (seeded by the attempt's seed), so that the planned
    /// path and its timing are those of the undisturbed demonstration with that seed.
    fn random(p: &DemoParams, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ 0xd157_u64));
        Disturbance {
            offset: Wobble::random(p.disturbance_m, DISTURBANCE_HZ, &mut rng),
            rotation: Wobble::random(p.disturbance_rad, DISTURBANCE_HZ, &mut rng),
        }
    }

    /// Command `i` of `n` (at the control period `dt`) as executed.
    fn apply(&self, cmd: &Pose, i: usize, n: usize, dt: f64) -> Pose {
        let t = i as f64 * dt;
        let ramp = t.min(1.0);
        let fade = ((n - i) as f64 / (DISTURBANCE_FADE * n as f64).max(1.0)).clamp(0.0, 1.0);
        let w = ramp * fade;
        Pose::new(
            cmd.position + self.offset.at(t) * w,
            nalgebra::UnitQuaternion::from_scaled_axis(self.rotation.at(t) * w) * cmd.rotation,
        )
    }
}

/// Plans and executes one motion from the current state of `env` to `goal`, recording
/// rows into `rec` when given; the observation at the end, or a rejection.
fn drive(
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
        let world = env.world().ok_or(crate::SimError::NoEpisode)?;
        let checker = Checker {
            world,
            arm: env.arm(),
            ik: IkParams::default(),
            params: &p.planner,
            wide_from: None,
        };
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
fn counts(failures: u64, attempts: usize) -> PlannerCounts {
    PlannerCounts {
        failures,
        retries: attempts.saturating_sub(1) as u64,
    }
}

/// The expert's commands at test time (the reference row `--controller expert`): the
/// demonstrator's planner from home to `b` in `trial`'s scene, time-parameterised at the
/// control rate as a demonstration is but without the hand tremor; the last command is `b`'s
/// pose. The commands are tried out in a private environment first (the evaluation executes
/// them again): a plan is kept only if its execution arrives at `b` with joints from which
/// the interaction approach is free (`arrived_with_free_approach`). A planner failure or
/// a rejected execution is retried with a new seed, at most
/// [`EXPERT_ATTEMPTS_PER_MAX_ATTEMPT`] × [`DemoParams::max_attempts`] times: on the six
/// hardest trials of the quick preset only 0–30 % of the attempts arrive on joints with a
/// free approach (measured over 20 seeds each).
pub fn expert_commands(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Vec<Pose>, ExpertError> {
    let p = DemoParams {
        tremor_m: 0.0,
        ..p.clone()
    };
    // Images are not needed: the commands are tried out at the smallest size.
    let mut env = GreenhouseEnv::new(SimConfig {
        image_width: 32,
        image_height: 24,
        ..sim.clone()
    })?;
    env.reset(trial)?;
    let q0 = env.arm().home();
    let start = env.arm().tip_pose(&q0);
    let attempts = EXPERT_ATTEMPTS_PER_MAX_ATTEMPT * p.max_attempts;
    for attempt in 0..attempts {
        let mut rng = ChaCha8Rng::seed_from_u64(attempt_seed(seed, attempt));
        let path = {
            let world = env.world().ok_or(crate::SimError::NoEpisode)?;
            let checker = Checker {
                world,
                arm: env.arm(),
                ik: IkParams::default(),
                params: &p.planner,
                wide_from: None,
            };
            plan(&checker, &q0, &start, &b.pose, &mut rng)
        };
        if let Some(path) = path {
            let mut commands = time_parameterise(&path, &env, &p, &mut rng);
            commands.push(b.pose);
            if arrives_with_free_approach(&mut env, trial, &commands, b, &p)? {
                return Ok(commands);
            }
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts,
    })
}

/// How many more attempts the expert at test time gets than a demonstration (see
/// [`expert_commands`]): a demonstration the demonstrator gives up on has its training
/// scene's target pose redrawn, a benchmark trial cannot be.
pub const EXPERT_ATTEMPTS_PER_MAX_ATTEMPT: usize = 4;

/// Executes `commands` from home in `env`, then holds `b` until the tool settles (at most
/// [`DemoParams::settle_steps`]); whether the arm got there without a violation and with
/// joints from which the interaction approach is free ([`arrived_with_free_approach`]).
fn arrives_with_free_approach(
    env: &mut GreenhouseEnv,
    trial: &Trial,
    commands: &[Pose],
    b: &Bottleneck,
    p: &DemoParams,
) -> Result<bool, ExpertError> {
    env.reset(trial)?;
    for cmd in commands {
        if env.step(cmd)?.done {
            return Ok(false);
        }
    }
    for _ in 0..p.settle_steps {
        let r = env.step(&b.pose)?;
        let at = r.observation.ee_pose;
        if r.done
            || (at.distance(&b.pose) <= p.goal_tolerance_m
                && at.angle_to(&b.pose) <= p.goal_tolerance_rad)
        {
            break;
        }
    }
    arrived_with_free_approach(env)
}

/// An alignment demonstration home → `b` (the [`super::bottleneck()`] of `trial`'s
/// scene), rendered at `sim`'s image size.
pub fn alignment_demo(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Demo, ExpertError> {
    takeover_demo(sim, trial, b, seed, p, &[])
}

/// An alignment demonstration that starts where `prefix` (commands executed from home,
/// not recorded) leaves the arm: the expert takes over from a state another controller
/// reached (DAgger-style, Ross et al. 2011) and drives to `b`. Gives up when the prefix
/// itself ends the episode. The prefix is executed once; every attempt starts from a copy
/// of the environment it leaves.
pub fn takeover_demo(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
    prefix: &[Pose],
) -> Result<Demo, ExpertError> {
    let mut start = GreenhouseEnv::new(sim.clone())?;
    let mut start_obs = start.reset(trial)?;
    for cmd in prefix {
        let r = start.step(cmd)?;
        if r.done {
            return Err(ExpertError::GaveUp {
                trial: trial.id.to_string(),
                attempts: 0,
            });
        }
        start_obs = r.observation;
    }
    let mut failures = 0;
    for attempt in 0..p.max_attempts {
        let s = attempt_seed(seed, attempt);
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let mut env = start.clone();
        let obs = start_obs.clone();
        let mut rec = Recorder::new(&env);
        if p.disturbance_m > 0.0 || p.disturbance_rad > 0.0 {
            rec.disturbance = Some(Disturbance::random(p, s));
        }
        let mut contact = Contact::new(false);
        match drive(
            &mut env,
            obs,
            &b.pose,
            p,
            &mut rng,
            Some(&mut rec),
            &mut contact,
        )? {
            Ok(last) => {
                rec.push(&last, &b.pose)?;
                let steps = rec.frames.len();
                return Ok(Demo {
                    frames: rec.frames,
                    info: DemoInfo {
                        trial: trial.id.to_string(),
                        description: trial.description(),
                        spec: trial.spec,
                        goal_pose: b.pose.to_vec7(),
                        approach_pitch_deg: b.pitch_deg,
                        approach_yaw_deg: b.yaw_deg,
                        approach_roll_deg: b.roll_deg,
                        standoff_m: b.standoff_m,
                        seed: s,
                        attempts: attempt + 1,
                        steps,
                        min_clearance_m: contact.min_clearance,
                        contact_depth_m: contact.max_depth,
                        final_error_m: last.ee_pose.distance(&b.pose),
                    },
                    planner: counts(failures, attempt + 1),
                    g0: None,
                });
            }
            Err(Reject::NoPath) => failures += 1,
            Err(Reject::Execution) => {}
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts: p.max_attempts,
    })
}

/// An interaction demonstration in `trial`: from a perturbed `b` (the
/// [`super::bottleneck()`] of its scene) to touching the fruit.
pub fn interaction_demo(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Demo, ExpertError> {
    let pressing = SimConfig {
        touch_distance_m: sim.touch_distance_m - INTERACTION_PRESS_M,
        ..sim.clone()
    };
    let mut env = GreenhouseEnv::new(pressing)?;
    let mut failures = 0;
    for attempt in 0..p.max_attempts {
        let s = attempt_seed(seed, attempt);
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let offset = V3::from_fn(|_, _| rng.random_range(-p.perturb_m..p.perturb_m));
        let tilt = V3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize()
            * rng.random_range(0.0..p.perturb_rad);
        let start = Pose::new(
            b.pose.position + offset,
            nalgebra::UnitQuaternion::from_scaled_axis(tilt) * b.pose.rotation,
        );
        let obs = env.reset(trial)?;
        let mut contact = Contact::new(false);
        let first = match drive(&mut env, obs, &start, p, &mut rng, None, &mut contact)? {
            Ok(o) => o,
            Err(Reject::NoPath) => {
                failures += 1;
                continue;
            }
            Err(Reject::Execution) => continue,
        };
        let Some(g0) = target_state(
            &first.depth,
            first.target_box.as_ref(),
            &TargetStateParams::default(),
        )?
        else {
            continue;
        };
        let mut rec = Recorder::new(&env);
        let mut contact = Contact::new(true);
        if let Some(steps) = approach(&mut env, first, p, &mut rng, &mut rec, &mut contact)? {
            return Ok(Demo {
                frames: rec.frames,
                info: DemoInfo {
                    trial: trial.id.to_string(),
                    description: trial.description(),
                    spec: trial.spec,
                    goal_pose: start.to_vec7(),
                    approach_pitch_deg: b.pitch_deg,
                    approach_yaw_deg: b.yaw_deg,
                    approach_roll_deg: b.roll_deg,
                    standoff_m: b.standoff_m,
                    seed: s,
                    attempts: attempt + 1,
                    steps,
                    min_clearance_m: contact.min_clearance,
                    contact_depth_m: contact.max_depth,
                    final_error_m: 0.0,
                },
                planner: counts(failures, attempt + 1),
                g0: Some(g0),
            });
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts: p.max_attempts,
    })
}

/// Moves the tip straight towards [`interaction_aim`] at constant orientation until the
/// target is touched (the path the bottleneck search checked, from a perturbed start); the
/// number of recorded steps, or `None` on a stem strike, a violation or a miss.
fn approach(
    env: &mut GreenhouseEnv,
    mut obs: Observation,
    p: &DemoParams,
    rng: &mut ChaCha8Rng,
    rec: &mut Recorder,
    contact: &mut Contact,
) -> Result<Option<usize>, ExpertError> {
    let start = obs.ee_pose;
    let dt = 1.0 / env.config().control_rate_hz;
    let aim = interaction_aim(
        env.world().ok_or(crate::SimError::NoEpisode)?,
        &start.position,
    );
    let fruit = &aim;
    let length = (fruit - start.position).norm();
    let profile = SpeedProfile {
        peak: rng.random_range(p.interaction_speed_m_s.0..p.interaction_speed_m_s.1),
        accel: rng.random_range(p.accel_m_s2.0..p.accel_m_s2.1),
        min: p.min_speed_m_s,
        // Decelerate towards the aim point: the surface is touched before it.
        length,
        hesitation: None,
    };
    let tremor = Wobble::random(p.tremor_m, TREMOR_HZ, rng);
    let (mut s, mut t) = (0.0, 0.0);
    // Past the end of the path the aim point stays commanded while the arm catches up.
    for _ in 0..((length / p.min_speed_m_s / dt) as usize + p.settle_steps) {
        s = (s + profile.at(s) * dt).min(length);
        t += dt;
        let mut cmd = start;
        cmd.position = start.position + (fruit - start.position) * (s / length) + tremor.at(t);
        rec.push(&obs, &cmd)?;
        match step(env, &cmd, contact)? {
            Some((_, true)) => return Ok(Some(rec.frames.len())),
            Some((o, false)) => obs = o,
            None => return Ok(None),
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trials::training_trial;

    fn tiny() -> SimConfig {
        SimConfig {
            image_width: 32,
            image_height: 24,
            ..SimConfig::default()
        }
    }

    /// Re-executes the stored actions in a fresh environment, after `prefix`: no contact,
    /// no violation.
    fn replay_is_clean(sim: &SimConfig, trial: &Trial, prefix: &[Pose], frames: &Frames) -> Pose {
        let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
        let mut obs = env.reset(trial).unwrap();
        for cmd in prefix {
            obs = env.step(cmd).unwrap().observation;
        }
        for (t, a) in frames.action.iter().enumerate() {
            let ee = Pose::from_vec7(&frames.ee_pose[t]).unwrap();
            // IK stops within its tolerance, so a last-bit difference in a command (the
            // quaternion is renormalised when read back) can move a step: measured up to
            // 4.5 mm for one step of train:0 (its IK restarts from another seed), back to
            // 1e-5 m two steps later.
            assert!(
                ee.distance(&obs.ee_pose) < 5e-3,
                "{}: row {t}: stored ee_pose is {} m from the observed one",
                trial.id,
                ee.distance(&obs.ee_pose)
            );
            let r = env.step(&Pose::from_vec7(a).unwrap()).unwrap();
            assert!(
                r.events.iter().all(|e| matches!(e, Event::TargetTouched)),
                "{}: step {t}: {:?}",
                trial.id,
                r.events
            );
            obs = r.observation;
        }
        obs.ee_pose
    }

    /// The first `n` training scenes (configs interleaved) that have a bottleneck.
    fn scenes_with_bottleneck(n: usize, seed: u64) -> Vec<(Trial, Bottleneck)> {
        let arm = crate::arm::Sawyer::new();
        (0..30)
            .map(|i| training_trial(i % 3, i / 3, seed).unwrap())
            .filter_map(|t| {
                super::super::bottleneck(&crate::world::World::new(t.scene()), &arm).map(|b| (t, b))
            })
            .take(n)
            .collect()
    }

    #[test]
    fn alignment_demos_are_collision_free_and_end_at_the_bottleneck() {
        let sim = tiny();
        let p = DemoParams::default();
        let scenes = scenes_with_bottleneck(3, sim.greenhouse_seed);
        assert_eq!(scenes.len(), 3);
        for (i, (trial, b)) in scenes.iter().enumerate() {
            let demo = alignment_demo(&sim, trial, b, 11 + i as u64, &p).unwrap();
            let f = &demo.frames;
            assert_eq!(f.len(), demo.info.steps);
            assert!(f.len() > 10, "{} steps", f.len());
            let goal = Pose::from_vec7(&demo.info.goal_pose).unwrap();
            assert!(goal.distance(&b.pose) < 1e-12);
            let last = Pose::from_vec7(f.ee_pose.last().unwrap()).unwrap();
            assert!(last.distance(&goal) <= p.goal_tolerance_m);
            assert!(last.angle_to(&goal) <= p.goal_tolerance_rad);
            let home = crate::arm::Sawyer::new().tip_pose(&crate::arm::Sawyer::new().home());
            assert!(Pose::from_vec7(&f.ee_pose[0]).unwrap().distance(&home) < 1e-3);
            // The path ends with the slide along the goal's tool z at the goal's rotation (the
            // switch fires there): every command after the last turning one lies on that
            // line, off it only by the faded tremor, and the slide spans at least half the entry
            // distance (the planner's shorter entry).
            let commands: Vec<Pose> = f
                .action
                .iter()
                .map(|a| Pose::from_vec7(a).unwrap())
                .collect();
            let axis = goal.rotation * crate::geometry::V3::z();
            let slide_from = commands
                .iter()
                .rposition(|a| a.angle_to(&goal) > 1e-6)
                .map_or(0, |k| k + 1);
            let longest_step = commands
                .windows(2)
                .map(|w| w[0].distance(&w[1]))
                .fold(0.0, f64::max);
            let slide = goal.position - commands[slide_from].position;
            assert!(
                slide.dot(&axis) >= 0.5 * p.planner.entry_m - longest_step,
                "{}: slide of {} m",
                trial.id,
                slide.dot(&axis)
            );
            for a in &commands[slide_from..] {
                let back = goal.position - a.position;
                let off_axis = (back - axis * back.dot(&axis)).norm();
                assert!(
                    off_axis <= p.tremor_m,
                    "{}: {off_axis} m off the axis",
                    trial.id
                );
            }
            // Commands keep the joints under the environment's limits, so a replay tracks.
            replay_is_clean(&sim, trial, &[], f);
            // Same seed, same demonstration.
            let again = alignment_demo(&sim, trial, b, 11 + i as u64, &p).unwrap();
            assert_eq!(again.frames.action, f.action);
        }
    }

    #[test]
    fn a_takeover_demo_starts_where_the_prefix_leaves_the_arm() {
        let sim = tiny();
        let p = DemoParams::default();
        let (trial, b) = scenes_with_bottleneck(1, sim.greenhouse_seed)[0];
        let demo = alignment_demo(&sim, &trial, &b, 5, &p).unwrap();
        let prefix: Vec<Pose> = demo.frames.action[..10]
            .iter()
            .map(|a| Pose::from_vec7(a).unwrap())
            .collect();
        let taken = takeover_demo(&sim, &trial, &b, 6, &p, &prefix).unwrap();
        let f = &taken.frames;
        // Commands executed as stored reproduce the demonstration's state after them.
        let first = Pose::from_vec7(&f.ee_pose[0]).unwrap();
        let there = Pose::from_vec7(&demo.frames.ee_pose[10]).unwrap();
        assert!(
            first.distance(&there) < 1e-6,
            "{} m",
            first.distance(&there)
        );
        let last = Pose::from_vec7(f.ee_pose.last().unwrap()).unwrap();
        assert!(last.distance(&b.pose) <= p.goal_tolerance_m);
        assert!(last.angle_to(&b.pose) <= p.goal_tolerance_rad);
        replay_is_clean(&sim, &trial, &prefix, f);
    }

    /// Alignment demonstrations of the first `n` scenes with a bottleneck under two
    /// settings, from the same seed per scene, where both were accepted at the same attempt
    /// (the same planner seed). About half of all attempts are rejected, whatever the
    /// setting (12 scenes × 4 seeds: 25/48 clean, 22–25/48 disturbed by 1–5 cm).
    fn paired_demos(
        sim: &SimConfig,
        n: usize,
        a: &DemoParams,
        b: &DemoParams,
    ) -> Vec<(Trial, Bottleneck, Demo, Demo)> {
        scenes_with_bottleneck(n, sim.greenhouse_seed)
            .into_iter()
            .enumerate()
            .filter_map(|(i, (trial, bn))| {
                let seed = 11 + i as u64;
                let da = alignment_demo(sim, &trial, &bn, seed, a).ok()?;
                let db = alignment_demo(sim, &trial, &bn, seed, b).ok()?;
                (da.info.attempts == db.info.attempts).then_some((trial, bn, da, db))
            })
            .collect()
    }

    /// With noise injection the arm is driven off the planned path by up to the
    /// disturbance while the recorded actions stay the planned commands: the same as the
    /// undisturbed demonstration's with that seed until the goal is held.
    #[test]
    fn disturbed_demos_record_the_planned_commands_and_drift_off_them() {
        let sim = tiny();
        let clean = DemoParams::default();
        let noisy = DemoParams {
            disturbance_m: 0.02,
            disturbance_rad: 0.05,
            ..clean.clone()
        };
        let pairs = paired_demos(&sim, 4, &noisy, &clean);
        assert!(pairs.len() >= 2, "{} scenes compared", pairs.len());
        let mut largest = 0.0_f64;
        for (trial, b, d, c) in &pairs {
            // The path's commands (the last one aside: the goal-holding starts there).
            let n = c.frames.len().min(d.frames.len()) - 2;
            let path = |f: &Frames| f.action[..n].to_vec();
            assert_eq!(path(&d.frames), path(&c.frames), "{}", trial.id);
            // The observed tool is off the clean execution's by the disturbance (plus the
            // arm's lag behind it), and ends at the bottleneck all the same.
            for t in 0..n {
                let at = Pose::from_vec7(&d.frames.ee_pose[t]).unwrap();
                let clean_at = Pose::from_vec7(&c.frames.ee_pose[t]).unwrap();
                largest = largest.max(at.distance(&clean_at));
                assert!(at.distance(&clean_at) < 0.06, "{}: row {t}", trial.id);
            }
            let last = Pose::from_vec7(d.frames.ee_pose.last().unwrap()).unwrap();
            assert!(last.distance(&b.pose) <= noisy.goal_tolerance_m);
        }
        assert!(largest > 0.005, "largest drift {largest} m");
    }

    /// The shortest of several plans: its first plan is the single-plan demonstration's,
    /// so the recorded path is never longer (beyond the tremor; keeping the longest
    /// instead fails here, 0.88 m against 0.76 m on train:30).
    #[test]
    fn several_plans_per_attempt_keep_the_shortest_route() {
        let sim = tiny();
        let one = DemoParams::default();
        let six = DemoParams {
            plans_per_attempt: 6,
            ..one.clone()
        };
        let length = |f: &Frames| -> f64 {
            let p: Vec<Pose> = f
                .action
                .iter()
                .map(|a| Pose::from_vec7(a).unwrap())
                .collect();
            p.windows(2).map(|w| w[0].distance(&w[1])).sum()
        };
        let pairs = paired_demos(&sim, 6, &one, &six);
        assert!(pairs.len() >= 2, "{} scenes compared", pairs.len());
        for (trial, _, a, c) in &pairs {
            let (la, lc) = (length(&a.frames), length(&c.frames));
            assert!(
                lc <= la + 0.01,
                "{}: {lc} m with six plans, {la} m with one",
                trial.id
            );
        }
    }

    /// On tpg:0 most plans (17 of 20 seeds) bring the arm to the bottleneck with an elbow
    /// from which the approach to the fruit strikes a stem (with seed 2 the first plan does,
    /// and this test fails without the check); the expert's commands arrive with joints from
    /// which it is free.
    #[test]
    fn expert_commands_arrive_with_a_free_approach() {
        let sim = tiny();
        let p = DemoParams::default();
        let t = crate::trials::trial("tpg:0".parse().unwrap(), sim.greenhouse_seed).unwrap();
        let arm = crate::arm::Sawyer::new();
        let world = crate::world::World::new(t.scene());
        let b = super::super::bottleneck(&world, &arm).unwrap();
        let commands = expert_commands(&sim, &t, &b, 2, &p).unwrap();
        assert!(commands.last().unwrap().distance(&b.pose) < 1e-12);
        let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
        env.reset(&t).unwrap();
        for c in commands.iter().chain(std::iter::repeat_n(&b.pose, 10)) {
            let r = env.step(c).unwrap();
            assert!(r.events.is_empty(), "{:?}", r.events);
        }
        assert!(approach_is_free(&world, &arm, &env.joints().unwrap()));
    }

    #[test]
    fn interaction_demo_touches_the_fruit_from_near_the_bottleneck() {
        // The quick preset's size: at 32×24 the fruit's central crop holds a pixel or two.
        let sim = SimConfig {
            image_width: 128,
            image_height: 96,
            ..SimConfig::default()
        };
        let p = DemoParams::default();
        for (trial, b) in scenes_with_bottleneck(2, sim.greenhouse_seed) {
            let demo = interaction_demo(&sim, &trial, &b, 5, &p).unwrap();
            let g0 = demo.g0.unwrap();
            assert!(g0.is_finite());
            // The fruit is near the image centre, its near surface about a radius nearer
            // than the stand-off.
            assert!(
                (g0.u - 64.0).abs() < 12.0 && (g0.v - 48.0).abs() < 12.0,
                "{}: {g0:?}",
                trial.id
            );
            assert!(
                (g0.d - 1000.0 * (b.standoff_m - 0.035)).abs() < 40.0,
                "{}: {g0:?}",
                trial.id
            );
            let start = Pose::from_vec7(&demo.frames.ee_pose[0]).unwrap();
            let goal = Pose::from_vec7(&demo.info.goal_pose).unwrap();
            assert!(start.distance(&goal) <= p.goal_tolerance_m);
            assert!(start.distance(&b.pose) <= 0.02);
            assert!(demo.frames.len() > 3);
            // Foliage may be brushed, never beyond the environment's limit (a violation
            // would have rejected the attempt).
            assert!(demo.info.contact_depth_m < sim.penetration_limit_m);
            // The touch is the tip reaching the fruit: the last commanded step ends within
            // the touch distance of its surface.
            let world = crate::world::World::new(trial.scene());
            let last = Pose::from_vec7(demo.frames.ee_pose.last().unwrap()).unwrap();
            assert!(world.fruit_distance(&last.position) < 0.04, "{}", trial.id);
        }
    }
}
