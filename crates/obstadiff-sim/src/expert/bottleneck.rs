//! The bottleneck pose: where alignment ends and interaction begins (§3.5, §4.1).
//!
//! Convention (the paper does not publish its pose; it says only "target-centred"):
//! - The *approach axis* `a` is a unit viewing direction towards the fruit centre. The
//!   nominal axis points from the robot base towards the fruit in the horizontal plane,
//!   pitched down by [`NOMINAL_PITCH_DEG`].
//! - The *camera* optical centre lies on the axis at a stand-off from the fruit centre and
//!   looks along it, so the fruit is at the image centre. The nominal stand-off
//!   [`CAMERA_STANDOFF_M`] puts the fruit's near surface (≈ 0.29 m away for the purple
//!   pepper) beyond the D455's minimum depth (0.26 m at 640×480).
//! - The tool z axis is `a` (the camera looks along tool z); the tool x axis (image "down")
//!   is the world's down direction made orthogonal to `a` (an upright image), then rolled
//!   about `a` by the candidate's roll. With the camera mount of
//!   [`crate::render::camera::camera_in_tool`], the tool tip lies 0.10 m ahead of the camera and
//!   0.07 m from its axis (below it when upright): 0.23 m short of the fruit centre at the
//!   nominal stand-off.
//!
//! Search rule (the bottleneck is a function of the scene alone): for each stand-off of
//! [`STANDOFFS_M`] (nominal first), for each roll of [`ROLLS_DEG`] (upright first), every
//! axis of [`approach_axes`] is checked; at the first (stand-off, roll) with a free one,
//! the bottleneck is the free axis deepest inside the free region (most free axes within
//! [`GAP_RADIUS`] lattice steps, the earlier axis on ties; [`candidate`] says why an axis
//! is not free: a [`Rejection`]). A candidate is free when
//! 1. its IK solution is continuous from home along the straight tool path
//!    ([`continuous_ik`]);
//! 2. every robot part keeps [`BOTTLENECK_CLEARANCE_M`] from every obstacle;
//! 3. the line of sight from the camera to the fruit passes [`SIGHT_RADIUS_M`] clear of
//!    obstacles;
//! 4. the interaction from it is free ([`approach_is_free`]): the tip moves straight to
//!    the fruit ([`interaction_aim`]) without any robot part striking a stem or a rigid
//!    structure or pushing deep into foliage. This holds for the bottleneck's own joints
//!    (a straight path from home); the demonstrator and the expert at test time check it
//!    again for the joints the arm arrives with (see [`super::demo`]);
//! 5. the view rendered at [`VISIBILITY_CHECK_SIZE`] gives the fruit a valid target state
//!    (no stereo shadow of a near leaf over it).
//!
//! On the trial sets of greenhouse seed 2025 as drawn this finds a bottleneck in 17/20
//! TPG, 17/21 OLG and 20/20 TAG trials, and in 79/90 training scenes (0, 1 and 10 missing
//! in configurations 1–3). The rest have no free candidate: every line of sight that
//! clears the foliage leads the approach through stems or leaves (see the crate README).
//! Their target poses are redrawn ([`crate::trials::redrawn_trial`]): by `obstadiff
//! collect` for the training scenes, by [`crate::benchmark`] for the trials.

use std::collections::HashSet;

use nalgebra::{Matrix3, UnitQuaternion};
use obstadiff_core::{Pose, TargetStateParams, target_state};
use rayon::prelude::*;

use crate::arm::{IkParams, Joints, Sawyer, joint_gap};
use crate::config::SimConfig;
use crate::contact;
use crate::geometry::V3;
use crate::render::camera::{DepthSensor, Intrinsics, camera_in_tool};
use crate::scene::Role;
use crate::world::World;

/// Distance from the camera's optical centre to the fruit centre, metres.
pub const CAMERA_STANDOFF_M: f64 = 0.33;
/// Stand-offs tried, metres, in order: the nominal one first; farther ones put the tool
/// in front of the obstacle row where no axis at the nominal stand-off is free.
pub const STANDOFFS_M: [f64; 5] = [CAMERA_STANDOFF_M, 0.36, 0.39, 0.42, 0.45];
/// Rolls of the tool about the axis tried at each stand-off, degrees, upright first: a
/// rolled tool puts the camera body (12.4 cm wide) beside the gripper instead of above it,
/// so it fits through a gap between two plants that the upright tool does not.
pub const ROLLS_DEG: [f64; 5] = [0.0, 45.0, -45.0, 90.0, -90.0];
/// Downward pitch of the nominal approach axis, degrees.
pub const NOMINAL_PITCH_DEG: f64 = 20.0;
/// Smallest clearance of any robot part at the bottleneck, metres.
pub const BOTTLENECK_CLEARANCE_M: f64 = 0.014;
/// Radius of the line-of-sight capsule from the camera to the fruit surface, metres.
pub const SIGHT_RADIUS_M: f64 = 0.01;

/// Steps of the fine axis lattice, degrees (pitch, yaw); the coarse grid lies on it.
const LATTICE_STEP_DEG: (f64, f64) = (5.0, 4.0);

/// Pitch (down) and yaw offsets of the candidate axes, degrees, in the order tried: a
/// coarse grid (pitch −10…60° in 10° steps, yaw ±60° in 12° steps, nominal first), then a
/// fine one (pitch −10…75° in 5° steps, yaw ±96° in 4° steps) nearest the nominal axis
/// first, since the gaps in the foliage through which the camera sees the fruit are
/// narrow. The fine grid reaches past the side of the obstacle row: with greenhouse seed
/// 2025, 12 of the 20 trials whose upright tool has no free axis within pitch 60° and yaw
/// ±72° have one at yaw −76…−88°.
pub fn approach_axes() -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    for pitch in [20.0, 30.0, 10.0, 40.0, 0.0, 50.0, 60.0, -10.0] {
        for yaw in [
            0.0, 12.0, -12.0, 24.0, -24.0, 36.0, -36.0, 48.0, -48.0, 60.0, -60.0,
        ] {
            v.push((pitch, yaw));
        }
    }
    let mut fine: Vec<(f64, f64)> = (-2..=15)
        .flat_map(|p| {
            (-24..=24).map(move |y| {
                (
                    LATTICE_STEP_DEG.0 * f64::from(p),
                    LATTICE_STEP_DEG.1 * f64::from(y),
                )
            })
        })
        .filter(|a| !v.contains(a))
        .collect();
    let off_nominal = |(p, y): &(f64, f64)| (p - NOMINAL_PITCH_DEG).abs() + y.abs();
    fine.sort_by(|a, b| off_nominal(a).total_cmp(&off_nominal(b)));
    v.extend(fine);
    v
}

/// A chosen bottleneck: the tool pose, its joints and the axis it was built on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bottleneck {
    pub pose: Pose,
    pub joints: Joints,
    /// Pitch down and yaw offset of the approach axis, degrees.
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    /// Roll of the tool about the axis from upright, degrees (one of [`ROLLS_DEG`]).
    pub roll_deg: f64,
    /// Unit viewing direction (camera towards fruit).
    pub axis: V3,
    /// Distance from the camera to the fruit centre, metres (one of [`STANDOFFS_M`]).
    pub standoff_m: f64,
    /// Clearance of the arm at the bottleneck, metres.
    pub clearance: f64,
}

/// The unit approach axis for a fruit at `fruit` with the given offsets.
pub fn approach_axis(fruit: &V3, pitch_deg: f64, yaw_deg: f64) -> V3 {
    let base_yaw = fruit.y.atan2(fruit.x) + yaw_deg.to_radians();
    let p = pitch_deg.to_radians();
    V3::new(p.cos() * base_yaw.cos(), p.cos() * base_yaw.sin(), -p.sin())
}

/// The tool pose whose camera looks along `axis` at `fruit` from the stand-off, rolled
/// by `roll_deg` about the axis from upright (image "down" = world down).
pub fn pose_on_axis(fruit: &V3, axis: &V3, standoff: f64, roll_deg: f64) -> Pose {
    let z = axis.normalize();
    let down = -V3::z();
    let x = (down - z * down.dot(&z)).normalize();
    let y = z.cross(&x);
    let upright = UnitQuaternion::from_matrix(&Matrix3::from_columns(&[x, y, z]));
    let rotation = upright * UnitQuaternion::from_axis_angle(&V3::z_axis(), roll_deg.to_radians());
    let camera = fruit - z * standoff;
    // camera = tip ∘ camera_in_tool  ⇒  tip = camera − R · offset.
    let offset = camera_in_tool().position;
    Pose::new(camera - rotation * offset, rotation)
}

/// Joints at `pose` reached by following the straight tool path from home in 1 cm
/// substeps, each IK solve seeded by the previous one (as the environment does), with no
/// joint jumping more than 0.2 rad or touching a limit: the bottleneck must lie on the
/// branch of IK solutions the arm reaches continuously from home. `None` otherwise.
pub fn continuous_ik(arm: &Sawyer, ik: &IkParams, pose: &Pose) -> Option<Joints> {
    let mut q = arm.home();
    let from = arm.tip_pose(&q);
    let n = ((from.distance(pose) + 0.2 * from.angle_to(pose)) / 0.01)
        .ceil()
        .max(1.0) as usize;
    for k in 1..=n {
        let next = arm
            .ik(&from.interpolate(pose, k as f64 / n as f64), &q, ik)
            .ok()?;
        let jump = joint_gap(&next, &q);
        if jump > 0.2 || arm.at_limit(&next) {
            return None;
        }
        q = next;
    }
    Some(q)
}

/// Whether the camera at `q` gives the fruit a target state with a valid depth: near
/// leaves beside the line of sight can cast the D455's stereo shadow over the whole fruit.
/// Checked on a [`VISIBILITY_CHECK_SIZE`] render with the default sensor.
fn depth_visible(world: &World, arm: &Sawyer, q: &Joints) -> bool {
    let (w, h) = VISIBILITY_CHECK_SIZE;
    let obs = crate::env::observation(
        world,
        arm,
        q,
        &Intrinsics::d455_at(w, h),
        &DepthSensor::from_config(&SimConfig::default()),
        0,
        0.0,
    );
    matches!(
        target_state(
            &obs.depth,
            obs.target_box.as_ref(),
            &TargetStateParams::default()
        ),
        Ok(Some(_))
    )
}

/// Along the interaction approach, stems and rigid structures stay this far from every
/// robot part, metres (room for the start perturbation and the tremor of the demos).
pub const APPROACH_STEM_CLEARANCE_M: f64 = 0.004;
/// Along the interaction approach, foliage may be brushed to this depth, metres: none. The
/// benchmark counts any obstacle contact as a collision (OCR), so an approach that brushes
/// a leaf is not a free corridor. Measured trade-off on the quick preset's expert row
/// (`obstadiff eval --controller expert`, with the joints-at-arrival check of
/// [`super::demo`]): allowing 1 cm of brushing, 8 of 61 trials have no bottleneck and the
/// row is TSR 78.7 % / OCR 37.7 % (all 23 collisions leaf brushes of 0.1–3.1 mm, 22 of
/// them also on this scene's own straight approach); allowing none, 16 trials have no
/// bottleneck and the row is TSR 70.5 % / OCR 8.2 % (5 brushes of 0.2–0.6 mm, all from
/// one replay entry whose perturbed start turns its path 1.1° off the axis). Before that
/// check (1 cm allowed) the numbers were 57.4 % / 47.5 %.
pub const APPROACH_FOLIAGE_DEPTH_M: f64 = 0.0;
/// How much closer than the environment's touch distance the interaction demonstrations
/// press the tip, metres: the teacher touches the fruit's surface itself, not just comes
/// within `sim.touch_distance_m` (0.01) of it. A replayed entry then ends about this far
/// past the point where the evaluation counts a touch; without it every entry ended
/// exactly at its own scene's touch and fell 0.5–1 cm short in 26 of 61 expert trials
/// (the switch fires up to ε_d = 5 mm farther away than the entry's g0, and fruits differ).
pub const INTERACTION_PRESS_M: f64 = 0.01;
/// Length of the approach's substeps between two IK solves and contact checks, metres.
const APPROACH_SUBSTEP_M: f64 = 0.005;

/// The point the tip aims at when it approaches the fruit from `tip`: on the fruit's near
/// side, halfway from its centre to the surface facing the tip (the surface is touched
/// before it; aiming at the centre would raise the tip, and the camera above it, into
/// the fruit's stalk).
pub fn interaction_aim(world: &World, tip: &V3) -> V3 {
    let fruit = world.fruit().pose.position;
    let radius = world
        .fruit()
        .radii
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    fruit + (tip - fruit).normalize() * (0.5 * radius)
}

/// Whether the interaction from the arm at `q` is free: the tip moves straight to
/// [`interaction_aim`] at constant orientation (as the demonstrations and the replayed
/// entries do) until it is within the default `sim.touch_distance_m` of the fruit; along
/// the way, until [`INTERACTION_PRESS_M`] closer still (as the demonstrations press), checked
/// every [`APPROACH_SUBSTEP_M`] with IK continuous from `q`, every robot
/// part (links, gripper, camera) stays [`APPROACH_STEM_CLEARANCE_M`] from stems and rigid
/// structures and brushes foliage no deeper than [`APPROACH_FOLIAGE_DEPTH_M`].
pub fn approach_is_free(world: &World, arm: &Sawyer, q: &Joints) -> bool {
    let ik = IkParams::default();
    let touch = SimConfig::default().touch_distance_m - INTERACTION_PRESS_M;
    let start = arm.tip_pose(q);
    let aim = interaction_aim(world, &start.position);
    let length = (aim - start.position).norm();
    let n = (length / APPROACH_SUBSTEP_M).ceil().max(1.0) as usize;
    let mut q = *q;
    for k in 1..=n {
        let mut pose = start;
        pose.position = start.position + (aim - start.position) * (k as f64 / n as f64);
        let Ok(next) = arm.ik(&pose, &q, &ik) else {
            return false;
        };
        let jump = joint_gap(&next, &q);
        if jump > 0.2 || arm.at_limit(&next) {
            return false;
        }
        q = next;
        let mut free = true;
        for c in arm.fk(&q).capsules() {
            world.capsule_distances(&c.a, &c.b, c.radius, APPROACH_STEM_CLEARANCE_M, |id, d| {
                free &= match world.scene().primitives[id].role {
                    Role::Foliage => d >= -APPROACH_FOLIAGE_DEPTH_M,
                    Role::Stem | Role::Rigid => d >= APPROACH_STEM_CLEARANCE_M,
                    Role::Target => true,
                }
            });
        }
        if !free {
            return false;
        }
        if world.fruit_distance(&pose.position) <= touch {
            return true;
        }
    }
    false
}

/// Image size of the bottleneck's visibility check, pixels.
pub const VISIBILITY_CHECK_SIZE: (u32, u32) = (128, 96);

/// Why a candidate axis was rejected, in the order the checks run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Rejection {
    /// No IK solution continuous from home.
    Unreachable,
    /// A robot part comes nearer than [`BOTTLENECK_CLEARANCE_M`] to an obstacle.
    Clearance,
    /// The line of sight from the camera to the fruit is blocked.
    Sight,
    /// The interaction approach from this pose to the fruit is not free (see
    /// [`approach_is_free`]).
    Approach,
    /// The rendered view gives the fruit no valid depth.
    Depth,
}

/// The bottleneck on one candidate axis, or why there is none.
pub fn candidate(
    world: &World,
    arm: &Sawyer,
    pitch_deg: f64,
    yaw_deg: f64,
    roll_deg: f64,
    standoff_m: f64,
) -> Result<Bottleneck, Rejection> {
    let fruit = world.fruit().pose.position;
    let radius = world.fruit().radii.iter().copied().fold(0.0, f64::max);
    let ik = IkParams::default();
    let axis = approach_axis(&fruit, pitch_deg, yaw_deg);
    let pose = pose_on_axis(&fruit, &axis, standoff_m, roll_deg);
    let joints = continuous_ik(arm, &ik, &pose).ok_or(Rejection::Unreachable)?;
    let frames = arm.fk(&joints);
    let clearance = contact::clearance(world, &frames.capsules(), BOTTLENECK_CLEARANCE_M);
    if clearance < BOTTLENECK_CLEARANCE_M {
        return Err(Rejection::Clearance);
    }
    let camera = fruit - axis * standoff_m;
    let sight_end = fruit - axis * radius;
    let mut blocked = false;
    world.capsule_distances(&camera, &sight_end, SIGHT_RADIUS_M, 0.0, |_, d| {
        blocked |= d < 0.0
    });
    if blocked {
        return Err(Rejection::Sight);
    }
    if !approach_is_free(world, arm, &joints) {
        return Err(Rejection::Approach);
    }
    if !depth_visible(world, arm, &joints) {
        return Err(Rejection::Depth);
    }
    Ok(Bottleneck {
        pose,
        joints,
        pitch_deg,
        yaw_deg,
        roll_deg,
        axis,
        standoff_m,
        clearance,
    })
}

/// Half-width, in steps of the axis lattice (5° pitch, 4° yaw), of the neighbourhood that
/// ranks a free axis: the one with the most free axes within ±10° pitch and ±8° yaw wins.
pub const GAP_RADIUS: i32 = 2;

/// The bottleneck of the scene in `world`: at the first (stand-off, roll) with a free
/// candidate — the stand-offs of [`STANDOFFS_M`] in the outer loop, the rolls of
/// [`ROLLS_DEG`] in the inner one — the free axis of [`approach_axes`] deepest inside the
/// free region: most free axes within [`GAP_RADIUS`], the earlier axis on ties. The free
/// corridors through the foliage are narrow (a few lattice cells), and the first free axis
/// in the search order lies on their edge, so that a tool a few degrees off it no longer
/// has a free interaction; the teacher goes through the middle of the gap instead.
pub fn bottleneck(world: &World, arm: &Sawyer) -> Option<Bottleneck> {
    let axes = approach_axes();
    STANDOFFS_M.iter().find_map(|&standoff| {
        ROLLS_DEG.iter().find_map(|&roll| {
            let free: Vec<Bottleneck> = axes
                .par_iter()
                .filter_map(|&(pitch, yaw)| candidate(world, arm, pitch, yaw, roll, standoff).ok())
                .collect();
            deepest_in_gap(free)
        })
    })
}

/// The free candidate with the most free lattice neighbours within [`GAP_RADIUS`] (itself
/// included); the first in `free`'s order among equals.
fn deepest_in_gap(free: Vec<Bottleneck>) -> Option<Bottleneck> {
    let cell = |b: &Bottleneck| {
        (
            (b.pitch_deg / LATTICE_STEP_DEG.0).round() as i32,
            (b.yaw_deg / LATTICE_STEP_DEG.1).round() as i32,
        )
    };
    let cells: HashSet<(i32, i32)> = free.iter().map(cell).collect();
    let depth = |b: &Bottleneck| {
        let (p, y) = cell(b);
        cells
            .iter()
            .filter(|&&(q, z)| (q - p).abs() <= GAP_RADIUS && (z - y).abs() <= GAP_RADIUS)
            .count()
    };
    let mut best: Option<(usize, Bottleneck)> = None;
    for b in free {
        let d = depth(&b);
        if best.as_ref().is_none_or(|(bd, _)| d > *bd) {
            best = Some((d, b));
        }
    }
    best.map(|(_, b)| b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trials::training_trial;

    #[test]
    fn bottleneck_camera_looks_at_the_fruit_from_the_standoff() {
        let arm = Sawyer::new();
        let mut found = 0;
        for i in 0..6 {
            let w = World::new(training_trial(i % 2, i, 2025).unwrap().scene());
            let Some(b) = bottleneck(&w, &arm) else {
                continue;
            };
            found += 1;
            let fruit = w.fruit().pose.position;
            let cam = arm.camera_pose(&b.joints);
            assert!(arm.tip_pose(&b.joints).distance(&b.pose) < 1e-3);
            assert!(STANDOFFS_M.contains(&b.standoff_m) && ROLLS_DEG.contains(&b.roll_deg));
            assert!(((cam.position - fruit).norm() - b.standoff_m).abs() < 2e-3);
            // Optical axis through the fruit centre; image "down" (camera y) is the world's
            // down direction turned by the roll about the axis.
            let view = cam.rotation * V3::z();
            assert!(view.dot(&(fruit - cam.position).normalize()) > 0.9999);
            let down = (-V3::z() - view * (-V3::z()).dot(&view)).normalize();
            let image_down = cam.rotation * V3::y();
            // To first order in IK's rotation tolerance where the roll is not zero.
            let tol = 1e-6 + IkParams::default().rotation_tolerance;
            assert!((image_down.dot(&down) - b.roll_deg.to_radians().cos()).abs() < tol);
            assert!(b.clearance >= BOTTLENECK_CLEARANCE_M);
            assert!(approach_is_free(&w, &arm, &b.joints));
        }
        assert!(found >= 5, "{found}/6 scenes have a bottleneck");
    }

    #[test]
    fn the_axis_deepest_inside_the_free_region_is_chosen() {
        let at = |pitch_deg: f64, yaw_deg: f64| Bottleneck {
            pose: Pose::new(V3::zeros(), UnitQuaternion::identity()),
            joints: [0.0; 7],
            pitch_deg,
            yaw_deg,
            roll_deg: 0.0,
            axis: V3::x(),
            standoff_m: CAMERA_STANDOFF_M,
            clearance: BOTTLENECK_CLEARANCE_M,
        };
        // An isolated axis first in the search order, then a row of five axes 4° apart:
        // the middle of the row has the most free neighbours.
        let free = vec![
            at(50.0, -72.0),
            at(20.0, 0.0),
            at(20.0, 4.0),
            at(20.0, 8.0),
            at(20.0, 12.0),
            at(20.0, 16.0),
        ];
        let b = deepest_in_gap(free).unwrap();
        assert_eq!((b.pitch_deg, b.yaw_deg), (20.0, 8.0));
        // Equally deep: the first in the search order.
        let b = deepest_in_gap(vec![at(20.0, 0.0), at(40.0, 0.0)]).unwrap();
        assert_eq!(b.pitch_deg, 20.0);
        assert!(deepest_in_gap(Vec::new()).is_none());
    }

    #[test]
    fn an_approach_through_a_stem_is_not_free() {
        let arm = Sawyer::new();
        let trial = training_trial(0, 0, 2025).unwrap();
        let mut scene = trial.scene();
        let w = World::new(scene.clone());
        let b = bottleneck(&w, &arm).unwrap();
        // A stem across the middle of the approach, where the camera passes.
        let tip = b.pose.position;
        let mid = tip + (interaction_aim(&w, &tip) - tip) * 0.5;
        let cam_mid = mid + (arm.camera_pose(&b.joints).position - tip);
        let across = b.pose.rotation * V3::y() * 0.1;
        scene.primitives.push(crate::scene::Primitive {
            shape: crate::geometry::Shape::Capsule {
                a: cam_mid - across,
                b: cam_mid + across,
                radius: 0.005,
            },
            label: obstadiff_core::frame::label::OBSTACLE,
            role: Role::Stem,
            appearance: scene.primitives[0].appearance,
            object: 0,
        });
        assert!(!approach_is_free(&World::new(scene), &arm, &b.joints));
    }
}
