//! The simulated greenhouse as an [`Environment`]: the arm tracks commanded tool poses at
//! the control rate under velocity and acceleration limits, contacts are checked along
//! each step's motion, and every step returns a fresh eye-in-hand observation.

use obstadiff_core::Pose;
use obstadiff_core::env::{Environment, Event, Observation, StepResult, TrialId, Violation};

use crate::SimError;
use crate::arm::{DOF, IkParams, Joints, Sawyer, joint_gap};
use crate::config::SimConfig;
use crate::contact::{self, Contacts};
use crate::noise::splitmix64;
use crate::render::camera::{DepthSensor, Intrinsics};
use crate::render::{Frame, render};
use crate::scene::{Role, Scene};
use crate::trials::Trial;
use crate::world::World;

/// Largest joint-space step between two contact checks, radians (≈ 1 cm at 1 m lever).
const SUBSTEP_RAD: f64 = 0.01;

/// The simulated greenhouse with its Sawyer arm and wrist camera.
#[derive(Clone, Debug)]
pub struct GreenhouseEnv {
    config: SimConfig,
    arm: Sawyer,
    ik: IkParams,
    intrinsics: Intrinsics,
    sensor: DepthSensor,
    episode: Option<Episode>,
}

#[derive(Clone, Debug)]
struct Episode {
    trial: TrialId,
    world: World,
    q: Joints,
    qd: Joints,
    time: f64,
    frame: u64,
    noise_seed: u64,
    done: bool,
}

impl GreenhouseEnv {
    pub fn new(config: SimConfig) -> Result<Self, SimError> {
        config.validate()?;
        Ok(GreenhouseEnv {
            intrinsics: Intrinsics::d455_at(config.image_width, config.image_height),
            sensor: DepthSensor::from_config(&config),
            ik: IkParams::default(),
            config,
            arm: Sawyer::new(),
            episode: None,
        })
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn arm(&self) -> &Sawyer {
        &self.arm
    }

    /// The settings of the IK that turns tool commands into joint goals.
    pub fn ik_params(&self) -> &IkParams {
        &self.ik
    }

    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }

    /// The current episode's world (scene, fruit, distance queries).
    pub fn world(&self) -> Option<&World> {
        self.episode.as_ref().map(|e| &e.world)
    }

    /// The current episode's trial.
    pub fn trial(&self) -> Option<TrialId> {
        self.episode.as_ref().map(|e| e.trial)
    }

    /// Current joint angles.
    pub fn joints(&self) -> Option<Joints> {
        self.episode.as_ref().map(|e| e.q)
    }

    /// Renders the observation the camera would give with the arm at `q` (the episode's
    /// state is unchanged; the depth noise is that of the current frame).
    pub fn observe_at(&self, q: &Joints) -> Result<Observation, SimError> {
        let ep = self.episode.as_ref().ok_or(SimError::NoEpisode)?;
        Ok(observation(
            &ep.world,
            &self.arm,
            q,
            &self.intrinsics,
            &self.sensor,
            splitmix64(ep.noise_seed ^ ep.frame),
            ep.time,
        ))
    }

    /// Starts an episode at home in a given scene (e.g. one loaded from its JSON, or
    /// edited); [`Environment::reset`] is this with the trial's own scene.
    pub fn reset_with_scene(
        &mut self,
        trial: TrialId,
        scene: Scene,
    ) -> Result<Observation, SimError> {
        let noise_seed = splitmix64(scene.spec.scene_seed ^ 0xde97);
        self.episode = Some(Episode {
            trial,
            world: World::new(scene),
            q: self.arm.home(),
            qd: [0.0; DOF],
            time: 0.0,
            frame: 0,
            noise_seed,
            done: false,
        });
        self.observe()
    }

    fn observe(&self) -> Result<Observation, SimError> {
        let q = self.joints().ok_or(SimError::NoEpisode)?;
        self.observe_at(&q)
    }

    /// One joint update under the velocity and acceleration limits towards `goal`.
    fn advance(&self, q: &Joints, qd: &Joints, goal: &Joints) -> (Joints, Joints) {
        let dt = 1.0 / self.config.control_rate_hz;
        let a = self.config.joint_accel_rad_s2;
        // Desired velocity: reach the goal this step, scaled down *uniformly* (so the
        // joints stay synchronised and the tool follows the commanded path) to respect
        // every joint's velocity limit and its ability to brake before the goal.
        let mut s: f64 = 1.0;
        for i in 0..DOF {
            let delta = goal[i] - q[i];
            let v = delta.abs() / dt;
            if v > 1e-12 {
                let vmax = self.arm.velocity[i] * self.config.joint_velocity_scale;
                let v_brake = (2.0 * a * delta.abs()).sqrt();
                s = s.min(vmax.min(v_brake.max(a * dt)) / v);
            }
        }
        // Acceleration limit: scale the velocity change uniformly too.
        let dv: Joints = std::array::from_fn(|i| s * (goal[i] - q[i]) / dt - qd[i]);
        let k = dv
            .iter()
            .map(|d| {
                if d.abs() > 1e-12 {
                    (a * dt / d.abs()).min(1.0)
                } else {
                    1.0
                }
            })
            .fold(1.0, f64::min);
        let mut q_new = *q;
        let mut v_new = *qd;
        for i in 0..DOF {
            let delta = goal[i] - q[i];
            let mut v = qd[i] + k * dv[i];
            let mut next = q[i] + v * dt;
            if (goal[i] - next) * delta < 0.0 {
                next = goal[i];
                v = 0.0;
            }
            q_new[i] = next.clamp(self.arm.lower[i], self.arm.upper[i]);
            v_new[i] = v;
        }
        (q_new, v_new)
    }
}

/// The observation of `world` seen from the wrist camera with the arm at `q`.
pub fn observation(
    world: &World,
    arm: &Sawyer,
    q: &Joints,
    intrinsics: &Intrinsics,
    sensor: &DepthSensor,
    noise_key: u64,
    time: f64,
) -> Observation {
    let Frame {
        rgb,
        depth,
        seg,
        target_box,
    } = render(world, &arm.camera_pose(q), intrinsics, sensor, noise_key);
    Observation {
        rgb,
        depth,
        seg: Some(seg),
        target_box,
        ee_pose: arm.tip_pose(q),
        joints: q.to_vec(),
        time,
    }
}

impl Environment for GreenhouseEnv {
    type Trial = Trial;
    type Error = SimError;

    fn reset(&mut self, trial: &Trial) -> Result<Observation, SimError> {
        self.reset_with_scene(trial.id, trial.scene())
    }

    fn step(&mut self, action: &Pose) -> Result<StepResult, SimError> {
        let q = self.running()?.q;
        match self.arm.ik(action, &q, &self.ik) {
            Ok(goal) => self.step_to(&goal, Vec::new()),
            Err(_) => self.step_to(&q, vec![Event::Unreachable]),
        }
    }

    /// Moves towards the joint goal, clamped to the joint limits, without the IK.
    fn step_joints(&mut self, joints: &[f64]) -> Result<StepResult, SimError> {
        self.running()?;
        let goal: Joints = joints.try_into().map_err(|_| {
            SimError::JointCommand(format!(
                "of {} values; the arm has {DOF} joints",
                joints.len()
            ))
        })?;
        if let Some(i) = goal.iter().position(|v| !v.is_finite()) {
            return Err(SimError::JointCommand(format!(
                "{joints:?}: joint {i} is not finite"
            )));
        }
        let goal = std::array::from_fn(|i| goal[i].clamp(self.arm.lower[i], self.arm.upper[i]));
        self.step_to(&goal, Vec::new())
    }

    fn control_rate_hz(&self) -> f64 {
        self.config.control_rate_hz
    }
}

impl GreenhouseEnv {
    /// The running episode; an error before the first reset or after its end.
    fn running(&self) -> Result<&Episode, SimError> {
        let ep = self.episode.as_ref().ok_or(SimError::NoEpisode)?;
        if ep.done {
            return Err(SimError::EpisodeOver(ep.trial));
        }
        Ok(ep)
    }

    /// One control step towards the joint goal: the motion under the limits, its contacts
    /// in joint-space substeps, and the step's events after `events`.
    fn step_to(&mut self, goal: &Joints, mut events: Vec<Event>) -> Result<StepResult, SimError> {
        let ep = self.running()?;
        let (q, qd) = (ep.q, ep.qd);
        let (mut q_new, mut qd_new) = self.advance(&q, &qd, goal);

        // Contacts along the motion, in joint-space substeps.
        let c = &self.config;
        let span = joint_gap(&q_new, &q);
        let n = ((span / SUBSTEP_RAD).ceil() as usize).clamp(1, 50);
        let mut worst: Vec<contact::PartContact> = Vec::new();
        let mut min_clearance = c.clearance_cap_m;
        let mut touched = false;
        for k in 1..=n {
            let t = k as f64 / n as f64;
            let qk: Joints = std::array::from_fn(|i| q[i] + (q_new[i] - q[i]) * t);
            let frames = self.arm.fk(&qk);
            let tip = frames.tip.translation.vector;
            let Contacts {
                contacts,
                min_clearance: mc,
                target_touched,
            } = contact::check(
                &ep.world,
                &frames.capsules(),
                &tip,
                c.clearance_cap_m,
                c.touch_distance_m,
            );
            min_clearance = min_clearance.min(mc);
            for pc in contacts {
                match worst
                    .iter_mut()
                    .find(|w| w.part == pc.part && w.role == pc.role)
                {
                    Some(w) => w.depth = w.depth.max(pc.depth),
                    None => worst.push(pc),
                }
            }
            if target_touched {
                touched = true;
                q_new = qk;
                qd_new = [0.0; DOF];
                break;
            }
        }
        let mut parts: Vec<(&'static str, f64)> = Vec::new();
        let mut violation = None;
        for w in &worst {
            match parts.iter_mut().find(|p| p.0 == w.part) {
                Some(p) => p.1 = p.1.max(w.depth),
                None => parts.push((w.part, w.depth)),
            }
            let v = match w.role {
                Role::Foliage if w.depth > c.penetration_limit_m => Some(Violation::Penetration),
                Role::Stem if w.depth > c.stem_strike_limit_m => Some(Violation::StemStrike),
                Role::Rigid if w.depth > c.stem_strike_limit_m => Some(Violation::Penetration),
                _ => None,
            };
            violation = violation.or(v);
        }
        for (part, depth_m) in parts {
            events.push(Event::ObstacleCollision {
                part: part.to_string(),
                depth_m,
            });
        }
        if touched {
            events.push(Event::TargetTouched);
        }
        let tip = self.arm.tip_pose(&q_new).position;
        if (0..3).any(|i| tip[i] < c.workspace_min[i] || tip[i] > c.workspace_max[i]) {
            violation = violation.or(Some(Violation::Workspace));
        }
        if self.arm.at_limit(&q_new) {
            violation = violation.or(Some(Violation::JointLimit));
        }
        let time = ep.time + 1.0 / c.control_rate_hz;
        if violation.is_none() && !touched && time >= c.episode_timeout_s - 1e-9 {
            violation = Some(Violation::Timeout);
        }
        if let Some(reason) = violation {
            events.push(Event::Violation { reason });
        }
        let done = touched || violation.is_some();

        let ep = self.episode.as_mut().ok_or(SimError::NoEpisode)?;
        ep.q = q_new;
        ep.qd = qd_new;
        ep.time = time;
        ep.frame += 1;
        ep.done = done;
        Ok(StepResult {
            observation: self.observe()?,
            events,
            done,
            min_clearance_m: Some(min_clearance),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::tool_capsules;
    use crate::geometry::{Shape, V3};
    use crate::scene::{Appearance, Primitive, Texture};
    use nalgebra::UnitQuaternion;
    use obstadiff_core::frame::label;

    fn small() -> SimConfig {
        SimConfig {
            image_width: 32,
            image_height: 24,
            ..SimConfig::default()
        }
    }

    /// Tool poses on the straight line from `a` to `b` at 1 cm spacing, orientation `r`.
    fn line(a: V3, b: V3, r: UnitQuaternion<f64>) -> Vec<Pose> {
        let n = ((b - a).norm() / 0.01).ceil() as usize;
        (0..=n)
            .map(|k| Pose::new(a + (b - a) * (k as f64 / n as f64), r))
            .collect()
    }

    fn hits_obstacles(world: &World, path: &[Pose]) -> bool {
        path.iter().any(|p| {
            !contact::check(world, &tool_capsules(p), &p.position, 0.05, 0.0)
                .contacts
                .is_empty()
        })
    }

    #[test]
    fn straight_path_through_a_leaf_collides_and_a_clear_path_does_not() {
        let trial = crate::trials::trial("tpg:0".parse().unwrap(), 1).unwrap();
        let mut scene = trial.scene();
        // Keep only a single leaf facing the robot at x = 0.6, 0.2 m above the base.
        scene.primitives = vec![Primitive {
            shape: Shape::Leaf {
                base: V3::new(0.6, 0.0, 0.12),
                rotation: UnitQuaternion::from_euler_angles(0.0, -std::f64::consts::FRAC_PI_2, 0.0),
                length: 0.15,
                width: 0.09,
                teeth: 6,
                tooth_depth: 0.15,
                asymmetry: 0.0,
            },
            label: label::OBSTACLE,
            role: Role::Foliage,
            appearance: Appearance {
                color: [0.1, 0.3, 0.1],
                texture: Texture::Plain,
            },
            object: 0,
        }];
        let world = World::new(scene);
        let r = crate::arm::home_pose().rotation;
        let through = line(V3::new(0.4, 0.0, 0.2), V3::new(0.8, 0.0, 0.2), r);
        let beside = line(V3::new(0.4, 0.2, 0.2), V3::new(0.8, 0.2, 0.2), r);
        assert!(hits_obstacles(&world, &through));
        assert!(!hits_obstacles(&world, &beside));
    }

    #[test]
    fn home_is_clear_of_every_scene() {
        let arm = Sawyer::new();
        let parts = arm.fk(&arm.home()).capsules();
        for setting in obstadiff_core::env::Setting::EVAL
            .into_iter()
            .chain([obstadiff_core::env::Setting::Train])
        {
            for t in crate::trials::trials(setting, SimConfig::default().greenhouse_seed) {
                let world = World::new(t.scene());
                let c = contact::clearance(&world, &parts, 0.05);
                assert!(c > 0.01, "{}: clearance {c}", t.id);
            }
        }
    }

    #[test]
    fn straight_line_from_home_hits_foliage_in_most_layouts() {
        let cfg = SimConfig::default();
        let home = crate::arm::home_pose();
        let mut hit = 0;
        let mut total = 0;
        for setting in [
            obstadiff_core::env::Setting::Train,
            obstadiff_core::env::Setting::Tpg,
            obstadiff_core::env::Setting::Olg,
            obstadiff_core::env::Setting::Tag,
        ] {
            for t in crate::trials::trials(setting, cfg.greenhouse_seed) {
                let world = World::new(t.scene());
                let fruit = world.fruit().pose.position;
                let towards = (fruit - home.position).normalize();
                let stop = fruit - towards * (world.fruit().radii[0] + 0.005);
                total += 1;
                if hits_obstacles(&world, &line(home.position, stop, home.rotation)) {
                    hit += 1;
                }
            }
        }
        let fraction = hit as f64 / total as f64;
        println!("straight approach from home hits foliage in {hit}/{total} = {fraction:.2}");
        assert!(fraction > 0.5, "{hit}/{total}");
    }

    #[test]
    fn tracks_commands_holds_on_unreachable_and_times_out() {
        let mut env = GreenhouseEnv::new(SimConfig {
            episode_timeout_s: 1.0,
            ..small()
        })
        .unwrap();
        assert!(matches!(
            env.step(&Pose::IDENTITY),
            Err(SimError::NoEpisode)
        ));
        let trial = crate::trials::trial("olg:0".parse().unwrap(), 3).unwrap();
        let obs = env.reset(&trial).unwrap();
        assert_eq!(obs.rgb.dimensions(), (32, 24));
        let home = obs.ee_pose;
        assert!(home.distance(&crate::arm::home_pose()) < 1e-3);
        // A small move back and up: reachable and free.
        let mut goal = home;
        goal.position += V3::new(-0.02, 0.0, 0.02);
        let r = env.step(&goal).unwrap();
        assert!(r.events.is_empty(), "{:?}", r.events);
        assert!(!r.done);
        let moved = r.observation.ee_pose;
        assert!(
            moved.distance(&home) > 1e-3,
            "the arm moves towards the goal"
        );
        // Far outside the reach: reported, and the arm holds (decelerating from its speed).
        let r = env.step(&Pose::from_position(3.0, 0.0, 0.0)).unwrap();
        assert!(r.events.contains(&Event::Unreachable));
        assert!(r.observation.ee_pose.distance(&moved) < 0.02);
        let mut last = r;
        for _ in 0..20 {
            if last.done {
                break;
            }
            last = env.step(&goal).unwrap();
        }
        assert!(last.done);
        assert!(last.events.contains(&Event::Violation {
            reason: Violation::Timeout
        }));
        assert!(matches!(env.step(&goal), Err(SimError::EpisodeOver(_))));
    }

    #[test]
    fn joint_commands_move_the_joints_without_the_ik_and_bad_ones_are_errors() {
        let mut env = GreenhouseEnv::new(small()).unwrap();
        let trial = crate::trials::trial("olg:0".parse().unwrap(), 3).unwrap();
        env.reset(&trial).unwrap();
        let home = env.joints().unwrap();
        // The elbow alone: a motion of the null space that a tool command could not ask for.
        let mut goal = home;
        goal[2] += 0.05;
        let mut last = None;
        for _ in 0..10 {
            last = Some(env.step_joints(&goal).unwrap());
        }
        let q = env.joints().unwrap();
        assert!(joint_gap(&q, &goal) < 1e-6, "{q:?} vs {goal:?}");
        let reached = last.unwrap().observation;
        assert_eq!(reached.joints, q.to_vec());
        assert!(reached.ee_pose.distance(&env.arm().tip_pose(&goal)) < 1e-9);
        // The same through `command`.
        let r = env
            .command(&obstadiff_core::env::Command::Joints(home.to_vec()))
            .unwrap();
        assert!(
            joint_gap(&env.joints().unwrap(), &q) > 1e-3,
            "{:?}",
            r.events
        );
        for bad in [vec![0.0; DOF - 1], {
            let mut v = home.to_vec();
            v[4] = f64::NAN;
            v
        }] {
            assert!(matches!(
                env.step_joints(&bad),
                Err(SimError::JointCommand(_))
            ));
        }
    }

    #[test]
    fn driving_into_the_fruit_completes_the_task() {
        let mut env = GreenhouseEnv::new(small()).unwrap();
        let trial = crate::trials::trial("olg:3".parse().unwrap(), 3).unwrap();
        // Only the fruit: nothing in the way.
        let mut scene = trial.scene();
        scene.primitives.retain(|p| p.role == Role::Target);
        env.reset_with_scene(trial.id, scene).unwrap();
        let fruit = env.world().unwrap().fruit().pose.position;
        let home = env.arm().tip_pose(&env.arm().home());
        // Teleport-free approach: command poses along the line, 1 cm per step.
        let mut done = false;
        let mut events = Vec::new();
        for p in line(home.position, fruit, home.rotation) {
            let r = env.step(&p).unwrap();
            println!(
                "{:?} {:?}",
                r.observation.ee_pose.position.as_slice(),
                r.events
            );
            events.extend(r.events);
            if r.done {
                done = true;
                break;
            }
        }
        assert!(done, "{events:?}");
        assert_eq!(events, vec![Event::TargetTouched]);
    }
}
