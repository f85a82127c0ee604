//! The primitive shapes a scene is built of, as stored (world coordinates, serialisable),
//! and the leaf blade's outline.

use nalgebra::UnitQuaternion;
use obstadiff_core::Pose;
use serde::{Deserialize, Serialize};

use super::V3;

/// A primitive shape in world coordinates (metres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Shape {
    /// Ellipsoid with semi-axes `radii` along the local axes.
    Ellipsoid {
        center: V3,
        rotation: UnitQuaternion<f64>,
        radii: V3,
    },
    /// Segment `a`–`b` swept by a sphere of `radius` (stems, wires, stalks).
    Capsule { a: V3, b: V3, radius: f64 },
    /// Flat-capped cylinder between the centres of its end discs (pots, poles).
    Cylinder { a: V3, b: V3, radius: f64 },
    /// Box with half extents `half` along the local axes (bench, walls).
    Cuboid {
        center: V3,
        rotation: UnitQuaternion<f64>,
        half: V3,
    },
    /// A flat leaf blade. Local frame: origin at the petiole, x along the midrib
    /// (`0..length`), y across, z the blade normal. The outline is
    /// [`leaf_half_width`]: pointed at both ends, serrated with `teeth` teeth of relative
    /// depth `tooth_depth`, one side wider by `asymmetry`.
    Leaf {
        base: V3,
        rotation: UnitQuaternion<f64>,
        length: f64,
        width: f64,
        teeth: u32,
        tooth_depth: f64,
        asymmetry: f64,
    },
}

impl Shape {
    /// The shape moved by a rigid transform (`p ↦ pose · p`).
    pub fn transformed(&self, pose: &Pose) -> Shape {
        let p = |v: &V3| pose.position + pose.rotation * v;
        let r = |q: &UnitQuaternion<f64>| pose.rotation * q;
        match self {
            Shape::Ellipsoid {
                center,
                rotation,
                radii,
            } => Shape::Ellipsoid {
                center: p(center),
                rotation: r(rotation),
                radii: *radii,
            },
            Shape::Capsule { a, b, radius } => Shape::Capsule {
                a: p(a),
                b: p(b),
                radius: *radius,
            },
            Shape::Cylinder { a, b, radius } => Shape::Cylinder {
                a: p(a),
                b: p(b),
                radius: *radius,
            },
            Shape::Cuboid {
                center,
                rotation,
                half,
            } => Shape::Cuboid {
                center: p(center),
                rotation: r(rotation),
                half: *half,
            },
            Shape::Leaf {
                base,
                rotation,
                length,
                width,
                teeth,
                tooth_depth,
                asymmetry,
            } => Shape::Leaf {
                base: p(base),
                rotation: r(rotation),
                length: *length,
                width: *width,
                teeth: *teeth,
                tooth_depth: *tooth_depth,
                asymmetry: *asymmetry,
            },
        }
    }
}

/// Half width of a leaf blade at relative position `s ∈ [0, 1]` along the midrib, on the
/// side given by the sign of `side` (before scaling by the blade width).
pub fn leaf_half_width(s: f64, side: f64, teeth: u32, tooth_depth: f64, asymmetry: f64) -> f64 {
    if !(0.0..=1.0).contains(&s) {
        return 0.0;
    }
    // Ovate blade: widest at ~40 % of its length, pointed at both ends.
    let base = 2.2 * s * (1.0 - s) * (1.3 - 0.6 * s);
    let tooth = fract(s * f64::from(teeth));
    let side_scale = if side >= 0.0 {
        1.0 + asymmetry
    } else {
        1.0 - asymmetry
    };
    0.5 * base * (1.0 - tooth_depth * tooth) * side_scale
}

/// `x.fract()` without the library call (same value up to the sign of a zero result:
/// the truncating cast is exact below 2^52).
#[inline]
pub fn fract(x: f64) -> f64 {
    if x.abs() < 4.0e15 {
        x - x as i64 as f64
    } else {
        x.fract()
    }
}
