//! Ray casts against the analytic shapes (the camera's primary rays): closed forms per
//! shape, nearest hit within `(t_min, t_max)` with its normal and surface coordinates.

use super::V3;
use super::shape::leaf_half_width;
use super::solid::{Solid, SolidKind};

/// A ray hit: distance along the (unit) ray, unit normal facing the ray origin, and
/// surface coordinates for texturing (leaves: position along/across the blade).
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    pub t: f64,
    pub normal: V3,
    pub surface: [f64; 2],
}

impl Solid {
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
    use crate::geometry::Shape;
    use nalgebra::UnitQuaternion;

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
}
