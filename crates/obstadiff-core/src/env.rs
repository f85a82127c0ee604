//! The robot's world as the runtime sees it: a simulator and a real robot are both an
//! [`Environment`], a learned or simulated detector is a [`Detector`].

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::detection::Detections;
use crate::frame::{BBox, DepthImage, IndexMap, RgbImage};
use crate::pose::Pose;
use crate::{Error, Result};

/// The evaluation settings of §4.1, plus the training configurations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Setting {
    /// Target-pose generalisation (20 trials).
    Tpg,
    /// Obstacle-layout generalisation (21 trials).
    Olg,
    /// Target-appearance generalisation (20 trials).
    Tag,
    /// Scenes used for demonstrations.
    Train,
}

impl Setting {
    /// The three evaluation settings in Table 1's order.
    pub const EVAL: [Setting; 3] = [Setting::Tpg, Setting::Olg, Setting::Tag];

    pub fn name(&self) -> &'static str {
        match self {
            Setting::Tpg => "tpg",
            Setting::Olg => "olg",
            Setting::Tag => "tag",
            Setting::Train => "train",
        }
    }
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Setting {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "tpg" => Ok(Setting::Tpg),
            "olg" => Ok(Setting::Olg),
            "tag" => Ok(Setting::Tag),
            "train" => Ok(Setting::Train),
            other => Err(Error::InvalidValue(format!(
                "unknown setting {other:?}; expected tpg, olg, tag or train"
            ))),
        }
    }
}

/// A trial's name, written `setting:index` (`tpg:0` … `tpg:19`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct TrialId {
    pub setting: Setting,
    pub index: usize,
}

impl fmt::Display for TrialId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.setting, self.index)
    }
}

impl FromStr for TrialId {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let (setting, index) = s.split_once(':').ok_or_else(|| {
            Error::InvalidValue(format!(
                "trial {s:?} must be written setting:index, e.g. olg:4"
            ))
        })?;
        let index = index
            .parse()
            .map_err(|_| Error::InvalidValue(format!("trial index in {s:?} is not a number")))?;
        Ok(TrialId {
            setting: setting.parse()?,
            index,
        })
    }
}

/// One frame from the eye-in-hand camera and the robot state at that moment.
#[derive(Clone, Debug)]
pub struct Observation {
    pub rgb: RgbImage,
    /// Aligned to `rgb`, millimetres, 0 = invalid.
    pub depth: DepthImage,
    /// Ground-truth index map, where the environment knows it (simulation).
    pub seg: Option<IndexMap>,
    /// Ground-truth target box, where the environment knows it.
    pub target_box: Option<BBox>,
    /// Measured end-effector pose.
    pub ee_pose: Pose,
    /// Measured joint positions, radians, in the arm's joint order; empty where the
    /// environment does not report them.
    pub joints: Vec<f64>,
    /// Seconds since the episode started.
    pub time: f64,
}

/// Why a trial is stopped as a failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Violation {
    /// Penetrated an obstacle deeper than the allowed threshold.
    Penetration,
    /// Struck a plant stem.
    StemStrike,
    /// Left the allowed workspace.
    Workspace,
    /// Reached a joint limit.
    JointLimit,
    /// Ran out of time.
    Timeout,
}

impl Violation {
    pub fn name(&self) -> &'static str {
        match self {
            Violation::Penetration => "penetration",
            Violation::StemStrike => "stem_strike",
            Violation::Workspace => "workspace",
            Violation::JointLimit => "joint_limit",
            Violation::Timeout => "timeout",
        }
    }
}

/// Something that happened during one control step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Event {
    /// A robot part touched an obstacle.
    ObstacleCollision { part: String, depth_m: f64 },
    /// The end-effector tip touched the target: the task is complete.
    TargetTouched,
    /// A hard violation: the trial fails.
    Violation { reason: Violation },
    /// The commanded pose could not be reached; the arm held its pose.
    Unreachable,
}

/// What [`Environment::step`] returns.
#[derive(Clone, Debug)]
pub struct StepResult {
    pub observation: Observation,
    pub events: Vec<Event>,
    /// The episode is over (completed or failed).
    pub done: bool,
    /// Smallest robot–obstacle distance this step, metres, if measured.
    pub min_clearance_m: Option<f64>,
}

/// What one control step commands.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    /// A tool pose, reached through the environment's inverse kinematics.
    Pose(Pose),
    /// Joint positions in the arm's joint order, radians (a joint-space policy's action).
    Joints(Vec<f64>),
}

/// A world the runtime can act in: a simulated greenhouse or a real robot.
pub trait Environment {
    /// What names and rebuilds one episode (a simulated scene, a real-robot session).
    type Trial;
    type Error: std::error::Error + Send + Sync + 'static;

    /// Starts an episode and returns its first observation, at the home pose.
    fn reset(&mut self, trial: &Self::Trial) -> std::result::Result<Observation, Self::Error>;

    /// Commands one end-effector pose for one control step.
    fn step(&mut self, action: &Pose) -> std::result::Result<StepResult, Self::Error>;

    /// Commands joint positions for one control step; a command of the wrong length or
    /// with a value that is not finite is an error.
    fn step_joints(&mut self, joints: &[f64]) -> std::result::Result<StepResult, Self::Error>;

    /// Runs one [`Command`].
    fn command(&mut self, command: &Command) -> std::result::Result<StepResult, Self::Error> {
        match command {
            Command::Pose(pose) => self.step(pose),
            Command::Joints(joints) => self.step_joints(joints),
        }
    }

    /// Control rate in Hz (10 in the paper's setup).
    fn control_rate_hz(&self) -> f64;
}

/// Turns a frame into target and obstacle regions (YOLO-World + MobileSAM on the robot,
/// ground truth through an error model in simulation).
pub trait Detector {
    type Error: std::error::Error + Send + Sync + 'static;

    fn detect(&mut self, observation: &Observation)
    -> std::result::Result<Detections, Self::Error>;

    /// Called at the start of every episode (trackers keep state).
    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trial_ids_round_trip() {
        let id: TrialId = "olg:4".parse().unwrap();
        assert_eq!(
            id,
            TrialId {
                setting: Setting::Olg,
                index: 4
            }
        );
        assert_eq!(id.to_string(), "olg:4");
        assert!("olg".parse::<TrialId>().is_err());
        assert!("xyz:1".parse::<TrialId>().is_err());
        assert!("tpg:-1".parse::<TrialId>().is_err());
    }
}
