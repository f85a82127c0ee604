//! The two-stage closed loop of §3.1 eq. (2) and §3.5, generic over the world, the
//! detector and the alignment policy, so a real robot is one more [`Environment`].
//!
//! Every control step: hole-fill the depth, detect, build the TOB observation (filled
//! depth) and the target state (the sensor's raw depth), push the frame into the `T_o`-step history, and evaluate the bottleneck
//! switch. While aligning, the policy predicts a `horizon`-step chunk and the runtime
//! executes `n_action_steps` of it before re-planning (receding horizon). The executed
//! slice is `chunk[T_o − 1 .. T_o − 1 + n_action_steps]`: the chunk is predicted for the
//! window that starts at the oldest observation, so index `T_o − 1` is the current step
//! (Diffusion Policy's convention). A chunk of tool poses is executed through
//! [`Environment::step`], one of joint positions (a joint-space policy) through
//! [`Environment::step_joints`]. When the switch fires, the chosen replay entry is
//! executed relative to the end-effector pose at that step and the policy is not asked
//! again. The episode ends when the environment says so, when the replay is exhausted,
//! or after `max_steps`.

use std::collections::VecDeque;
use std::time::Instant;

use obstadiff_core::detection::Detections;
use obstadiff_core::env::{Command, Detector, Environment, Event, Observation, Violation};
use obstadiff_core::metrics::{TrialOutcome, smoothness_1e4};
use obstadiff_core::policy::{ObsHistory, Policy, PolicyFrame};
use obstadiff_core::switching::ReplayMode;
use obstadiff_core::tob::DepthHoleFiller;
use obstadiff_core::{
    BottleneckSwitch, Pose, ReplayLibrary, SwitchParams, TargetState, TargetStateParams, TobParams,
    build_tob, labelled_target_state,
};
use serde::Serialize;

/// Settings of the closed loop.
#[derive(Clone, Debug)]
pub struct RuntimeParams {
    pub tob: TobParams,
    pub target_state: TargetStateParams,
    pub switch: SwitchParams,
    /// Actions executed from each chunk before re-planning (paper: 8).
    pub n_action_steps: usize,
    /// Control steps before the runtime gives up (a timeout).
    pub max_steps: usize,
    /// Frames an invalid depth pixel keeps its last valid value.
    pub hole_fill_max_age: u32,
    /// `false` runs the alignment policy alone (the no-switch ablation).
    pub switching: bool,
    pub replay_mode: ReplayMode,
}

/// Which stage a step belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    Align,
    Replay,
}

/// Everything recorded about one control step.
#[derive(Clone, Debug, Serialize)]
pub struct StepRecord {
    pub step: usize,
    /// Seconds since the episode started, at the observation this step acted on.
    pub time: f64,
    pub stage: Stage,
    pub ee_pose: Pose,
    /// The commanded tool pose; for a joint command, the pose the step reached.
    pub commanded: Pose,
    /// The commanded joint positions, for a joint command.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub commanded_joints: Option<Vec<f64>>,
    pub target_state: Option<TargetState>,
    /// Pixel fractions of obstacle and target in the detector's index map.
    pub obstacle_fraction: f32,
    pub target_fraction: f32,
    /// `Some(entry)` on the step the switch fired.
    pub switched_to: Option<usize>,
    /// Policy time of a re-plan made on this step.
    pub inference_ms: Option<f64>,
    pub events: Vec<Event>,
    pub min_clearance_m: Option<f64>,
}

/// How an episode ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Ending {
    /// The target was touched.
    Completed,
    /// A hard violation stopped the trial.
    Violation(Violation),
    /// The environment ended the episode for another reason.
    EnvironmentDone,
    /// The replayed interaction finished without touching the target.
    ReplayExhausted,
    /// `max_steps` elapsed.
    StepLimit,
    /// The controller could not start (a reference controller without a bottleneck pose
    /// or a plan); the arm never moved.
    NotStarted(String),
}

/// The full record of one episode.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeLog {
    pub steps: Vec<StepRecord>,
    pub ending: Ending,
    /// Seconds from motion onset to the end of the episode.
    pub duration_s: f64,
    pub switch_step: Option<usize>,
    pub replay_entry: Option<usize>,
    /// Executed end-effector poses, one per observation (including the last).
    pub ee_path: Vec<Pose>,
}

impl EpisodeLog {
    pub fn collided(&self) -> bool {
        self.steps
            .iter()
            .flat_map(|s| &s.events)
            .any(|e| matches!(e, Event::ObstacleCollision { .. }))
    }

    /// The metrics view of the episode (core's [`TrialOutcome`]).
    pub fn outcome(&self, setting: &str, trial: usize) -> TrialOutcome {
        let success = self.ending == Ending::Completed;
        let violation = match &self.ending {
            Ending::Completed => None,
            Ending::Violation(v) => Some(v.name().to_string()),
            Ending::EnvironmentDone => Some("environment_done".into()),
            Ending::ReplayExhausted => Some("replay_exhausted".into()),
            Ending::StepLimit => Some(Violation::Timeout.name().to_string()),
            Ending::NotStarted(reason) => Some(reason.clone()),
        };
        let actions: Vec<Pose> = self.steps.iter().map(|s| s.commanded).collect();
        let clearance = self
            .steps
            .iter()
            .filter_map(|s| s.min_clearance_m)
            .fold(None, |m: Option<f64>, c| Some(m.map_or(c, |m| m.min(c))));
        let inference: Vec<f64> = self.steps.iter().filter_map(|s| s.inference_ms).collect();
        TrialOutcome {
            setting: setting.to_string(),
            trial,
            success,
            collision: self.collided(),
            violation,
            completion_time_s: success.then_some(self.duration_s),
            smoothness_1e4: smoothness_1e4(&self.ee_path, &actions),
            switch_step: self.switch_step,
            replay_entry: self.replay_entry,
            min_clearance_m: clearance,
            mean_inference_ms: (!inference.is_empty())
                .then(|| inference.iter().sum::<f64>() / inference.len() as f64),
            bottleneck_offset_mm: None,
            bottleneck_angle_deg: None,
            redraws: 0,
        }
    }
}

/// Why an episode could not be run at all.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("environment: {0}")]
    Environment(Box<dyn std::error::Error + Send + Sync>),
    #[error("detector: {0}")]
    Detector(Box<dyn std::error::Error + Send + Sync>),
    #[error("policy: {0}")]
    Policy(Box<dyn std::error::Error + Send + Sync>),
    #[error(transparent)]
    Core(#[from] obstadiff_core::Error),
    #[error("policy returned a chunk of {got} actions; the runtime needs at least {need}")]
    ShortChunk { got: usize, need: usize },
}

/// The closed loop, reusable across episodes.
pub struct Runtime<'a> {
    params: RuntimeParams,
    library: &'a ReplayLibrary,
}

impl<'a> Runtime<'a> {
    pub fn new(params: RuntimeParams, library: &'a ReplayLibrary) -> Self {
        Self { params, library }
    }

    /// Runs one episode of `trial` to its end.
    pub fn run_episode<E, D, P>(
        &self,
        env: &mut E,
        trial: &E::Trial,
        detector: &mut D,
        policy: &mut P,
    ) -> Result<EpisodeLog, RuntimeError>
    where
        E: Environment,
        D: Detector,
        P: Policy,
    {
        let p = &self.params;
        let n_obs = policy.n_obs_steps();
        let first = n_obs.saturating_sub(1);
        // The executed slice starts at index `first`, the current step.
        let need = first + p.n_action_steps;
        let mut switch = BottleneckSwitch::new(self.library, p.switch.clone());
        let mut perception =
            Perception::new(p.tob.clone(), p.target_state.clone(), p.hole_fill_max_age);
        let mut history = ObsHistory::new(n_obs)?;
        detector.reset();
        policy.reset();

        let mut obs = env
            .reset(trial)
            .map_err(|e| RuntimeError::Environment(Box::new(e)))?;
        let mut queue: VecDeque<Command> = VecDeque::new();
        let mut stage = Stage::Align;
        let mut log = EpisodeLog {
            steps: Vec::new(),
            ending: Ending::StepLimit,
            duration_s: 0.0,
            switch_step: None,
            replay_entry: None,
            ee_path: vec![obs.ee_pose],
        };
        for step in 0..p.max_steps {
            let dets = detector
                .detect(&obs)
                .map_err(|e| RuntimeError::Detector(Box::new(e)))?;
            let perceived = perception.process(&obs, &dets)?;
            let (obstacle_fraction, target_fraction) = label_fractions(&perceived.seg);
            let g = perceived.target_state;
            history.push(perceived.frame);

            let mut switched_to = None;
            if stage == Stage::Align
                && p.switching
                && let Some(i) = switch.step(g.as_ref())
            {
                queue = self
                    .library
                    .replay(i, &obs.ee_pose, p.replay_mode)?
                    .into_iter()
                    .map(Command::Pose)
                    .collect();
                stage = Stage::Replay;
                switched_to = Some(i);
                log.switch_step = Some(step);
                log.replay_entry = Some(i);
            }
            let mut inference_ms = None;
            if stage == Stage::Align && queue.is_empty() {
                let t0 = Instant::now();
                let chunk = policy
                    .predict(&history)
                    .map_err(|e| RuntimeError::Policy(Box::new(e)))?;
                inference_ms = Some(t0.elapsed().as_secs_f64() * 1e3);
                if chunk.len() < need {
                    return Err(RuntimeError::ShortChunk {
                        got: chunk.len(),
                        need,
                    });
                }
                queue.extend(chunk.commands(first..need));
            }
            let Some(action) = queue.pop_front() else {
                log.ending = Ending::ReplayExhausted;
                log.duration_s = obs.time;
                return Ok(log);
            };
            let res = env
                .command(&action)
                .map_err(|e| RuntimeError::Environment(Box::new(e)))?;
            let (commanded, commanded_joints) = match action {
                Command::Pose(pose) => (pose, None),
                Command::Joints(q) => (res.observation.ee_pose, Some(q)),
            };
            log.steps.push(StepRecord {
                step,
                time: obs.time,
                stage,
                ee_pose: obs.ee_pose,
                commanded,
                commanded_joints,
                target_state: g,
                obstacle_fraction,
                target_fraction,
                switched_to,
                inference_ms,
                events: res.events.clone(),
                min_clearance_m: res.min_clearance_m,
            });
            obs = res.observation;
            log.ee_path.push(obs.ee_pose);
            log.duration_s = obs.time;
            if let Some(ending) = ending_of(&res.events) {
                log.ending = ending;
                return Ok(log);
            }
            if res.done {
                log.ending = Ending::EnvironmentDone;
                return Ok(log);
            }
        }
        Ok(log)
    }
}

/// The observation pipeline shared by the runtime and the training data: temporal hole
/// filling of the depth, the index map from the detections, the TOB tensor at the
/// policy resolution and the target state.
pub struct Perception {
    tob: TobParams,
    target_state: TargetStateParams,
    filler: DepthHoleFiller,
}

/// What [`Perception::process`] makes of one observation.
pub struct Perceived {
    pub seg: obstadiff_core::IndexMap,
    pub target_state: Option<TargetState>,
    pub frame: PolicyFrame,
}

impl Perception {
    pub fn new(tob: TobParams, target_state: TargetStateParams, hole_fill_max_age: u32) -> Self {
        Self {
            tob,
            target_state,
            filler: DepthHoleFiller::new(hole_fill_max_age),
        }
    }

    /// Forgets the depth history (start of an episode).
    pub fn reset(&mut self) {
        self.filler.reset();
    }

    pub fn process(
        &mut self,
        obs: &Observation,
        dets: &Detections,
    ) -> obstadiff_core::Result<Perceived> {
        let mut depth = obs.depth.clone();
        self.filler.fill(&mut depth)?;
        let (w, h) = obs.rgb.dimensions();
        let seg = dets.index_map(w, h)?;
        let tob = build_tob(&seg, &depth, &self.tob)?;
        let target_box = dets.target.as_ref().map(|t| t.bbox);
        // The target depth reads the sensor's own pixels: a hole filled from an earlier
        // frame may hold the leaf that stood there, which would make the fruit look close.
        let target_state = labelled_target_state(
            &obs.depth,
            target_box.as_ref(),
            Some(&seg),
            &self.target_state,
        )?;
        Ok(Perceived {
            seg,
            target_state,
            frame: PolicyFrame {
                rgb: obs.rgb.clone(),
                depth,
                tob,
                ee_pose: obs.ee_pose,
                joints: obs.joints.clone(),
            },
        })
    }
}

/// The ending implied by a step's events: a violation wins over a touch.
fn ending_of(events: &[Event]) -> Option<Ending> {
    if let Some(reason) = events.iter().find_map(|e| match e {
        Event::Violation { reason } => Some(*reason),
        _ => None,
    }) {
        return Some(Ending::Violation(reason));
    }
    events
        .iter()
        .any(|e| matches!(e, Event::TargetTouched))
        .then_some(Ending::Completed)
}

fn label_fractions(seg: &obstadiff_core::IndexMap) -> (f32, f32) {
    let n = seg.as_raw().len().max(1) as f32;
    let count = |l| seg.as_raw().iter().filter(|&&v| v == l).count() as f32 / n;
    (
        count(obstadiff_core::frame::label::OBSTACLE),
        count(obstadiff_core::frame::label::TARGET),
    )
}

#[cfg(test)]
mod tests;
