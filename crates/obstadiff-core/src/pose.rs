//! Rigid end-effector poses.
//!
//! A pose is a 3-D position (metres) and a unit quaternion. Its 7-D vector form, used in
//! datasets, actions and the policy's input, is **`[x, y, z, qx, qy, qz, qw]`** — the
//! order of ROS `geometry_msgs/Pose` and LeRobot. This is the only place the order is
//! written down; everything else goes through [`Pose::from_vec7`] and [`Pose::to_vec7`].
//!
//! `q` and `−q` are the same rotation; [`Pose::canonical_to`] picks the sign closest to a
//! reference so that a sequence of actions stays continuous in vector form.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// A rigid transform: `p_world = rotation · p_local + position`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "[f64; 7]", into = "[f64; 7]")]
pub struct Pose {
    pub position: Vector3<f64>,
    pub rotation: UnitQuaternion<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        position: Vector3::new(0.0, 0.0, 0.0),
        rotation: UnitQuaternion::new_unchecked(Quaternion::new(1.0, 0.0, 0.0, 0.0)),
    };

    pub fn new(position: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Self { position, rotation }
    }

    /// A pure translation.
    pub fn from_position(x: f64, y: f64, z: f64) -> Self {
        Self::new(Vector3::new(x, y, z), UnitQuaternion::identity())
    }

    /// Parses `[x, y, z, qx, qy, qz, qw]`; the quaternion is normalised.
    /// Errors on a wrong length, a non-finite entry or a (near-)zero quaternion.
    pub fn from_vec7(v: &[f64]) -> Result<Self> {
        if v.len() != 7 {
            return Err(Error::InvalidPose(format!(
                "expected 7 values [x, y, z, qx, qy, qz, qw], got {}",
                v.len()
            )));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::InvalidPose(format!(
                "entry {i} is not finite ({})",
                v[i]
            )));
        }
        let q = Quaternion::new(v[6], v[3], v[4], v[5]);
        let norm = q.norm();
        if norm < 1e-9 {
            return Err(Error::InvalidPose(format!(
                "quaternion has norm {norm:e}, cannot be a rotation"
            )));
        }
        Ok(Self::new(
            Vector3::new(v[0], v[1], v[2]),
            UnitQuaternion::from_quaternion(q),
        ))
    }

    /// Like [`Pose::from_vec7`] for single-precision vectors (network outputs).
    pub fn from_vec7_f32(v: &[f32]) -> Result<Self> {
        let v: Vec<f64> = v.iter().map(|&x| f64::from(x)).collect();
        Self::from_vec7(&v)
    }

    /// `[x, y, z, qx, qy, qz, qw]`.
    pub fn to_vec7(&self) -> [f64; 7] {
        let q = self.rotation.quaternion();
        [
            self.position.x,
            self.position.y,
            self.position.z,
            q.i,
            q.j,
            q.k,
            q.w,
        ]
    }

    /// `[x, y, z, qx, qy, qz, qw]` in single precision.
    pub fn to_vec7_f32(&self) -> [f32; 7] {
        self.to_vec7().map(|x| x as f32)
    }

    /// `self ∘ other`: apply `other` first, then `self`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.position + self.rotation * other.position,
            self.rotation * other.rotation,
        )
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Pose {
        let r = self.rotation.inverse();
        Pose::new(-(r * self.position), r)
    }

    /// This pose expressed in the frame of `base`: `base⁻¹ ∘ self`.
    /// `base.compose(&self.relative_to(base)) == self`.
    pub fn relative_to(&self, base: &Pose) -> Pose {
        base.inverse().compose(self)
    }

    /// Linear interpolation of the position and spherical interpolation of the rotation,
    /// `t = 0` gives `self`, `t = 1` gives `other`; takes the short way round.
    pub fn interpolate(&self, other: &Pose, t: f64) -> Pose {
        let position = self.position.lerp(&other.position, t);
        let target = other.canonical_to(self).rotation;
        // nalgebra's slerp is undefined for (anti)parallel inputs; those are equal here.
        let rotation = self
            .rotation
            .try_slerp(&target, t, 1e-12)
            .unwrap_or(self.rotation);
        Pose::new(position, rotation)
    }

    /// The same pose with the quaternion sign chosen so that `q · q_ref ≥ 0`.
    pub fn canonical_to(&self, reference: &Pose) -> Pose {
        if self
            .rotation
            .quaternion()
            .dot(reference.rotation.quaternion())
            < 0.0
        {
            let q = -self.rotation.into_inner();
            Pose::new(self.position, UnitQuaternion::new_unchecked(q))
        } else {
            *self
        }
    }

    /// The same pose with `qw ≥ 0`: the sign convention of datasets and network inputs,
    /// so that one rotation always has one 7-D vector (away from `qw = 0`).
    pub fn canonical(&self) -> Pose {
        self.canonical_to(&Pose::IDENTITY)
    }

    /// Euclidean distance between positions, metres.
    pub fn distance(&self, other: &Pose) -> f64 {
        (self.position - other.position).norm()
    }

    /// Angle of the rotation from `self` to `other`, radians in `[0, π]`.
    pub fn angle_to(&self, other: &Pose) -> f64 {
        self.rotation.angle_to(&other.rotation)
    }
}

impl TryFrom<[f64; 7]> for Pose {
    type Error = Error;
    fn try_from(v: [f64; 7]) -> Result<Self> {
        Pose::from_vec7(&v)
    }
}

impl From<Pose> for [f64; 7] {
    fn from(p: Pose) -> Self {
        p.to_vec7()
    }
}

/// Makes every quaternion's sign agree with its predecessor's, so that the 7-D vector
/// form of a trajectory has no jumps between `q` and `−q`.
pub fn make_continuous(poses: &mut [Pose]) {
    for i in 1..poses.len() {
        poses[i] = poses[i].canonical_to(&poses[i - 1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn pose_strategy() -> impl Strategy<Value = Pose> {
        (
            prop::array::uniform3(-2.0f64..2.0),
            prop::array::uniform4(-1.0f64..1.0),
        )
            .prop_filter_map("non-zero quaternion", |(p, q)| {
                Pose::from_vec7(&[p[0], p[1], p[2], q[0], q[1], q[2], q[3]]).ok()
            })
    }

    fn close(a: &Pose, b: &Pose, tol: f64) -> bool {
        a.distance(b) < tol && a.angle_to(b) < tol
    }

    #[test]
    fn vec7_order_is_xyz_then_xyzw() {
        let half = (0.5f64).sqrt();
        let p = Pose::from_vec7(&[1.0, 2.0, 3.0, 0.0, 0.0, half, half]).unwrap();
        assert_eq!(p.position, Vector3::new(1.0, 2.0, 3.0));
        // 90° about z maps x to y.
        let v = p.rotation * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12);
        let back = p.to_vec7();
        assert!((back[5] - half).abs() < 1e-12 && (back[6] - half).abs() < 1e-12);
    }

    #[test]
    fn bad_vectors_are_typed_errors() {
        assert!(matches!(
            Pose::from_vec7(&[0.0; 6]),
            Err(Error::InvalidPose(_))
        ));
        assert!(matches!(
            Pose::from_vec7(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(Error::InvalidPose(_))
        ));
        assert!(matches!(
            Pose::from_vec7(&[f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            Err(Error::InvalidPose(_))
        ));
        assert!(serde_json::from_str::<Pose>("[0,0,0,0,0,0,0]").is_err());
    }

    #[test]
    fn interpolate_takes_short_way_and_hits_ends() {
        let a = Pose::IDENTITY;
        let b = Pose::new(
            Vector3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), PI / 2.0),
        );
        // Same rotation written with the other sign must interpolate identically.
        let b_neg = Pose::new(
            b.position,
            UnitQuaternion::new_unchecked(-b.rotation.into_inner()),
        );
        let m = a.interpolate(&b_neg, 0.5);
        assert!((m.angle_to(&a) - PI / 4.0).abs() < 1e-9);
        assert!((m.position.x - 0.5).abs() < 1e-12);
        assert!(close(&a.interpolate(&b, 0.0), &a, 1e-12));
        assert!(close(&a.interpolate(&b, 1.0), &b, 1e-9));
        assert!(close(&a.interpolate(&a, 0.3), &a, 1e-12));
    }

    #[test]
    fn continuity_flips_signs() {
        let a = Pose::IDENTITY;
        let b = Pose::new(
            Vector3::zeros(),
            UnitQuaternion::new_unchecked(-a.rotation.into_inner()),
        );
        let mut seq = [a, b];
        make_continuous(&mut seq);
        assert!(seq[1].to_vec7()[6] > 0.0);
        assert!(b.canonical().to_vec7()[6] > 0.0);
        assert_eq!(a.canonical(), a);
    }

    proptest! {
        #[test]
        fn vec7_round_trip(p in pose_strategy()) {
            let q = Pose::from_vec7(&p.to_vec7()).unwrap();
            prop_assert!(close(&p, &q, 1e-12));
        }

        #[test]
        fn inverse_composes_to_identity(p in pose_strategy()) {
            prop_assert!(close(&p.compose(&p.inverse()), &Pose::IDENTITY, 1e-9));
            prop_assert!(close(&p.inverse().compose(&p), &Pose::IDENTITY, 1e-9));
        }

        #[test]
        fn relative_round_trip(a in pose_strategy(), b in pose_strategy()) {
            let rel = a.relative_to(&b);
            prop_assert!(close(&b.compose(&rel), &a, 1e-9));
        }

        #[test]
        fn composition_is_associative(a in pose_strategy(), b in pose_strategy(), c in pose_strategy()) {
            prop_assert!(close(&a.compose(&b).compose(&c), &a.compose(&b.compose(&c)), 1e-9));
        }

        #[test]
        fn serde_round_trip(p in pose_strategy()) {
            let s = serde_json::to_string(&p).unwrap();
            let q: Pose = serde_json::from_str(&s).unwrap();
            prop_assert!(close(&p, &q, 1e-12));
        }
    }
}
