//! A shape prepared for queries: world→local transforms precomputed, leaves with their
//! sampled outline; its bounding boxes and the leaf outline test. The queries themselves
//! are in [`super::ray`] and [`super::distance`].

use nalgebra::Matrix3;

use super::shape::{Shape, leaf_half_width};
use super::{Aabb, V3};

/// A shape with its world→local transforms precomputed, ready for queries.
#[derive(Clone, Debug)]
pub struct Solid {
    pub(super) kind: SolidKind,
}

#[derive(Clone, Debug)]
pub(super) enum SolidKind {
    Ellipsoid {
        center: V3,
        rot: Matrix3<f64>,
        radii: V3,
        inv_radii: V3,
    },
    Capsule {
        a: V3,
        b: V3,
        radius: f64,
    },
    Cylinder {
        a: V3,
        b: V3,
        radius: f64,
    },
    Cuboid {
        center: V3,
        rot: Matrix3<f64>,
        half: V3,
    },
    Leaf {
        base: V3,
        rot: Matrix3<f64>,
        length: f64,
        width: f64,
        teeth: u32,
        tooth_depth: f64,
        asymmetry: f64,
        /// Outline polygon in local (x, y), closed.
        outline: Vec<[f64; 2]>,
        /// Local box around the whole blade (exact outline), for distance culling.
        rect: [V3; 2],
        /// Runs of consecutive outline edges with their local boxes.
        groups: Box<[EdgeGroup; OUTLINE_GROUPS]>,
    },
}

/// Consecutive edges `first..last` of a leaf outline and the local box of their points.
#[derive(Clone, Debug)]
pub(super) struct EdgeGroup {
    pub(super) first: usize,
    pub(super) last: usize,
    pub(super) lo: V3,
    pub(super) hi: V3,
}

/// Number of edge groups a leaf outline is split into for distance queries.
pub(super) const OUTLINE_GROUPS: usize = 7;

/// Upper bound of the blade profile `2.2 s (1 − s)(1.3 − 0.6 s)` of
/// [`leaf_half_width`] (its maximum is 0.56187 at s ≈ 0.43).
const LEAF_PROFILE_MAX: f64 = 0.5625;

/// Samples per side of a leaf outline polygon used for distance queries (the camera uses
/// the exact outline; 10 per side keeps the contact outline within ~2 mm of it).
const LEAF_OUTLINE_SAMPLES: usize = 10;

impl Solid {
    pub fn new(shape: &Shape) -> Self {
        let kind = match *shape {
            Shape::Ellipsoid {
                center,
                rotation,
                radii,
            } => SolidKind::Ellipsoid {
                center,
                rot: *rotation.to_rotation_matrix().matrix(),
                radii,
                inv_radii: radii.map(|r| 1.0 / r),
            },
            Shape::Capsule { a, b, radius } => SolidKind::Capsule { a, b, radius },
            Shape::Cylinder { a, b, radius } => SolidKind::Cylinder { a, b, radius },
            Shape::Cuboid {
                center,
                rotation,
                half,
            } => SolidKind::Cuboid {
                center,
                rot: *rotation.to_rotation_matrix().matrix(),
                half,
            },
            Shape::Leaf {
                base,
                rotation,
                length,
                width,
                teeth,
                tooth_depth,
                asymmetry,
            } => {
                let n = LEAF_OUTLINE_SAMPLES;
                let mut outline = Vec::with_capacity(2 * n + 2);
                for k in 0..=n {
                    let s = k as f64 / n as f64;
                    let hw = width * leaf_half_width(s, 1.0, teeth, tooth_depth, asymmetry);
                    outline.push([s * length, hw]);
                }
                for k in (0..=n).rev() {
                    let s = k as f64 / n as f64;
                    let hw = width * leaf_half_width(s, -1.0, teeth, tooth_depth, asymmetry);
                    outline.push([s * length, -hw]);
                }
                // |y| ≤ width · ½ · profile · side scale · tooth factor, each bounded.
                let y_max = (width * 0.5 * LEAF_PROFILE_MAX)
                    * (1.0 + asymmetry).abs().max((1.0 - asymmetry).abs())
                    * (1.0 - tooth_depth).abs().max(1.0)
                    + 1e-9;
                let rect = [
                    V3::new(-1e-9, -y_max, 0.0),
                    V3::new(length + 1e-9, y_max, 0.0),
                ];
                let edges = outline.len() - 1;
                let groups = Box::new(std::array::from_fn(|k| {
                    let first = k * edges / OUTLINE_GROUPS;
                    let last = (k + 1) * edges / OUTLINE_GROUPS;
                    let pts = &outline[first..=last];
                    let lo = pts.iter().fold(V3::repeat(f64::INFINITY), |m, p| {
                        m.inf(&V3::new(p[0], p[1], 0.0))
                    });
                    let hi = pts.iter().fold(V3::repeat(f64::NEG_INFINITY), |m, p| {
                        m.sup(&V3::new(p[0], p[1], 0.0))
                    });
                    EdgeGroup {
                        first,
                        last,
                        lo,
                        hi,
                    }
                }));
                SolidKind::Leaf {
                    base,
                    rot: *rotation.to_rotation_matrix().matrix(),
                    length,
                    width,
                    teeth,
                    tooth_depth,
                    asymmetry,
                    outline,
                    rect,
                    groups,
                }
            }
        };
        Solid { kind }
    }

    /// An oriented box containing the exact shape (padded for rounding): centre, axes
    /// (columns) and half extents. The camera culls screen areas with it.
    pub fn oriented_box(&self) -> (V3, Matrix3<f64>, V3) {
        let pad = |h: V3| h.map(|x| x.abs() * (1.0 + 1e-9) + 1e-9);
        let along = |a: &V3, b: &V3| {
            let ab = b - a;
            let len = ab.norm();
            let u = if len > 1e-12 { ab / len } else { V3::x() };
            let helper = if u.x.abs() < 0.9 { V3::x() } else { V3::y() };
            let v = u.cross(&helper).normalize();
            let w = u.cross(&v);
            ((a + b) * 0.5, Matrix3::from_columns(&[u, v, w]), 0.5 * len)
        };
        match &self.kind {
            SolidKind::Ellipsoid {
                center, rot, radii, ..
            } => (*center, *rot, pad(*radii)),
            SolidKind::Cuboid { center, rot, half } => (*center, *rot, pad(*half)),
            SolidKind::Capsule { a, b, radius } => {
                let (c, r, h) = along(a, b);
                (c, r, pad(V3::new(h + radius, *radius, *radius)))
            }
            SolidKind::Cylinder { a, b, radius } => {
                let (c, r, h) = along(a, b);
                (c, r, pad(V3::new(h, *radius, *radius)))
            }
            SolidKind::Leaf {
                base, rot, rect, ..
            } => {
                let mid = (rect[0] + rect[1]) * 0.5;
                (base + rot * mid, *rot, pad((rect[1] - rect[0]) * 0.5))
            }
        }
    }

    /// World-space bounding box.
    pub fn aabb(&self) -> Aabb {
        match &self.kind {
            SolidKind::Ellipsoid {
                center, rot, radii, ..
            } => {
                let ext = V3::from_fn(|i, _| {
                    (0..3)
                        .map(|j| (rot[(i, j)] * radii[j]).powi(2))
                        .sum::<f64>()
                        .sqrt()
                });
                Aabb {
                    min: center - ext,
                    max: center + ext,
                }
            }
            SolidKind::Capsule { a, b, radius } | SolidKind::Cylinder { a, b, radius } => {
                Aabb::around_points(&[*a, *b], *radius)
            }
            SolidKind::Cuboid { center, rot, half } => {
                let ext = rot.abs() * half;
                Aabb {
                    min: center - ext,
                    max: center + ext,
                }
            }
            SolidKind::Leaf {
                base, rot, outline, ..
            } => {
                let pts: Vec<V3> = outline
                    .iter()
                    .map(|p| base + rot * V3::new(p[0], p[1], 0.0))
                    .collect();
                Aabb::around_points(&pts, 1e-3)
            }
        }
    }

    /// Whether the local point `(x, y)` of a leaf's plane lies on its blade (exact outline).
    pub(super) fn leaf_contains(&self, x: f64, y: f64) -> bool {
        match &self.kind {
            SolidKind::Leaf {
                length,
                width,
                teeth,
                tooth_depth,
                asymmetry,
                ..
            } => {
                let s = x / length;
                (0.0..=1.0).contains(&s)
                    && y.abs() <= width * leaf_half_width(s, y, *teeth, *tooth_depth, *asymmetry)
            }
            _ => false,
        }
    }
}
