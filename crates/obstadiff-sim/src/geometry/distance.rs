//! Signed distances of a shape to a point and to a segment (an arm capsule's core), exact
//! or pruned by cheap lower bounds; the segment–segment and point–segment closed forms.

use super::solid::{OUTLINE_GROUPS, Solid, SolidKind};
use super::{Aabb, V3};

impl Solid {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Shape;
    use nalgebra::UnitQuaternion;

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
