//! The expert's motion planner: RRT in end-effector space with whole-arm contact checks,
//! random shortcutting and corner smoothing.
//!
//! The environment takes tool poses and solves IK from the *current* joints every step,
//! so the joint path it executes is a function of the tool path alone. The planner
//! therefore works on tool poses and finds each pose's joints the same way: by following
//! the path in [`PlannerParams::check_step`] substeps, each IK solve seeded by the previous
//! joints ([`follow`]). Every substep's arm must stay [`PlannerParams::margin`] away from
//! every obstacle (the obstacles inflated by the margin), must not jump in joint space, and
//! must keep off the joint limits. A tree edge is valid only as part of the path from the
//! root, so the planner grows one tree from home (goal-biased RRT; a backward tree would
//! need joints the forward path cannot promise).

use obstadiff_core::Pose;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use crate::arm::{IkParams, Joints, Sawyer, joint_gap};
use crate::contact;
use crate::geometry::V3;
use crate::world::World;

/// Settings of the planner.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerParams {
    /// Clearance every robot part keeps from every obstacle along the path, metres.
    pub margin: f64,
    /// Clearance kept where the tool is farther than `wide_margin_beyond_m` from the goal
    /// (a teacher keeps well clear of the plants until the last centimetres into the
    /// gap), metres; [`plan`] falls back to `margin` everywhere if no path keeps it. Equal
    /// to `margin` = one clearance for the whole path.
    pub wide_margin: f64,
    pub wide_margin_beyond_m: f64,
    /// Longest tree edge, metres of [`pose_distance`].
    pub step: f64,
    /// Longest substep between two IK solves and contact checks, metres.
    pub check_step: f64,
    /// Metres per radian of rotation in [`pose_distance`].
    pub rotation_weight: f64,
    /// Largest joint change between two substeps, radians (a larger one is an IK branch
    /// switch the environment would not follow smoothly).
    pub max_joint_jump: f64,
    /// Tree extensions before giving up.
    pub max_iterations: usize,
    /// Probability of steering towards the goal instead of a random sample.
    pub goal_bias: f64,
    /// Distance of the entry pose behind the goal along the goal's tool z, metres.
    pub entry_m: f64,
    /// Random shortcut attempts on the found path.
    pub shortcut_attempts: usize,
    /// Passes of corner smoothing (moving average of positions on the densified path).
    pub smoothing_passes: usize,
    /// Sampling box of tool positions, metres (min, max corners).
    pub sample_min: [f64; 3],
    pub sample_max: [f64; 3],
}

impl Default for PlannerParams {
    fn default() -> Self {
        PlannerParams {
            margin: 0.012,
            wide_margin: 0.012,
            wide_margin_beyond_m: 0.10,
            step: 0.06,
            check_step: 0.005,
            rotation_weight: 0.2,
            max_joint_jump: 0.2,
            max_iterations: 3000,
            goal_bias: 0.2,
            entry_m: 0.06,
            shortcut_attempts: 40,
            smoothing_passes: 6,
            sample_min: [0.25, -0.45, -0.10],
            sample_max: [0.80, 0.45, 0.55],
        }
    }
}

/// Distance between tool poses: position distance plus weighted rotation angle.
pub fn pose_distance(a: &Pose, b: &Pose, rotation_weight: f64) -> f64 {
    a.distance(b) + rotation_weight * a.angle_to(b)
}

/// The first of the poses nearest to `to` in [`pose_distance`], and that distance.
///
/// The scan over the tree is the planner's largest cost outside the contact checks (the
/// rotation angle is an `atan2`), so a pose whose position distance alone is no shorter
/// than the best so far is skipped: its full distance cannot be shorter either, so the
/// result is the same as taking the minimum of every distance.
fn nearest<'a>(
    poses: impl Iterator<Item = &'a Pose>,
    to: &Pose,
    rotation_weight: f64,
) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (i, pose) in poses.enumerate() {
        let position = pose.distance(to);
        if best.is_some_and(|(_, b)| position >= b) {
            continue;
        }
        let d = pose_distance(pose, to, rotation_weight);
        if best.is_none_or(|(_, b)| d < b) {
            best = Some((i, d));
        }
    }
    best
}

/// A collision-checked tool path with the joints the environment will reach on it.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedPath {
    /// Dense tool poses (at most `check_step` apart), first = start, last = goal.
    pub poses: Vec<Pose>,
    /// Joints at each pose, found by following the path from the start joints.
    pub joints: Vec<Joints>,
    /// Smallest clearance of the arm along the path, metres.
    pub min_clearance: f64,
}

impl PlannedPath {
    /// Length in metres of [`pose_distance`].
    pub fn length(&self, rotation_weight: f64) -> f64 {
        self.poses
            .windows(2)
            .map(|w| pose_distance(&w[0], &w[1], rotation_weight))
            .sum()
    }
}

/// Collision and IK checks along tool paths in one world.
#[derive(Clone, Copy)]
pub struct Checker<'a> {
    pub world: &'a World,
    pub arm: &'a Sawyer,
    pub ik: IkParams,
    pub params: &'a PlannerParams,
    /// Where the path keeps [`PlannerParams::wide_margin`]: farther than
    /// `wide_margin_beyond_m` from this tool position; `None` = `margin` everywhere.
    /// [`plan`] sets it to the goal.
    pub wide_from: Option<V3>,
}

impl Checker<'_> {
    /// Clearance the arm must keep with the tool at `pose`.
    fn margin_at(&self, pose: &Pose) -> f64 {
        let p = self.params;
        match self.wide_from {
            Some(g) if (pose.position - g).norm() > p.wide_margin_beyond_m => p.wide_margin,
            _ => p.margin,
        }
    }

    /// Clearance of the arm at `q` (capped at twice the margin), `None` if below `margin`.
    fn clear(&self, q: &Joints, margin: f64) -> Option<f64> {
        let reach = 2.0 * self.params.margin.max(self.params.wide_margin);
        let c = contact::clearance(self.world, &self.arm.fk(q).capsules(), reach);
        (c >= margin).then_some(c)
    }

    /// Follows the straight tool path `from → to` from joints `q`, pushing every substep's
    /// pose and joints; `None` where a substep is unreachable, jumps, hits a limit or comes
    /// closer than the margin to an obstacle.
    pub fn follow(
        &self,
        q: &Joints,
        from: &Pose,
        to: &Pose,
        out: &mut Vec<(Pose, Joints, f64)>,
    ) -> Option<Joints> {
        let p = self.params;
        let n = (pose_distance(from, to, p.rotation_weight) / p.check_step)
            .ceil()
            .max(1.0) as usize;
        let mut q = *q;
        for k in 1..=n {
            let pose = from.interpolate(to, k as f64 / n as f64);
            let next = self.arm.ik(&pose, &q, &self.ik).ok()?;
            let jump = joint_gap(&next, &q);
            if jump > p.max_joint_jump || self.arm.at_limit(&next) {
                return None;
            }
            let c = self.clear(&next, self.margin_at(&pose))?;
            q = next;
            out.push((pose, q, c));
        }
        Some(q)
    }

    /// Follows a whole waypoint path from `q0`; the dense path, or `None` if any part fails.
    pub fn follow_path(&self, q0: &Joints, waypoints: &[Pose]) -> Option<PlannedPath> {
        let first = waypoints.first()?;
        // The start is where the arm is; only the motion from it must keep the margin.
        let c0 = contact::clearance(
            self.world,
            &self.arm.fk(q0).capsules(),
            2.0 * self.params.margin,
        );
        let mut dense = vec![(*first, *q0, c0)];
        let mut q = *q0;
        for w in waypoints.windows(2) {
            q = self.follow(&q, &w[0], &w[1], &mut dense)?;
        }
        Some(PlannedPath {
            min_clearance: dense.iter().map(|d| d.2).fold(f64::INFINITY, f64::min),
            poses: dense.iter().map(|d| d.0).collect(),
            joints: dense.iter().map(|d| d.1).collect(),
        })
    }
}

struct Node {
    pose: Pose,
    joints: Joints,
    parent: usize,
}

/// Plans a tool path from the arm at `q0` (tool at `start`) to `goal`: RRT, then
/// shortcutting, then smoothing; `None` if no path is found within the iteration budget.
///
/// The RRT first aims at the goal's *entry pose*, the goal backed off
/// [`PlannerParams::entry_m`] along its tool z, and the path ends with the straight slide
/// from there into the goal: a goal in a narrow gap of the foliage (the bottleneck, whose
/// camera looks through the gap along tool z) is hard to hit from a random tree node but
/// easy to enter along its axis. If that fails (also with half the entry distance), the RRT
/// aims at the goal itself. Where [`PlannerParams::wide_margin`] exceeds the margin, the path
/// first has to keep it away from the goal; without such a path, the margin is enough.
pub fn plan(
    checker: &Checker<'_>,
    q0: &Joints,
    start: &Pose,
    goal: &Pose,
    rng: &mut ChaCha8Rng,
) -> Option<PlannedPath> {
    let p = checker.params;
    let wide = Checker {
        wide_from: Some(goal.position),
        ..*checker
    };
    if p.wide_margin > p.margin
        && let Some(path) = plan_in(&wide, q0, start, goal, rng)
    {
        return Some(path);
    }
    plan_in(checker, q0, start, goal, rng)
}

fn plan_in(
    checker: &Checker<'_>,
    q0: &Joints,
    start: &Pose,
    goal: &Pose,
    rng: &mut ChaCha8Rng,
) -> Option<PlannedPath> {
    // The slide from the entry into the goal is kept as it is: shortcutting or smoothing
    // it would turn the tool while it enters the gap, and the switch to the replayed
    // interaction fires on this slide (a few cm before the goal, where the target depth
    // first meets the library's; see `obstadiff_core::switching`), so the tool must
    // already look along the goal's axis there. Where the arm cannot slide the full entry
    // distance (an obstacle near the arm behind the goal), half of it is tried.
    for fraction in [1.0, 0.5] {
        let entry = Pose::new(
            goal.position - goal.rotation * V3::z() * (fraction * checker.params.entry_m),
            goal.rotation,
        );
        let approach = rrt(checker, q0, start, &entry, rng).filter(|w| {
            let mut full = w.clone();
            full.push(*goal);
            checker.follow_path(q0, &full).is_some()
        });
        if let Some(approach) = approach {
            return shortcut_and_smooth(checker, q0, approach, &[*goal], rng);
        }
    }
    let direct = rrt(checker, q0, start, goal, rng)?;
    shortcut_and_smooth(checker, q0, direct, &[], rng)
}

/// Shortcuts and smooths `waypoints`, then appends `tail` unchanged; keeps the smoothest
/// variant whose whole path (tail included) is valid.
fn shortcut_and_smooth(
    checker: &Checker<'_>,
    q0: &Joints,
    waypoints: Vec<Pose>,
    tail: &[Pose],
    rng: &mut ChaCha8Rng,
) -> Option<PlannedPath> {
    let with_tail = |mut w: Vec<Pose>| {
        w.extend_from_slice(tail);
        w
    };
    let waypoints = shortcut(checker, q0, waypoints, tail, rng);
    let rough = checker.follow_path(q0, &waypoints)?;
    for passes in (1..=checker.params.smoothing_passes).rev().step_by(2) {
        let smooth = smooth_positions(&rough.poses, passes);
        if let Some(path) = checker.follow_path(q0, &with_tail(smooth)) {
            return Some(path);
        }
    }
    checker.follow_path(q0, &with_tail(rough.poses))
}

fn rrt(
    checker: &Checker<'_>,
    q0: &Joints,
    start: &Pose,
    goal: &Pose,
    rng: &mut ChaCha8Rng,
) -> Option<Vec<Pose>> {
    let p = checker.params;
    let w = p.rotation_weight;
    let mut nodes = vec![Node {
        pose: *start,
        joints: *q0,
        parent: 0,
    }];
    let mut scratch = Vec::new();
    for _ in 0..p.max_iterations {
        let towards_goal = rng.random_range(0.0..1.0) < p.goal_bias;
        let sample = if towards_goal {
            *goal
        } else {
            random_pose(start, goal, p, rng)
        };
        let Some((nearest, d)) = nearest(nodes.iter().map(|n| &n.pose), &sample, w) else {
            break; // unreachable: the tree always holds the root
        };
        let from = nodes[nearest].pose;
        let reaches = d <= p.step;
        let to = if reaches {
            sample
        } else {
            from.interpolate(&sample, p.step / d)
        };
        scratch.clear();
        let Some(q) = checker.follow(&nodes[nearest].joints, &from, &to, &mut scratch) else {
            continue;
        };
        nodes.push(Node {
            pose: to,
            joints: q,
            parent: nearest,
        });
        let reached_goal = (towards_goal && reaches)
            || (pose_distance(&to, goal, w) <= p.step && {
                scratch.clear();
                let ok = checker.follow(&q, &to, goal, &mut scratch).is_some();
                if ok {
                    nodes.push(Node {
                        pose: *goal,
                        joints: q,
                        parent: nodes.len() - 1,
                    });
                }
                ok
            });
        if reached_goal {
            let mut path = Vec::new();
            let mut i = nodes.len() - 1;
            loop {
                path.push(nodes[i].pose);
                if i == 0 {
                    break;
                }
                i = nodes[i].parent;
            }
            path.reverse();
            return Some(path);
        }
    }
    None
}

/// A random tool pose: position in the sampling box; rotation interpolated between the
/// start's and the goal's by how near the position is to the goal (so the tool turns
/// towards the fruit as it approaches), with a small random tilt.
fn random_pose(start: &Pose, goal: &Pose, p: &PlannerParams, rng: &mut ChaCha8Rng) -> Pose {
    let pos = V3::from_fn(|i, _| rng.random_range(p.sample_min[i]..p.sample_max[i]));
    let span = (goal.position - start.position).norm().max(1e-6);
    let progress = (1.0 - (pos - goal.position).norm() / span).clamp(0.0, 1.0);
    let base = start.interpolate(goal, progress);
    let tilt = V3::from_fn(|_, _| rng.random_range(-0.1..0.1));
    Pose::new(
        pos,
        nalgebra::UnitQuaternion::from_scaled_axis(tilt) * base.rotation,
    )
}

/// Random shortcuts: replace the waypoints between two random ones by a straight segment
/// where the whole resulting path stays valid.
fn shortcut(
    checker: &Checker<'_>,
    q0: &Joints,
    mut path: Vec<Pose>,
    tail: &[Pose],
    rng: &mut ChaCha8Rng,
) -> Vec<Pose> {
    for _ in 0..checker.params.shortcut_attempts {
        if path.len() < 3 {
            break;
        }
        let i = rng.random_range(0..path.len() - 2);
        let j = rng.random_range(i + 2..path.len());
        let mut candidate = path[..=i].to_vec();
        candidate.extend_from_slice(&path[j..]);
        let with_tail: Vec<Pose> = candidate.iter().chain(tail).copied().collect();
        if checker.follow_path(q0, &with_tail).is_some() {
            path = candidate;
        }
    }
    path
}

/// Moving-average smoothing of the positions of a dense path (ends fixed).
fn smooth_positions(poses: &[Pose], passes: usize) -> Vec<Pose> {
    let mut out = poses.to_vec();
    // Window of ±3 dense steps (≈ ±3 cm) per pass.
    const HALF: usize = 3;
    for _ in 0..passes {
        let prev = out.clone();
        let n = prev.len();
        for (k, pose) in out.iter_mut().enumerate().take(n.saturating_sub(1)).skip(1) {
            let lo = k.saturating_sub(HALF);
            let hi = (k + HALF).min(n - 1);
            let mean = (lo..=hi).map(|m| prev[m].position).sum::<V3>() / (hi - lo + 1) as f64;
            pose.position = mean;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// The pruned scan picks what the minimum over every distance picks, the first of
    /// equal ones included (random trees of poses with large turns, and repeated poses).
    #[test]
    fn nearest_is_the_first_minimum_of_pose_distance() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let p = PlannerParams::default();
        let (start, goal) = (
            Pose::new(
                V3::new(0.4, -0.3, 0.2),
                nalgebra::UnitQuaternion::identity(),
            ),
            Pose::new(
                V3::new(0.7, 0.3, 0.4),
                nalgebra::UnitQuaternion::from_euler_angles(1.0, -0.5, 2.0),
            ),
        );
        for n in [1, 2, 10, 200] {
            let mut poses: Vec<Pose> = (0..n)
                .map(|_| random_pose(&start, &goal, &p, &mut rng))
                .collect();
            poses.push(poses[n / 2]);
            for _ in 0..50 {
                let to = random_pose(&start, &goal, &p, &mut rng);
                for w in [0.0, 0.2, 5.0] {
                    let brute = poses
                        .iter()
                        .map(|q| pose_distance(q, &to, w))
                        .enumerate()
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    assert_eq!(nearest(poses.iter(), &to, w), brute);
                }
                let own = nearest(poses.iter(), &poses[n / 2], 0.2).map(|(i, _)| i);
                assert_eq!(own, Some(n / 2), "the first of two equal poses");
            }
        }
        assert_eq!(nearest([].iter(), &start, 0.2), None);
    }

    /// With a wide margin the path keeps it wherever the tool is farther from the goal than
    /// `wide_margin_beyond_m`, and the margin everywhere; with one margin for the whole path
    /// the same scenes' plans come closer than the wide one (so the setting binds).
    #[test]
    fn a_wide_margin_holds_away_from_the_goal() {
        let arm = Sawyer::new();
        let q0 = arm.home();
        let start = arm.tip_pose(&q0);
        let narrow = PlannerParams::default();
        let wide = PlannerParams {
            wide_margin: 0.03,
            ..narrow.clone()
        };
        let (mut kept, mut closer) = (0, 0);
        for i in 0..6 {
            let t = crate::trials::training_trial(i % 3, i, 2025).unwrap();
            let world = World::new(t.scene());
            let Some(b) = super::super::bottleneck(&world, &arm) else {
                continue;
            };
            let checker = |params| Checker {
                world: &world,
                arm: &arm,
                ik: IkParams::default(),
                params,
                wide_from: Some(b.pose.position),
            };
            let far_clearance = |path: &PlannedPath| {
                path.poses
                    .iter()
                    .zip(&path.joints)
                    .filter(|(p, _)| (p.position - b.pose.position).norm() > 0.10)
                    .map(|(_, q)| contact::clearance(&world, &arm.fk(q).capsules(), 0.06))
                    .fold(f64::INFINITY, f64::min)
            };
            let mut rng = ChaCha8Rng::seed_from_u64(i as u64);
            if let Some(path) = plan_in(&checker(&wide), &q0, &start, &b.pose, &mut rng) {
                assert!(far_clearance(&path) >= 0.03, "{}", t.id);
                assert!(path.min_clearance >= narrow.margin, "{}", t.id);
                kept += 1;
            }
            let mut rng = ChaCha8Rng::seed_from_u64(i as u64);
            let one = Checker {
                wide_from: None,
                ..checker(&narrow)
            };
            if let Some(path) = plan_in(&one, &q0, &start, &b.pose, &mut rng) {
                closer += usize::from(far_clearance(&path) < 0.03);
            }
        }
        assert!(kept >= 2 && closer >= 1, "kept {kept}, closer {closer}");
    }
}
