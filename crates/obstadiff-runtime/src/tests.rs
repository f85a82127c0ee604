//! The runtime against a tiny kinematic world whose every number is known by hand.

use std::convert::Infallible;

use nalgebra::{UnitQuaternion, Vector3};
use obstadiff_core::detection::Detection;
use obstadiff_core::env::StepResult;
use obstadiff_core::policy::ActionChunk;
use obstadiff_core::{BBox, DepthImage, ReplayEntry, RgbImage};

use super::*;

const W: u32 = 64;
const H: u32 = 48;

/// The end effector goes exactly where it is told. The camera looks along world +x at a
/// target 0.5 m ahead; its box is always centred, its depth is the remaining distance.
struct PointWorld {
    ee: Pose,
    time: f64,
}

fn home() -> Pose {
    Pose::new(
        Vector3::zeros(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    )
}

impl PointWorld {
    fn observe(&self) -> Observation {
        let depth_mm = ((0.5 - self.ee.position.x) * 1000.0).round().max(1.0) as u16;
        let target_box = BBox::new(28.0, 20.0, 36.0, 28.0);
        let depth = DepthImage::from_fn(W, H, |x, y| {
            let inside = (28..36).contains(&x) && (20..28).contains(&y);
            image::Luma([if inside { depth_mm } else { 2000 }])
        });
        Observation {
            rgb: RgbImage::new(W, H),
            depth,
            seg: None,
            target_box: Some(target_box),
            ee_pose: self.ee,
            joints: Vec::new(),
            time: self.time,
        }
    }
}

impl Environment for PointWorld {
    type Trial = ();
    type Error = Infallible;

    fn reset(&mut self, _: &()) -> Result<Observation, Infallible> {
        self.ee = home();
        self.time = 0.0;
        Ok(self.observe())
    }

    fn step(&mut self, action: &Pose) -> Result<StepResult, Infallible> {
        self.ee = *action;
        self.advance()
    }

    /// The world's three "joints" are the tool's position.
    fn step_joints(&mut self, joints: &[f64]) -> Result<StepResult, Infallible> {
        assert_eq!(joints.len(), 3);
        self.ee.position = Vector3::new(joints[0], joints[1], joints[2]);
        self.advance()
    }

    fn control_rate_hz(&self) -> f64 {
        10.0
    }
}

impl PointWorld {
    fn advance(&mut self) -> Result<StepResult, Infallible> {
        self.time += 0.1;
        let touched = (self.ee.position - Vector3::new(0.5, 0.0, 0.0)).norm() < 0.01;
        let events = if touched {
            vec![Event::TargetTouched]
        } else {
            vec![]
        };
        Ok(StepResult {
            observation: self.observe(),
            events,
            done: touched,
            min_clearance_m: Some(0.02),
        })
    }
}

struct TruthDetector;

impl Detector for TruthDetector {
    type Error = Infallible;
    fn detect(&mut self, obs: &Observation) -> Result<Detections, Infallible> {
        Ok(Detections {
            target: obs.target_box.map(Detection::from_box),
            obstacles: vec![],
        })
    }
}

/// Predicts `horizon` poses 1 cm apart along world +x from the oldest observation (as
/// the point world's joints where `joint_space`), and counts its calls.
struct Creep {
    calls: usize,
    joint_space: bool,
    horizon: usize,
}

impl Creep {
    fn new(joint_space: bool) -> Self {
        Creep {
            calls: 0,
            joint_space,
            horizon: 16,
        }
    }
}

impl Policy for Creep {
    type Error = Infallible;
    fn n_obs_steps(&self) -> usize {
        2
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn predict_batch(&mut self, hs: &[&ObsHistory]) -> Result<Vec<ActionChunk>, Infallible> {
        self.calls += 1;
        Ok(hs
            .iter()
            .map(|h| {
                let base = h.latest().unwrap().ee_pose;
                // Index 1 is the current step: one centimetre ahead of it.
                let poses: Vec<Pose> = (0..self.horizon)
                    .map(|i| base.compose(&Pose::from_position(0.0, -0.01 * i as f64, 0.0)))
                    .collect();
                if self.joint_space {
                    ActionChunk::of_joints(
                        poses
                            .iter()
                            .map(|p| p.position.iter().copied().collect())
                            .collect(),
                    )
                } else {
                    ActionChunk::of_poses(poses)
                }
            })
            .collect())
    }
}

fn params(switching: bool, max_steps: usize) -> RuntimeParams {
    RuntimeParams {
        tob: TobParams {
            height: 12,
            width: 16,
            depth_scale_mm: 1000.0,
        },
        target_state: TargetStateParams::default(),
        switch: SwitchParams {
            image_width: f64::from(W),
            image_height: f64::from(H),
            ..SwitchParams::default()
        },
        n_action_steps: 8,
        max_steps,
        hole_fill_max_age: 0,
        switching,
        replay_mode: ReplayMode::Relative,
    }
}

fn library() -> ReplayLibrary {
    // Ready once the target is within 305 mm; then three 10 cm steps along the tool's −y,
    // which for the home orientation (90° about z) is world +x.
    ReplayLibrary::new(vec![ReplayEntry {
        g0: TargetState {
            u: 32.0,
            v: 24.0,
            d: 300.0,
        },
        actions: (1..=3)
            .map(|k| Pose::from_position(0.0, -0.1 * k as f64, 0.0))
            .collect(),
    }])
}

/// One episode in a fresh world from home.
fn episode(rt: &Runtime<'_>, policy: &mut Creep) -> EpisodeLog {
    let mut world = PointWorld {
        ee: home(),
        time: 0.0,
    };
    rt.run_episode(&mut world, &(), &mut TruthDetector, policy)
        .unwrap()
}

#[test]
fn executes_eight_actions_of_each_chunk() {
    let lib = ReplayLibrary::default();
    let rt = Runtime::new(params(false, 20), &lib);
    let mut policy = Creep::new(false);
    let log = episode(&rt, &mut policy);
    assert_eq!(log.ending, Ending::StepLimit);
    assert_eq!(log.steps.len(), 20);
    // Re-plans at steps 0, 8 and 16 only.
    assert_eq!(policy.calls, 3);
    let planned: Vec<usize> = log
        .steps
        .iter()
        .filter(|s| s.inference_ms.is_some())
        .map(|s| s.step)
        .collect();
    assert_eq!(planned, vec![0, 8, 16]);
    // Every executed action is one centimetre ahead: chunk index 1 onwards.
    for s in &log.steps {
        assert!((s.commanded.position.x - s.ee_pose.position.x - 0.01).abs() < 1e-9);
    }
    assert_eq!(log.ee_path.len(), 21);
}

#[test]
fn a_chunk_shorter_than_the_executed_slice_is_refused() {
    let lib = ReplayLibrary::default();
    // T_o = 2: the slice runs from index 1 for 8 actions, so a chunk needs 9.
    let mut policy = Creep {
        horizon: 2,
        ..Creep::new(false)
    };
    let mut world = PointWorld {
        ee: home(),
        time: 0.0,
    };
    let err = Runtime::new(params(false, 5), &lib)
        .run_episode(&mut world, &(), &mut TruthDetector, &mut policy)
        .unwrap_err();
    assert!(
        matches!(err, RuntimeError::ShortChunk { got: 2, need: 9 }),
        "{err}"
    );
}

#[test]
fn switches_at_first_step_the_rule_holds_and_replays_relative_to_current_pose() {
    let lib = library();
    let rt = Runtime::new(params(true, 100), &lib);
    let mut policy = Creep::new(false);
    let log = episode(&rt, &mut policy);
    // Depth at step k is 500 − 10k mm; 310 at k = 19 (> 305), 300 at k = 20.
    assert_eq!(log.switch_step, Some(20));
    assert_eq!(log.replay_entry, Some(0));
    let s20 = &log.steps[20];
    assert_eq!((s20.stage, s20.switched_to), (Stage::Replay, Some(0)));
    assert!(
        log.steps[..20]
            .iter()
            .all(|s| s.stage == Stage::Align && s.switched_to.is_none())
    );
    // The replay starts from the pose at the switch, x = 0.2, and adds 0.1 m of world x per step.
    let at_switch = s20.ee_pose;
    for (k, s) in log.steps[20..].iter().enumerate() {
        let expected = at_switch.position + Vector3::new(0.1 * (k + 1) as f64, 0.0, 0.0);
        assert!((s.commanded.position - expected).norm() < 1e-9, "step {k}");
        assert!(s.commanded.angle_to(&at_switch) < 1e-12);
    }
    assert_eq!(log.steps.len(), 23);
    assert_eq!(log.ending, Ending::Completed);
    // The policy is not asked again after the switch: plans at 0, 8, 16.
    assert_eq!(policy.calls, 3);

    let out = log.outcome("tpg", 3);
    assert!(out.success && !out.collision && out.violation.is_none());
    assert!((out.completion_time_s.unwrap() - 2.3).abs() < 1e-9);
    assert_eq!((out.switch_step, out.replay_entry), (Some(20), Some(0)));
    assert_eq!(out.min_clearance_m, Some(0.02));
    assert!(out.mean_inference_ms.is_some() && out.smoothness_1e4.is_some());
}

#[test]
fn exhausted_replay_and_no_switch_end_as_failures() {
    // A replay that stops short of the target.
    let short = ReplayLibrary::new(vec![ReplayEntry {
        actions: vec![Pose::IDENTITY],
        ..library().entries()[0].clone()
    }]);
    let rt = Runtime::new(params(true, 100), &short);
    let log = episode(&rt, &mut Creep::new(false));
    assert_eq!(log.ending, Ending::ReplayExhausted);
    assert_eq!(
        log.outcome("olg", 0).violation.as_deref(),
        Some("replay_exhausted")
    );

    // Without switching, 30 steps of 1 cm never reach the target 0.5 m away: a timeout.
    let lib = library();
    let rt = Runtime::new(params(false, 30), &lib);
    let log = episode(&rt, &mut Creep::new(false));
    assert_eq!(log.switch_step, None);
    let out = log.outcome("tpg", 1);
    assert!(!out.success);
    assert_eq!(out.violation.as_deref(), Some("timeout"));
}

#[test]
fn joint_chunks_are_executed_as_joint_commands_and_the_replay_as_poses() {
    let lib = library();
    let rt = Runtime::new(params(true, 100), &lib);
    let mut policy = Creep::new(true);
    let log = episode(&rt, &mut policy);
    // The same motion as the pose chunks': the switch at step 20, plans at 0, 8 and 16.
    assert_eq!((log.switch_step, policy.calls), (Some(20), 3));
    assert_eq!(log.ending, Ending::Completed);
    for s in &log.steps[..20] {
        let q = s.commanded_joints.as_ref().expect("a joint command");
        assert!((q[0] - s.ee_pose.position.x - 0.01).abs() < 1e-9);
        // The pose a joint command reached.
        assert!((s.commanded.position.x - q[0]).abs() < 1e-12);
    }
    assert!(log.steps[20..].iter().all(|s| s.commanded_joints.is_none()));
}
