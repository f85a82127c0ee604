//! The Sawyer 7-DoF arm: forward kinematics, geometric Jacobian, damped-least-squares
//! IK with restarts, and the capsules used for contacts.
//!
//! Kinematics from Rethink Robotics' `sawyer_description/urdf/sawyer_base.urdf.xacro`
//! (intera 5.x): joint origins `xyz` / `rpy` (URDF fixed-axis roll-pitch-yaw, i.e.
//! `R = Rz(yaw)·Ry(pitch)·Rx(roll)`), every joint revolute about its local z:
//!
//! | joint | xyz (m)                 | rpy (rad)                    | limits (rad)        | vel (rad/s) |
//! |-------|-------------------------|------------------------------|---------------------|-------------|
//! | j0    | 0 0 0.08                | 0 0 0                        | ±3.0503             | 1.74        |
//! | j1    | 0.081 0.05 0.237        | −π/2 π/2 0                   | −3.8095 … 2.2736    | 1.328       |
//! | j2    | 0 −0.14 0.1425          | π/2 0 0                      | ±3.0426             | 1.957       |
//! | j3    | 0 −0.042 0.26           | −π/2 0 0                     | ±3.0439             | 1.957       |
//! | j4    | 0 −0.125 −0.1265        | π/2 0 0                      | ±2.9761             | 3.485       |
//! | j5    | 0 0.031 0.275           | −π/2 0 0                     | ±2.9761             | 3.485       |
//! | j6    | 0 −0.11 0.1053          | −π/2 −0.17453 3.1416         | ±4.7124             | 4.545       |
//! | hand  | 0 0 0.0245              | 0 0 π/2                      | (fixed)             |             |
//!
//! The tool tip (the end-effector pose of this crate) lies [`GRIPPER_LENGTH`] along the
//! hand's z axis. The world frame is Sawyer's `base` frame.

use std::f64::consts::FRAC_PI_2;

use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector6};
use obstadiff_core::Pose;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::geometry::V3;

pub const DOF: usize = 7;
/// Joint angles, radians, j0 … j6.
pub type Joints = [f64; DOF];

/// The largest single-joint difference `max_i |a_i − b_i|` (radians): how far apart two
/// configurations are for jump checks and path-dependence comparisons.
pub fn joint_gap(a: &Joints, b: &Joints) -> f64 {
    (0..DOF).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
}

/// Distance from the hand flange to the gripper tip along the hand's z, metres.
pub const GRIPPER_LENGTH: f64 = 0.15;

/// Per joint: origin xyz, origin rpy, lower limit, upper limit, velocity limit.
type JointRow = ([f64; 3], [f64; 3], f64, f64, f64);

// The URDF writes 3.1416 for j6's yaw, not π; kept as published.
#[allow(clippy::approx_constant)]
const JOINTS: [JointRow; DOF] = [
    ([0.0, 0.0, 0.08], [0.0, 0.0, 0.0], -3.0503, 3.0503, 1.74),
    (
        [0.081, 0.05, 0.237],
        [-FRAC_PI_2, FRAC_PI_2, 0.0],
        -3.8095,
        2.2736,
        1.328,
    ),
    (
        [0.0, -0.14, 0.1425],
        [FRAC_PI_2, 0.0, 0.0],
        -3.0426,
        3.0426,
        1.957,
    ),
    (
        [0.0, -0.042, 0.26],
        [-FRAC_PI_2, 0.0, 0.0],
        -3.0439,
        3.0439,
        1.957,
    ),
    (
        [0.0, -0.125, -0.1265],
        [FRAC_PI_2, 0.0, 0.0],
        -2.9761,
        2.9761,
        3.485,
    ),
    (
        [0.0, 0.031, 0.275],
        [-FRAC_PI_2, 0.0, 0.0],
        -2.9761,
        2.9761,
        3.485,
    ),
    (
        [0.0, -0.11, 0.1053],
        [-FRAC_PI_2, -0.17453, 3.1416],
        -4.7124,
        4.7124,
        4.545,
    ),
];

/// Seed of the home configuration: which of the home pose's IK solutions the arm starts
/// in. The tool pose alone leaves the branch (shoulder, elbow, wrist flips) and the
/// elbow's swivel open, and the branch decides what the arm can reach without jumping
/// through a joint limit. The former home, the solution nearest to intera's "neutral"
/// configuration `[0, −1.18, 0, 2.18, 0, 0.57, 3.3161]` that keeps the arm behind the
/// aisle, has j0 and j1 near their limits and reaches only 519 of the 880 bottleneck
/// candidates of 10 training scenes along straight tool paths. This seed was
/// chosen, among the distinct solutions from 400 random seeds whose joints all stay behind
/// x = 0.40 m (the aisle) and clear of their limits, as the one reaching the most
/// (877/880); `cargo run --release -p obstadiff-sim --example home_reach` reproduces the
/// search. Joint margins to the limits ≥ 0.68 rad.
const HOME_SEED: Joints = [0.31, 0.67, 1.72, -2.36, 0.57, 2.02, 0.5];

/// Home pose of the tool tip: 0.36 m in front of the base, 0.16 m up, pointing forward
/// and 10° down at the plants, tool x (the camera's image "down") towards the floor.
pub fn home_pose() -> Pose {
    let pitch = 10f64.to_radians();
    let z = V3::new(pitch.cos(), 0.0, -pitch.sin());
    let x = V3::new(-pitch.sin(), 0.0, -pitch.cos());
    let y = z.cross(&x);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    Pose::new(V3::new(0.36, 0.0, 0.16), UnitQuaternion::from_matrix(&m))
}

/// One robot part as a capsule (segment + radius) for contact queries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Capsule {
    pub name: &'static str,
    pub a: V3,
    pub b: V3,
    pub radius: f64,
}

/// World positions and axes of every joint, the hand flange and the tool tip.
#[derive(Clone, Copy, Debug)]
pub struct ArmFrames {
    pub joint_origin: [V3; DOF],
    pub joint_axis: [V3; DOF],
    pub hand: Isometry3<f64>,
    pub tip: Isometry3<f64>,
}

impl ArmFrames {
    pub fn tip_pose(&self) -> Pose {
        Pose::new(self.tip.translation.vector, self.tip.rotation)
    }

    /// The robot's collision capsules: links l0–l6, gripper and the D455 body.
    pub fn capsules(&self) -> [Capsule; 9] {
        let p = &self.joint_origin;
        let hand = self.hand.translation.vector;
        let [gripper, camera] = tool_capsules(&self.tip_pose());
        let c = |name, a, b, radius| Capsule { name, a, b, radius };
        [
            c("l0", V3::zeros(), p[1], 0.08),
            c("l1", p[1], p[2], 0.075),
            c("l2", p[2], p[3], 0.065),
            c("l3", p[3], p[4], 0.06),
            c("l4", p[4], p[5], 0.055),
            c("l5", p[5], p[6], 0.05),
            c("l6", p[6], hand, 0.045),
            c("gripper", hand, gripper.b, gripper.radius),
            camera,
        ]
    }
}

/// The parts carried by the tool at tool-tip pose `tip`: the gripper (from
/// [`GRIPPER_LENGTH`] behind the tip, i.e. the flange, to the tip) and the D455 body.
/// Use them to test an end-effector pose without solving IK.
pub fn tool_capsules(tip: &Pose) -> [Capsule; 2] {
    let z = tip.rotation * V3::z();
    let cam = tip
        .compose(&crate::render::camera::camera_in_tool())
        .position;
    // The D455 body (124 × 29 × 26 mm) spans the camera's x axis = −tool y.
    let across = tip.rotation * V3::y() * 0.047;
    [
        Capsule {
            name: "gripper",
            a: tip.position - z * GRIPPER_LENGTH,
            b: tip.position - z * 0.012,
            radius: 0.012,
        },
        Capsule {
            name: "camera",
            a: cam - across,
            b: cam + across,
            radius: 0.015,
        },
    ]
}

/// Why an IK solve gave up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkFailure {
    /// Best residual position error reached, metres.
    pub position_error: f64,
    /// Best residual orientation error reached, radians.
    pub rotation_error: f64,
}

/// The posture term's gain of the measurements in [`Sawyer::ik`]: about seven iterations per
/// solve settle the posture to [`IkParams::posture_tolerance`] along a 1 cm path.
pub const POSTURE_GAIN: f64 = 0.5;

/// Settings of the damped-least-squares solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkParams {
    /// Damping λ of `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`.
    pub damping: f64,
    /// Iterations per attempt.
    pub iterations: usize,
    /// Attempts after the first (perturbed seeds, then random configurations).
    pub restarts: usize,
    pub position_tolerance: f64,
    pub rotation_tolerance: f64,
    /// Metres of position error per radian of rotation error in the task-space error.
    pub rotation_weight: f64,
    /// Gain `k` of the null-space posture term `(I − J⁺J)·k·(q_pref − q)` added to every
    /// step, `q_pref` = [`Sawyer::home`]; 0 disables it. Off by default (measured: it makes
    /// the joints path-independent but the expert and policy rows worse; see
    /// [`Sawyer::ik`]); [`POSTURE_GAIN`] is the gain it was measured with.
    pub posture_gain: f64,
    /// With the posture term on, a descent ends only when its whole step (task and
    /// posture) is below this many radians, so the redundant joint has settled too.
    pub posture_tolerance: f64,
}

impl Default for IkParams {
    fn default() -> Self {
        IkParams {
            damping: 0.02,
            iterations: 60,
            restarts: 24,
            position_tolerance: 5e-4,
            rotation_tolerance: 5e-3,
            rotation_weight: 0.3,
            posture_gain: 0.0,
            posture_tolerance: 1e-4,
        }
    }
}

/// The arm model.
#[derive(Clone, Debug)]
pub struct Sawyer {
    origins: [Isometry3<f64>; DOF],
    hand: Isometry3<f64>,
    tool: Isometry3<f64>,
    pub lower: Joints,
    pub upper: Joints,
    /// URDF velocity limits, rad/s.
    pub velocity: Joints,
    home: Joints,
}

/// A joint closer than this to a limit counts as "at the limit", radians.
pub const JOINT_LIMIT_TOLERANCE: f64 = 1e-3;

fn iso(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

impl Default for Sawyer {
    fn default() -> Self {
        Self::new()
    }
}

impl Sawyer {
    pub fn new() -> Self {
        let mut s = Sawyer {
            origins: JOINTS.map(|j| iso(j.0, j.1)),
            hand: iso([0.0, 0.0, 0.0245], [0.0, 0.0, FRAC_PI_2]),
            tool: iso([0.0, 0.0, GRIPPER_LENGTH], [0.0, 0.0, 0.0]),
            lower: JOINTS.map(|j| j.2),
            upper: JOINTS.map(|j| j.3),
            velocity: JOINTS.map(|j| j.4),
            home: HOME_SEED,
        };
        // Home: the IK solution of the home pose on the branch of [`HOME_SEED`] (the first
        // one the descent reaches, without the posture term: home is its reference).
        let params = IkParams {
            restarts: 0,
            posture_gain: 0.0,
            ..IkParams::default()
        };
        if let Ok(q) = s.ik(&home_pose(), &HOME_SEED, &params) {
            s.home = q;
        }
        s
    }

    /// The home configuration (tool at [`home_pose`], camera looking at the plants); also
    /// the preferred posture of the IK's null-space term.
    pub fn home(&self) -> Joints {
        self.home
    }

    pub fn fk(&self, q: &Joints) -> ArmFrames {
        let mut t = Isometry3::identity();
        let mut joint_origin = [V3::zeros(); DOF];
        let mut joint_axis = [V3::zeros(); DOF];
        for i in 0..DOF {
            t *= self.origins[i];
            t *= UnitQuaternion::from_axis_angle(&V3::z_axis(), q[i]);
            joint_origin[i] = t.translation.vector;
            joint_axis[i] = t.rotation * V3::z();
        }
        let hand = t * self.hand;
        ArmFrames {
            joint_origin,
            joint_axis,
            hand,
            tip: hand * self.tool,
        }
    }

    /// Pose of the tool tip.
    pub fn tip_pose(&self, q: &Joints) -> Pose {
        self.fk(q).tip_pose()
    }

    /// Pose of the camera's optical frame.
    pub fn camera_pose(&self, q: &Joints) -> Pose {
        self.tip_pose(q)
            .compose(&crate::render::camera::camera_in_tool())
    }

    /// Whether a joint is within [`JOINT_LIMIT_TOLERANCE`] of a limit.
    pub fn at_limit(&self, q: &Joints) -> bool {
        self.limit_clearance(q) < JOINT_LIMIT_TOLERANCE
    }

    /// How far the joint nearest to one of its limits is from it, radians.
    pub fn limit_clearance(&self, q: &Joints) -> f64 {
        (0..DOF)
            .map(|i| (q[i] - self.lower[i]).min(self.upper[i] - q[i]))
            .fold(f64::INFINITY, f64::min)
    }

    fn clamp(&self, q: &mut Joints) {
        for ((qi, lo), hi) in q.iter_mut().zip(&self.lower).zip(&self.upper) {
            *qi = qi.clamp(*lo, *hi);
        }
    }

    /// Solves for joints reaching `target` (tool tip), starting from `seed` (normally the
    /// current joints, so consecutive solutions stay on one branch). Converged solutions
    /// away from the joint limits are preferred over ones pinned at a limit.
    ///
    /// Redundancy: the arm has seven joints for a six-dimensional pose, so every pose has a
    /// one-parameter family of solutions (the elbow's swivel). Plain damped least squares
    /// stops at the first solution it meets from the seed, so the joints at a pose depend
    /// on the path taken to it: the arm reached a bottleneck pose with other elbow and wrist
    /// joints than the bottleneck search checked from a straight path, and its links struck
    /// stems on the approach the search had found free. With
    /// [`IkParams::posture_gain`] `k > 0` every step adds the posture term
    /// `(I − J⁺J)·k·(q_pref − q)` (`q_pref` = [`Sawyer::home`], `J⁺` the damped
    /// pseudo-inverse), which moves the joints along the self-motion towards home without
    /// moving the tool, and the descent runs until that motion has settled too: the
    /// solution is the nearest point to home of the pose's self-motion (locally, on the
    /// seed's branch), a function of the pose rather than of the path. Deterministic.
    ///
    /// Why it is off by default (quick preset, [`POSTURE_GAIN`], `obstadiff eval`, 61
    /// trials): with it on, 40 instead of 45 trials have a bottleneck (the approach from the
    /// home-nearest elbow is free less often than from the straight-path one); the expert
    /// row falls from TSR 70.49 % / OCR 8.20 % to 60.66 % / 11.48 %, and the 10-epoch
    /// ObstaDiff checkpoint (same binary otherwise) from 18.03 % / 83.61 % to 9.84 % /
    /// 88.52 % (11.48–18.03 % / 88.52 % with the preferred posture swivelled ±0.5 rad along
    /// home's self-motion). It also takes about three times the iterations per solve.
    /// It does what it is for — at 35 of the policy's 41 colliding switches the joints
    /// were within 0.11 rad of the straight-from-home solution of the same pose, against
    /// up to 3 rad without it — but the policy's collisions come from where it switches
    /// (4–13 cm before the bottleneck, off its axis) and from contacts before the switch,
    /// not from the elbow.
    pub fn ik(&self, target: &Pose, seed: &Joints, params: &IkParams) -> Result<Joints, IkFailure> {
        let mut best_err = (f64::INFINITY, f64::INFINITY);
        let mut pinned: Option<Joints> = None;
        let mut rng = ChaCha8Rng::seed_from_u64(0x1c_5eed);
        for attempt in 0..=params.restarts {
            let mut q = *seed;
            if attempt > 0 {
                // First perturb the seed with growing spread, then try random configurations.
                let spread = 0.25 * attempt as f64;
                for i in 0..DOF {
                    q[i] = if attempt <= params.restarts / 2 {
                        seed[i] + rng.random_range(-spread..spread)
                    } else {
                        rng.random_range(self.lower[i]..self.upper[i])
                    };
                }
                self.clamp(&mut q);
            }
            match self.dls(target, q, params) {
                Ok(q) if !self.at_limit(&q) => return Ok(q),
                Ok(q) => pinned = pinned.or(Some(q)),
                Err(e) => {
                    if e.0 + params.rotation_weight * e.1
                        < best_err.0 + params.rotation_weight * best_err.1
                    {
                        best_err = e;
                    }
                }
            }
        }
        pinned.ok_or(IkFailure {
            position_error: best_err.0,
            rotation_error: best_err.1,
        })
    }

    /// One descent from `q`: plain damped least squares to the first solution, then, when
    /// `p.posture_gain > 0`, a second descent with the null-space pull from it (see
    /// [`Sawyer::ik`]). The plain solution stands where the second one fails or ends at a
    /// joint limit, so the posture term never costs a solution: reaching the pose first
    /// and settling the posture after keeps the solver's reach that of plain DLS.
    fn dls(&self, target: &Pose, q: Joints, p: &IkParams) -> Result<Joints, (f64, f64)> {
        let plain = self.descend(target, q, p, false)?;
        if p.posture_gain <= 0.0 {
            return Ok(plain);
        }
        match self.descend(target, plain, p, true) {
            Ok(settled) if !self.at_limit(&settled) => Ok(settled),
            _ => Ok(plain),
        }
    }

    /// The joint motion the second descent projects onto the self-motion: towards home
    /// ([`IkParams::posture_gain`]).
    fn null_pull(&self, q: &Joints, p: &IkParams) -> SVector<f64, DOF> {
        SVector::<f64, DOF>::from_fn(|i, _| p.posture_gain * (self.home[i] - q[i]))
    }

    /// Damped-least-squares iterations from `q` (with the null-space pull if `settle`)
    /// until the pose is within tolerance (and, if `settle`, the whole step settled).
    fn descend(
        &self,
        target: &Pose,
        mut q: Joints,
        p: &IkParams,
        settle: bool,
    ) -> Result<Joints, (f64, f64)> {
        let mut err = (f64::INFINITY, f64::INFINITY);
        for _ in 0..p.iterations {
            let f = self.fk(&q);
            let tip = f.tip.translation.vector;
            let ep = target.position - tip;
            let er = (target.rotation * f.tip.rotation.inverse()).scaled_axis();
            err = (ep.norm(), er.norm());
            let reached = err.0 < p.position_tolerance && err.1 < p.rotation_tolerance;
            if reached && !settle {
                return Ok(q);
            }
            let mut j = SMatrix::<f64, 6, DOF>::zeros();
            for i in 0..DOF {
                let z = f.joint_axis[i];
                let v = z.cross(&(tip - f.joint_origin[i]));
                for r in 0..3 {
                    j[(r, i)] = v[r];
                    j[(r + 3, i)] = z[r] * p.rotation_weight;
                }
            }
            let e = Vector6::new(
                ep.x,
                ep.y,
                ep.z,
                er.x * p.rotation_weight,
                er.y * p.rotation_weight,
                er.z * p.rotation_weight,
            );
            let a: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (p.damping * p.damping);
            let Some(chol) = a.cholesky() else {
                return Err(err);
            };
            let mut dq = j.transpose() * chol.solve(&e);
            if settle {
                // The exact projector `I − Jᵀ(JJᵀ)⁻¹J`: the damped one would leak the pull
                // into the task and leave the descent's fixed point off the target (by
                // ≈ λ²/σ·k·|q_pref − q|, millimetres). Skipped where J is singular.
                if let Some(exact) = (j * j.transpose()).cholesky() {
                    let r = self.null_pull(&q, p);
                    dq += r - j.transpose() * exact.solve(&(j * r));
                }
                if reached && dq.amax() < p.posture_tolerance {
                    return Ok(q);
                }
            }
            let scale = (0.4 / dq.amax()).min(1.0);
            for i in 0..DOF {
                q[i] += dq[i] * scale;
            }
            self.clamp(&mut q);
        }
        let f = self.fk(&q);
        let ep = (target.position - f.tip.translation.vector).norm();
        let er = (target.rotation * f.tip.rotation.inverse()).angle();
        if ep < p.position_tolerance && er < p.rotation_tolerance {
            Ok(q)
        } else {
            Err(err)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_configuration_matches_the_urdf_reach() {
        let s = Sawyer::new();
        let f = s.fk(&[0.0; DOF]);
        // At zero the Sawyer arm stretches forward along base x at shoulder height.
        let tip = f.tip.translation.vector;
        assert!(tip.x > 1.0 && tip.x < 1.3, "{tip}");
        assert!(tip.z > 0.2 && tip.z < 0.45, "{tip}");
    }

    #[test]
    fn home_reaches_the_home_pose() {
        let s = Sawyer::new();
        let p = s.tip_pose(&s.home());
        assert!(p.distance(&home_pose()) < 1e-3);
        assert!(p.angle_to(&home_pose()) < 1e-2);
        assert!(!s.at_limit(&s.home()));
        // Every joint behind the aisle in front of the plants.
        assert!(s.fk(&s.home()).joint_origin.iter().all(|o| o.x <= 0.40));
        // The camera looks forward and down towards the bench.
        let cam = s.camera_pose(&s.home());
        let view = cam.rotation * V3::z();
        assert!(view.x > 0.9 && view.z < 0.0, "{view}");
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let s = Sawyer::new();
        let q = [0.3, -0.8, 0.2, 1.6, -0.4, 0.9, 2.0];
        let f = s.fk(&q);
        for i in 0..DOF {
            let mut q2 = q;
            q2[i] += 1e-6;
            let dp = (s.fk(&q2).tip.translation.vector - f.tip.translation.vector) / 1e-6;
            let v = f.joint_axis[i].cross(&(f.tip.translation.vector - f.joint_origin[i]));
            assert!((dp - v).norm() < 1e-4, "joint {i}");
        }
    }

    /// Solves the tip poses of 200 random joint vectors (inside 90 % of the limits) from
    /// home; asserts every solution is within 1 mm / 0.01 rad and that ≥ 99 % are solved.
    fn solves_99_percent_of_reachable_poses(s: &Sawyer, params: &IkParams) {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let n = 200;
        let mut ok = 0;
        for _ in 0..n {
            let q: Joints =
                std::array::from_fn(|i| rng.random_range(s.lower[i] * 0.9..s.upper[i] * 0.9));
            let target = s.tip_pose(&q);
            if let Ok(sol) = s.ik(&target, &s.home(), params) {
                let p = s.tip_pose(&sol);
                assert!(p.distance(&target) < 1e-3 && p.angle_to(&target) < 1e-2);
                ok += 1;
            }
        }
        assert!(ok * 100 >= 99 * n, "{ok}/{n}");
    }

    #[test]
    fn ik_reaches_at_least_99_percent_of_reachable_poses() {
        solves_99_percent_of_reachable_poses(&Sawyer::new(), &IkParams::default());
    }

    /// Joints after following straight tool paths through `waypoints` from home in 1 cm
    /// substeps, each solve seeded by the previous one (as the environment and the
    /// bottleneck search do); none may jump more than 0.2 rad.
    fn follow(s: &Sawyer, waypoints: &[Pose], p: &IkParams) -> Joints {
        let mut q = s.home();
        let mut from = s.tip_pose(&q);
        for to in waypoints {
            let n = ((from.distance(to) + 0.2 * from.angle_to(to)) / 0.01).ceil() as usize;
            for k in 1..=n {
                let next = s
                    .ik(&from.interpolate(to, k as f64 / n as f64), &q, p)
                    .unwrap();
                assert!(joint_gap(&next, &q) < 0.2);
                q = next;
            }
            from = *to;
        }
        q
    }

    #[test]
    fn with_the_posture_term_the_joints_depend_on_the_pose_not_the_path() {
        let s = Sawyer::new();
        let home = home_pose();
        let target = Pose::new(home.position + V3::new(0.25, 0.1, 0.05), home.rotation);
        let turn = UnitQuaternion::from_euler_angles(0.5, 0.2, 0.6) * home.rotation;
        let detours = [
            Pose::new(home.position + V3::new(0.0, 0.3, 0.2), turn),
            Pose::new(home.position + V3::new(0.1, -0.3, -0.1), turn),
        ];
        let spread = |p: &IkParams| {
            let direct = follow(&s, &[target], p);
            detours
                .iter()
                .map(|d| {
                    let q = follow(&s, &[*d, target], p);
                    assert!(s.tip_pose(&q).distance(&target) < 1e-3);
                    joint_gap(&q, &direct)
                })
                .fold(0.0, f64::max)
        };
        let plain = spread(&IkParams::default());
        let posture = spread(&IkParams {
            posture_gain: POSTURE_GAIN,
            ..IkParams::default()
        });
        // Plain DLS ends on elbows ≈ 1.2 rad apart; the posture term on one solution.
        assert!(plain > 0.5, "plain DLS: {plain} rad");
        assert!(posture < 0.01, "with the posture term: {posture} rad");
    }

    #[test]
    fn with_the_posture_term_home_stays_home_and_every_reachable_pose_is_solved() {
        let s = Sawyer::new();
        let params = IkParams {
            posture_gain: POSTURE_GAIN,
            ..IkParams::default()
        };
        let q = s.ik(&home_pose(), &s.home(), &params).unwrap();
        assert!((0..DOF).all(|i| (q[i] - s.home()[i]).abs() < 1e-3));
        solves_99_percent_of_reachable_poses(&s, &params);
    }
}
