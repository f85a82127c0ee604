//! Analytic primitives: ray intersection (for the camera), signed distance to a segment
//! (for contacts) and bounding boxes (for the BVH).
//!
//! Why analytic: a prototype measured parry's generic convex ray cast 4× slower than
//! closed-form ray–ellipsoid/capsule tests, and every shape a greenhouse needs is one of
//! five closed forms. Leaves are flat, serrated laminae; everything else is convex, so the
//! segment distance of a convex shape is the minimum of a convex function along the
//! segment (found by golden-section search, exact to 0.1 mm).

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use obstadiff_core::Pose;
use serde::{Deserialize, Serialize};

pub type V3 = Vector3<f64>;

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

/// An axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V3,
    pub max: V3,
}

impl Aabb {
    pub fn empty() -> Self {
        Aabb {
            min: V3::repeat(f64::INFINITY),
            max: V3::repeat(f64::NEG_INFINITY),
        }
    }

    pub fn around_points(points: &[V3], pad: f64) -> Self {
        let mut b = Aabb::empty();
        for p in points {
            b.min = b.min.inf(p);
            b.max = b.max.sup(p);
        }
        b.min -= V3::repeat(pad);
        b.max += V3::repeat(pad);
        b
    }

    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            min: self.min.inf(&o.min),
            max: self.max.sup(&o.max),
        }
    }

    /// Surface area (0 for an empty box).
    pub fn area(&self) -> f64 {
        let e = (self.max - self.min).sup(&V3::zeros());
        2.0 * (e.x * e.y + e.y * e.z + e.z * e.x)
    }

    pub fn center(&self) -> V3 {
        (self.min + self.max) * 0.5
    }

    pub fn intersects(&self, o: &Aabb) -> bool {
        (0..3).all(|i| self.min[i] <= o.max[i] && o.min[i] <= self.max[i])
    }

    /// Entry distance of a ray (with precomputed `1/d`) if it hits the box before `t_max`.
    #[inline]
    pub fn ray_entry(&self, o: &V3, inv_d: &V3, t_max: f64) -> Option<f64> {
        let mut t0 = 0.0f64;
        let mut t1 = t_max;
        for i in 0..3 {
            let a = (self.min[i] - o[i]) * inv_d[i];
            let b = (self.max[i] - o[i]) * inv_d[i];
            let (lo, hi) = if a < b { (a, b) } else { (b, a) };
            t0 = t0.max(lo);
            t1 = t1.min(hi);
        }
        (t0 <= t1).then_some(t0)
    }
}

/// A ray hit: distance along the (unit) ray, unit normal facing the ray origin, and
/// surface coordinates for texturing (leaves: position along/across the blade).
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
    pub surface: [f64; 2],
}

/// A shape with its world→local transforms precomputed, ready for queries.
#[derive(Clone, Debug)]
pub struct Solid {
    kind: SolidKind,
}

#[derive(Clone, Debug)]
enum SolidKind {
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
struct EdgeGroup {
    first: usize,
    last: usize,
    lo: V3,
    hi: V3,
}

/// Number of edge groups a leaf outline is split into for distance queries.
const OUTLINE_GROUPS: usize = 7;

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

    /// Nearest intersection of the ray `o + t·d` (`d` unit) with `t ∈ (t_min, t_max)`.
    #[inline]
    pub fn ray(&self, o: &V3, d: &V3, t_min: f64, t_max: f64) -> Option<Hit> {
        let hit = match &self.kind {
            SolidKind::Ellipsoid {
                center,
                rot,
                inv_radii,
                ..
            } => {
                let ol = (rot.tr_mul(&(o - center))).component_mul(inv_radii);
                let dl = (rot.tr_mul(d)).component_mul(inv_radii);
                let a = dl.norm_squared();
                let b = ol.dot(&dl);
                let c = ol.norm_squared() - 1.0;
                let h = b * b - a * c;
                if h < 0.0 {
                    return None;
                }
                let sq = h.sqrt();
                let mut t = (-b - sq) / a;
                if t <= t_min {
                    t = (-b + sq) / a;
                }
                if t <= t_min || t >= t_max {
                    return None;
                }
                let pl = ol + dl * t;
                let n = rot * pl.component_mul(inv_radii);
                Hit {
                    t,
                    normal: n.normalize(),
                    surface: [pl.z, pl.x.atan2(pl.y)],
                }
            }
            SolidKind::Capsule { a, b, radius } => {
                let t = ray_capsule(o, d, a, b, *radius)?;
                if t <= t_min || t >= t_max {
                    return None;
                }
                let p = o + d * t;
                let ba = b - a;
                let h = ((p - a).dot(&ba) / ba.norm_squared().max(1e-18)).clamp(0.0, 1.0);
                Hit {
                    t,
                    normal: (p - a - ba * h) / *radius,
                    surface: [h, 0.0],
                }
            }
            SolidKind::Cylinder { a, b, radius } => {
                let (t, n) = ray_cylinder(o, d, a, b, *radius)?;
                if t <= t_min || t >= t_max {
                    return None;
                }
                let p = o + d * t;
                Hit {
                    t,
                    normal: n,
                    surface: [p.z * 20.0, (p.x + p.y) * 20.0],
                }
            }
            SolidKind::Cuboid { center, rot, half } => {
                let ol = rot.tr_mul(&(o - center));
                let dl = rot.tr_mul(d);
                let mut t0 = f64::NEG_INFINITY;
                let mut t1 = f64::INFINITY;
                let mut axis = 0;
                let mut sign = 1.0;
                for i in 0..3 {
                    if dl[i].abs() < 1e-15 {
                        if ol[i].abs() > half[i] {
                            return None;
                        }
                        continue;
                    }
                    let inv = 1.0 / dl[i];
                    let mut ta = (-half[i] - ol[i]) * inv;
                    let mut tb = (half[i] - ol[i]) * inv;
                    let mut s = -1.0;
                    if ta > tb {
                        std::mem::swap(&mut ta, &mut tb);
                        s = 1.0;
                    }
                    if ta > t0 {
                        t0 = ta;
                        axis = i;
                        sign = s;
                    }
                    t1 = t1.min(tb);
                }
                if t0 > t1 || t0 <= t_min || t0 >= t_max {
                    return None;
                }
                let mut nl = V3::zeros();
                nl[axis] = sign;
                let pl = ol + dl * t0;
                let (u, v) = match axis {
                    0 => (pl.y, pl.z),
                    1 => (pl.x, pl.z),
                    _ => (pl.x, pl.y),
                };
                Hit {
                    t: t0,
                    normal: rot * nl,
                    surface: [u, v],
                }
            }
            SolidKind::Leaf {
                base,
                rot,
                length,
                width,
                teeth,
                tooth_depth,
                asymmetry,
                ..
            } => {
                let ol = rot.tr_mul(&(o - base));
                let dl = rot.tr_mul(d);
                if dl.z.abs() < 1e-12 {
                    return None;
                }
                let t = -ol.z / dl.z;
                if t <= t_min || t >= t_max {
                    return None;
                }
                let x = ol.x + dl.x * t;
                let y = ol.y + dl.y * t;
                let s = x / length;
                if !(0.0..=1.0).contains(&s) {
                    return None;
                }
                let hw = width * leaf_half_width(s, y, *teeth, *tooth_depth, *asymmetry);
                if y.abs() > hw {
                    return None;
                }
                let n = rot.column(2).into_owned();
                let n = if n.dot(d) > 0.0 { -n } else { n };
                Hit {
                    t,
                    normal: n,
                    surface: [s, y / (hw.max(1e-9))],
                }
            }
        };
        Some(hit)
    }

    /// Signed distance from a point (negative inside). Ellipsoids use the radial
    /// approximation (exact on the axes, within a few percent elsewhere for the mild
    /// eccentricities of fruit); leaves are unsigned (a blade has no inside).
    pub fn point_distance(&self, p: &V3) -> f64 {
        match &self.kind {
            SolidKind::Ellipsoid {
                center,
                rot,
                radii,
                inv_radii,
            } => {
                let pl = rot.tr_mul(&(p - center));
                let k = pl.component_mul(inv_radii).norm();
                if k < 1e-12 {
                    return -radii.min();
                }
                (1.0 - 1.0 / k) * pl.norm()
            }
            SolidKind::Capsule { a, b, radius } => point_segment_distance(p, a, b) - radius,
            SolidKind::Cylinder { a, b, radius } => {
                let ba = b - a;
                let len = ba.norm();
                let axis = ba / len;
                let pa = p - a;
                let y = pa.dot(&axis);
                let radial = (pa - axis * y).norm() - radius;
                let axial = (y - len * 0.5).abs() - len * 0.5;
                let outside = (radial.max(0.0).powi(2) + axial.max(0.0).powi(2)).sqrt();
                outside + radial.max(axial).min(0.0)
            }
            SolidKind::Cuboid { center, rot, half } => {
                let q = rot.tr_mul(&(p - center)).abs() - half;
                q.sup(&V3::zeros()).norm() + q.max().min(0.0)
            }
            SolidKind::Leaf {
                base, rot, outline, ..
            } => {
                let pl = rot.tr_mul(&(p - base));
                if self.leaf_contains(pl.x, pl.y) {
                    return pl.z.abs();
                }
                let mut best = f64::INFINITY;
                for w in outline.windows(2) {
                    let a = V3::new(w[0][0], w[0][1], 0.0);
                    let b = V3::new(w[1][0], w[1][1], 0.0);
                    best = best.min(point_segment_distance(&pl, &a, &b));
                }
                best
            }
        }
    }

    /// Distance from the segment `al`–`bl` (in the leaf's local frame) to the blade:
    /// zero if it crosses the blade, else the nearest of its endpoints above the blade
    /// and the outline's edges. Groups of edges whose box is farther than the best so
    /// far, or farther than `cutoff`, are skipped (the minimum is unchanged within
    /// `cutoff`; beyond it any value above `cutoff` may be returned).
    fn leaf_segment_distance(&self, al: &V3, bl: &V3, cutoff: f64) -> f64 {
        let SolidKind::Leaf {
            outline, groups, ..
        } = &self.kind
        else {
            return f64::INFINITY;
        };
        // Crossing the blade plane inside the outline.
        if al.z * bl.z <= 0.0 && (al.z - bl.z).abs() > 1e-15 {
            let t = al.z / (al.z - bl.z);
            let p = al + (bl - al) * t;
            if self.leaf_contains(p.x, p.y) {
                return 0.0;
            }
        }
        let mut best = f64::INFINITY;
        for p in [al, bl] {
            if self.leaf_contains(p.x, p.y) {
                best = best.min(p.z.abs());
            }
        }
        let mut gaps = [(0.0, 0usize); OUTLINE_GROUPS];
        for (k, g) in groups.iter().enumerate() {
            gaps[k] = (local_box_gap(al, bl, &g.lo, &g.hi), k);
        }
        gaps.sort_unstable_by(|x, y| x.0.total_cmp(&y.0));
        for (gap, k) in gaps {
            // Bounds carry rounding; only skip what they clear by a margin.
            if gap - 1e-9 >= best.min(cutoff) {
                break;
            }
            let g = &groups[k];
            for w in outline[g.first..=g.last].windows(2) {
                let c = V3::new(w[0][0], w[0][1], 0.0);
                let d = V3::new(w[1][0], w[1][1], 0.0);
                best = best.min(segment_segment_distance(al, bl, &c, &d));
            }
        }
        best
    }

    fn leaf_contains(&self, x: f64, y: f64) -> bool {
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

    /// Like [`Solid::segment_distance`], but only exact up to `limit`: when the
    /// distance exceeds `limit` it may return any value above `limit`. Cheap lower
    /// bounds come first (bounding sphere of `bound`; the shape's own box in its local
    /// frame; for a leaf its plane and blade rectangle; for a cylinder its enclosing
    /// capsule); a shape is measured exactly only when no bound rules it out, so the
    /// result within `limit` is that of `segment_distance`.
    pub fn segment_distance_within(&self, a: &V3, b: &V3, limit: f64, bound: &Aabb) -> f64 {
        self.segment_distance_pruned(a, b, limit, limit, bound)
    }

    /// [`Solid::segment_distance_within`] with the bounding-sphere test of `bound` at
    /// `box_limit` and the shape's own bounds at `limit ≤ box_limit`. (A leaf's `bound`
    /// is the box of its sampled outline, which the exact blade can overhang by a few
    /// millimetres: only the tests on the exact shape may use the tighter limit, so the
    /// result is exactly that of `segment_distance_within(.., box_limit, ..)` wherever it
    /// is at most `limit`.)
    pub(crate) fn segment_distance_pruned(
        &self,
        a: &V3,
        b: &V3,
        box_limit: f64,
        limit: f64,
        bound: &Aabb,
    ) -> f64 {
        let c = bound.center();
        let r = 0.5 * (bound.max - bound.min).norm();
        let lower = point_segment_distance(&c, a, b) - r;
        if lower > box_limit {
            return lower;
        }
        // Bounds are only trusted when they clear `limit` by more than rounding.
        let cull = limit + 1e-9;
        let lower = match &self.kind {
            SolidKind::Ellipsoid {
                center, rot, radii, ..
            } => local_box_gap(
                &rot.tr_mul(&(a - center)),
                &rot.tr_mul(&(b - center)),
                &-radii,
                radii,
            ),
            SolidKind::Cuboid { center, rot, half } => local_box_gap(
                &rot.tr_mul(&(a - center)),
                &rot.tr_mul(&(b - center)),
                &-half,
                half,
            ),
            SolidKind::Cylinder {
                a: ca,
                b: cb,
                radius,
            } => segment_segment_distance(a, b, ca, cb) - radius,
            SolidKind::Leaf {
                base, rot, rect, ..
            } => {
                let za = rot.column(2).dot(&(a - base));
                let zb = rot.column(2).dot(&(b - base));
                if za * zb > 0.0 && za.abs().min(zb.abs()) > limit {
                    return za.abs().min(zb.abs());
                }
                let al = rot.tr_mul(&(a - base));
                let bl = rot.tr_mul(&(b - base));
                let gap = local_box_gap(&al, &bl, &rect[0], &rect[1]);
                if gap > cull {
                    return gap;
                }
                return self.leaf_segment_distance(&al, &bl, cull);
            }
            SolidKind::Capsule { .. } => f64::NEG_INFINITY,
        };
        if lower > cull {
            return lower;
        }
        self.segment_distance(a, b)
    }

    /// Signed distance between this shape and the segment `a`–`b` (a capsule's core:
    /// subtract its radius for the capsule's clearance).
    pub fn segment_distance(&self, a: &V3, b: &V3) -> f64 {
        match &self.kind {
            SolidKind::Capsule {
                a: ca,
                b: cb,
                radius,
            } => segment_segment_distance(a, b, ca, cb) - radius,
            SolidKind::Leaf { base, rot, .. } => self.leaf_segment_distance(
                &rot.tr_mul(&(a - base)),
                &rot.tr_mul(&(b - base)),
                f64::INFINITY,
            ),
            _ => {
                // Convex shape: the signed distance along the segment is convex in t.
                let f = |t: f64| self.point_distance(&(a + (b - a) * t));
                golden_min(f, (b - a).norm())
            }
        }
    }
}

/// Lower bound on the distance from the segment `a`–`b` to any point of the box
/// `lo..hi` (same frame): per axis, the gap both endpoints leave on the same side.
#[inline]
fn local_box_gap(a: &V3, b: &V3, lo: &V3, hi: &V3) -> f64 {
    let mut sq = 0.0;
    for i in 0..3 {
        let g = if a[i] < lo[i] && b[i] < lo[i] {
            lo[i] - a[i].max(b[i])
        } else if a[i] > hi[i] && b[i] > hi[i] {
            a[i].min(b[i]) - hi[i]
        } else {
            0.0
        };
        sq += g * g;
    }
    sq.sqrt()
}

/// Minimum of a convex function on `[0, 1]`, to a resolution of ~0.1 mm over `length`.
fn golden_min(f: impl Fn(f64) -> f64, length: f64) -> f64 {
    let fa = f(0.0);
    let fb = f(1.0);
    if length < 1e-4 {
        return fa.min(fb);
    }
    const INV_PHI: f64 = 0.618_033_988_749_895;
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let mut x1 = hi - INV_PHI * (hi - lo);
    let mut x2 = lo + INV_PHI * (hi - lo);
    let mut f1 = f(x1);
    let mut f2 = f(x2);
    while (hi - lo) * length > 1e-4 {
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - INV_PHI * (hi - lo);
            f1 = f(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + INV_PHI * (hi - lo);
            f2 = f(x2);
        }
    }
    fa.min(fb).min(f1).min(f2)
}

pub fn point_segment_distance(p: &V3, a: &V3, b: &V3) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// Distance between segments `p1q1` and `p2q2` (Ericson, Real-Time Collision Detection §5.1.9).
pub fn segment_segment_distance(p1: &V3, q1: &V3, p2: &V3, q2: &V3) -> f64 {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    let eps = 1e-15;
    let (s, t);
    if a <= eps && e <= eps {
        return r.norm();
    }
    if a <= eps {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > eps {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p1 + d1 * s) - (p2 + d2 * t)).norm()
}

/// Ray–capsule (Quílez's closed form), `d` unit; `None` on a miss.
fn ray_capsule(o: &V3, d: &V3, a: &V3, b: &V3, r: f64) -> Option<f64> {
    let ba = b - a;
    let oa = o - a;
    let baba = ba.norm_squared();
    let bard = ba.dot(d);
    let baoa = ba.dot(&oa);
    let rdoa = d.dot(&oa);
    let oaoa = oa.norm_squared();
    let ka = baba - bard * bard;
    let kb = baba * rdoa - baoa * bard;
    let kc = baba * oaoa - baoa * baoa - r * r * baba;
    if ka > 1e-12 {
        let h = kb * kb - ka * kc;
        if h < 0.0 {
            return None;
        }
        let t = (-kb - h.sqrt()) / ka;
        let y = baoa + t * bard;
        if y > 0.0 && y < baba {
            return Some(t);
        }
        let oc = if y <= 0.0 { oa } else { o - b };
        return ray_sphere_center(&oc, d, r);
    }
    // Ray parallel to the axis: the nearer cap decides.
    let ta = ray_sphere_center(&oa, d, r);
    let tb = ray_sphere_center(&(o - b), d, r);
    match (ta, tb) {
        (Some(x), Some(y)) => Some(x.min(y)),
        (x, y) => x.or(y),
    }
}

/// Entry distance of a unit ray into a sphere, `oc` = origin − centre.
fn ray_sphere_center(oc: &V3, d: &V3, r: f64) -> Option<f64> {
    let b = oc.dot(d);
    let c = oc.norm_squared() - r * r;
    let h = b * b - c;
    (h >= 0.0).then(|| -b - h.sqrt())
}

/// Ray–capped cylinder (Quílez), returns `(t, outward normal)`.
fn ray_cylinder(o: &V3, d: &V3, a: &V3, b: &V3, r: f64) -> Option<(f64, V3)> {
    let ba = b - a;
    let oc = o - a;
    let baba = ba.norm_squared();
    let bard = ba.dot(d);
    let baoc = ba.dot(&oc);
    let k2 = baba - bard * bard;
    let k1 = baba * oc.dot(d) - baoc * bard;
    let k0 = baba * oc.norm_squared() - baoc * baoc - r * r * baba;
    let h = k1 * k1 - k2 * k0;
    if h < 0.0 {
        return None;
    }
    let h = h.sqrt();
    if k2.abs() > 1e-12 {
        let t = (-k1 - h) / k2;
        let y = baoc + t * bard;
        if y > 0.0 && y < baba {
            return Some((t, (oc + d * t - ba * y / baba) / r));
        }
        if bard.abs() < 1e-15 {
            return None;
        }
        let tc = (if y < 0.0 { 0.0 } else { baba } - baoc) / bard;
        if (k1 + k2 * tc).abs() < h {
            let n = ba * y.signum() / baba.sqrt();
            return Some((tc, n));
        }
        return None;
    }
    // Ray along the axis: hits the nearer cap if inside the radius.
    if k0 > 0.0 || bard.abs() < 1e-15 {
        return None;
    }
    let t_a = -baoc / bard;
    let t_b = (baba - baoc) / bard;
    let (t, n) = if t_a < t_b {
        (t_a, -ba / baba.sqrt())
    } else {
        (t_b, ba / baba.sqrt())
    };
    Some((t, n))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn q() -> UnitQuaternion<f64> {
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.7)
    }

    #[test]
    fn ray_hits_match_point_distance_zero() {
        let shapes = [
            Shape::Ellipsoid {
                center: V3::new(1.0, 0.1, 0.0),
                rotation: q(),
                radii: V3::new(0.05, 0.04, 0.06),
            },
            Shape::Capsule {
                a: V3::new(1.0, -0.1, -0.1),
                b: V3::new(1.1, 0.1, 0.2),
                radius: 0.02,
            },
            Shape::Cylinder {
                a: V3::new(1.0, 0.0, -0.2),
                b: V3::new(1.0, 0.0, 0.1),
                radius: 0.08,
            },
            Shape::Cuboid {
                center: V3::new(1.2, 0.0, 0.0),
                rotation: q(),
                half: V3::new(0.1, 0.2, 0.05),
            },
        ];
        let o = V3::zeros();
        for s in &shapes {
            let solid = Solid::new(s);
            let c = solid.aabb().center();
            let d = c.normalize();
            let hit = solid.ray(&o, &d, 0.0, 10.0).expect("aimed at centre");
            let p = o + d * hit.t;
            assert!(solid.point_distance(&p).abs() < 1e-3, "{s:?}");
            assert!(hit.normal.dot(&d) < 0.0, "normal faces the ray");
            assert!(solid.point_distance(&(p - d * 0.01)) > 0.0);
            assert!(solid.point_distance(&(p + d * 0.005)) < 0.0);
        }
    }

    #[test]
    fn leaf_blocks_a_crossing_segment_only() {
        let leaf = Solid::new(&Shape::Leaf {
            base: V3::zeros(),
            rotation: UnitQuaternion::identity(),
            length: 0.1,
            width: 0.06,
            teeth: 6,
            tooth_depth: 0.2,
            asymmetry: 0.1,
        });
        let through = leaf.segment_distance(&V3::new(0.04, 0.0, -0.1), &V3::new(0.04, 0.0, 0.1));
        assert_eq!(through, 0.0);
        let beside = leaf.segment_distance(&V3::new(0.04, 0.1, -0.1), &V3::new(0.04, 0.1, 0.1));
        assert!(beside > 0.05 && beside < 0.1, "{beside}");
        let above = leaf.segment_distance(&V3::new(0.02, 0.0, 0.03), &V3::new(0.06, 0.0, 0.05));
        assert!((above - 0.03).abs() < 1e-9);
        let hit = leaf.ray(&V3::new(0.04, 0.0, 1.0), &V3::new(0.0, 0.0, -1.0), 0.0, 5.0);
        assert!((hit.unwrap().t - 1.0).abs() < 1e-12);
        assert!(
            leaf.ray(
                &V3::new(0.04, 0.05, 1.0),
                &V3::new(0.0, 0.0, -1.0),
                0.0,
                5.0
            )
            .is_none()
        );
    }

    #[test]
    fn convex_segment_distance_is_exact_for_a_box() {
        let b = Solid::new(&Shape::Cuboid {
            center: V3::zeros(),
            rotation: UnitQuaternion::identity(),
            half: V3::new(0.1, 0.1, 0.1),
        });
        let d = b.segment_distance(&V3::new(-1.0, 0.0, 0.3), &V3::new(1.0, 0.0, 0.3));
        assert!((d - 0.2).abs() < 1e-4, "{d}");
        let d = b.segment_distance(&V3::new(-1.0, 0.0, 0.0), &V3::new(1.0, 0.0, 0.0));
        assert!(d < -0.09, "{d}");
    }
}
