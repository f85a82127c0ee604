//! Axis-aligned bounding boxes: union, surface area, overlap and ray entry (the BVH's
//! queries).

use super::V3;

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
