//! The bottleneck pose: where alignment ends and interaction begins (§3.5, §4.1).
//!
//! Convention (the paper does not publish its pose; it says only "target-centred"):
//! - The *approach axis* `a` is a unit viewing direction towards the fruit centre. The
//!   nominal axis points from the robot base towards the fruit in the horizontal plane,
//!   pitched down by [`NOMINAL_PITCH_DEG`]. Where that axis is blocked, the candidates of
//!   [`approach_axes`] are tried in their fixed order (pitch and yaw offsets around the
//!   nominal one) and the first one that is free is used, so the bottleneck is a function of
//!   the scene alone.
//! - The *camera* optical centre lies on the axis at the stand-off [`CAMERA_STANDOFF_M`]
//!   from the fruit centre and looks along it, so the fruit is at the image centre and its
//!   near surface (≈ 0.29 m away for the purple pepper) is beyond the D455's minimum depth
//!   (0.26 m at 640×480): the target state `g0` always has a valid depth.
//! - The tool z axis is `a` (the camera looks along tool z); the tool x axis (image "down")
//!   is the world's down direction made orthogonal to `a`, so the image is upright. With the
//!   camera mount of [`crate::camera::camera_in_tool`], the tool tip then lies 0.10 m ahead of
//!   the camera and 0.07 m below its axis: 0.23 m short of the fruit centre.
//! - A candidate is free when its IK solution (continuous from home, see
//!   [`continuous_ik`]) keeps every robot part
//!   [`BOTTLENECK_CLEARANCE_M`] from every obstacle and the line of sight from the camera to
//!   the fruit passes [`SIGHT_RADIUS_M`] clear of obstacles, and the rendered view gives the
//!   fruit a valid depth (no stereo shadow of a near leaf over it).

use nalgebra::{Matrix3, UnitQuaternion};
use obstadiff_core::{Pose, TargetStateParams, target_state};

use crate::arm::{IkParams, Joints, Sawyer};
use crate::camera::{DepthSensor, Intrinsics, camera_in_tool};
use crate::config::SimConfig;
use crate::contact;
use crate::geometry::V3;
use crate::world::World;

/// Distance from the camera's optical centre to the fruit centre, metres.
pub const CAMERA_STANDOFF_M: f64 = 0.33;
/// Downward pitch of the nominal approach axis, degrees.
pub const NOMINAL_PITCH_DEG: f64 = 20.0;
/// Smallest clearance of any robot part at the bottleneck, metres.
pub const BOTTLENECK_CLEARANCE_M: f64 = 0.014;
/// Radius of the line-of-sight capsule from the camera to the fruit surface, metres.
pub const SIGHT_RADIUS_M: f64 = 0.01;

/// Pitch (down) and yaw offsets of the candidate axes, degrees, in the order tried.
pub fn approach_axes() -> Vec<(f64, f64)> {
    let mut v = Vec::new();
    for pitch in [20.0, 30.0, 10.0, 40.0, 0.0, 50.0, 60.0, -10.0] {
        for yaw in [
            0.0, 12.0, -12.0, 24.0, -24.0, 36.0, -36.0, 48.0, -48.0, 60.0, -60.0,
        ] {
            v.push((pitch, yaw));
        }
    }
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
    /// Unit viewing direction (camera towards fruit).
    pub axis: V3,
    /// Clearance of the arm at the bottleneck, metres.
    pub clearance: f64,
}

/// The unit approach axis for a fruit at `fruit` with the given offsets.
pub fn approach_axis(fruit: &V3, pitch_deg: f64, yaw_deg: f64) -> V3 {
    let base_yaw = fruit.y.atan2(fruit.x) + yaw_deg.to_radians();
    let p = pitch_deg.to_radians();
    V3::new(p.cos() * base_yaw.cos(), p.cos() * base_yaw.sin(), -p.sin())
}

/// The tool pose whose camera looks along `axis` at `fruit` from the stand-off.
pub fn pose_on_axis(fruit: &V3, axis: &V3, standoff: f64) -> Pose {
    let z = axis.normalize();
    let down = -V3::z();
    let x = (down - z * down.dot(&z)).normalize();
    let y = z.cross(&x);
    let rotation = UnitQuaternion::from_matrix(&Matrix3::from_columns(&[x, y, z]));
    let camera = fruit - z * standoff;
    // camera = tip ∘ camera_in_tool  ⇒  tip = camera − R · offset.
    let offset = camera_in_tool().position;
    Pose::new(camera - rotation * offset, rotation)
}

/// Joints at `pose` reached by following the straight tool path from home in 1 cm
/// substeps, each IK solve seeded by the previous one (as the environment does), with no
/// joint jumping more than 0.2 rad or touching a limit: the bottleneck must lie on the
/// branch of IK solutions the arm reaches continuously from home. `None` otherwise.
fn continuous_ik(arm: &Sawyer, ik: &IkParams, pose: &Pose) -> Option<Joints> {
    let mut q = arm.home();
    let from = arm.tip_pose(&q);
    let n = ((from.distance(pose) + 0.2 * from.angle_to(pose)) / 0.01)
        .ceil()
        .max(1.0) as usize;
    for k in 1..=n {
        let next = arm
            .ik(&from.interpolate(pose, k as f64 / n as f64), &q, ik)
            .ok()?;
        let jump = (0..crate::arm::DOF)
            .map(|i| (next[i] - q[i]).abs())
            .fold(0.0, f64::max);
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

/// Image size of the bottleneck's visibility check, pixels.
pub const VISIBILITY_CHECK_SIZE: (u32, u32) = (128, 96);

/// The bottleneck of the scene in `world`: the first free candidate axis.
pub fn bottleneck(world: &World, arm: &Sawyer) -> Option<Bottleneck> {
    let fruit = world.fruit().pose.position;
    let radius = world.fruit().radii.iter().copied().fold(0.0, f64::max);
    let ik = IkParams::default();
    for (pitch_deg, yaw_deg) in approach_axes() {
        let axis = approach_axis(&fruit, pitch_deg, yaw_deg);
        let pose = pose_on_axis(&fruit, &axis, CAMERA_STANDOFF_M);
        let Some(joints) = continuous_ik(arm, &ik, &pose) else {
            continue;
        };
        let frames = arm.fk(&joints);
        let clearance = contact::clearance(world, &frames.capsules(), BOTTLENECK_CLEARANCE_M);
        if clearance < BOTTLENECK_CLEARANCE_M {
            continue;
        }
        let camera = fruit - axis * CAMERA_STANDOFF_M;
        let sight_end = fruit - axis * radius;
        let mut blocked = false;
        world.capsule_distances(&camera, &sight_end, SIGHT_RADIUS_M, 0.0, |_, d| {
            blocked |= d < 0.0
        });
        if blocked || !depth_visible(world, arm, &joints) {
            continue;
        }
        return Some(Bottleneck {
            pose,
            joints,
            pitch_deg,
            yaw_deg,
            axis,
            clearance,
        });
    }
    None
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::trials::training_trial;

    #[test]
    fn bottleneck_camera_looks_at_the_fruit_from_the_standoff() {
        let arm = Sawyer::new();
        let mut found = 0;
        for i in 0..10 {
            let w = World::new(training_trial(i % 3, i, 2025).unwrap().scene());
            let Some(b) = bottleneck(&w, &arm) else {
                continue;
            };
            found += 1;
            let fruit = w.fruit().pose.position;
            let cam = arm.camera_pose(&b.joints);
            assert!(arm.tip_pose(&b.joints).distance(&b.pose) < 1e-3);
            assert!(((cam.position - fruit).norm() - CAMERA_STANDOFF_M).abs() < 2e-3);
            // Optical axis through the fruit centre; image "down" (camera y) points down.
            let view = cam.rotation * V3::z();
            assert!(view.dot(&(fruit - cam.position).normalize()) > 0.9999);
            assert!((cam.rotation * V3::y()).z < 0.0);
            assert!(b.clearance >= BOTTLENECK_CLEARANCE_M);
        }
        assert!(found >= 5, "{found}/10 scenes have a bottleneck");
    }
}
