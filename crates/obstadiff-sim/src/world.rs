//! A scene compiled for queries: precomputed solids, BVHs, and the side tables
//! (labels, roles, appearances) that the camera and the contact checks read.
//!
//! Large primitives (walls, floor, bench, poles, long wires) live in their own BVH:
//! mixed with the small plant parts their boxes would inflate every node they share,
//! and each ray would visit most of the tree.

use crate::bvh::Bvh;
use crate::geometry::{Aabb, Hit, Shape, Solid, V3};
use crate::scene::{Fruit, Role, Scene};

/// Primitives whose bounding box has a longer diagonal than this go into the large BVH.
const LARGE_DIAGONAL_M: f64 = 0.6;

/// The scene, ready for ray casts and distance queries.
#[derive(Clone, Debug)]
pub struct World {
    scene: Scene,
    solids: Vec<Solid>,
    boxes: Vec<Aabb>,
    /// Over the small primitives; ids are indices into `small_ids`.
    small: Bvh,
    small_ids: Vec<usize>,
    /// Over the large primitives; ids are indices into `large_ids`.
    large: Bvh,
    large_ids: Vec<usize>,
    /// Capsule radius of each primitive (0 for other shapes): thin-structure dropout.
    thin_radius: Vec<f64>,
    /// Primitives of the fruit (body and calyx).
    target_ids: Vec<usize>,
}

impl World {
    pub fn new(scene: Scene) -> Self {
        let solids: Vec<Solid> = scene
            .primitives
            .iter()
            .map(|p| Solid::new(&p.shape))
            .collect();
        let boxes: Vec<Aabb> = solids.iter().map(Solid::aabb).collect();
        let is_large = |b: &Aabb| (b.max - b.min).norm() > LARGE_DIAGONAL_M;
        let small_ids: Vec<usize> = (0..boxes.len()).filter(|&i| !is_large(&boxes[i])).collect();
        let large_ids: Vec<usize> = (0..boxes.len()).filter(|&i| is_large(&boxes[i])).collect();
        let pick = |ids: &[usize]| ids.iter().map(|&i| boxes[i]).collect::<Vec<_>>();
        let thin_radius = scene
            .primitives
            .iter()
            .map(|p| match p.shape {
                Shape::Capsule { radius, .. } => radius,
                _ => 0.0,
            })
            .collect();
        let target_ids = (0..solids.len())
            .filter(|&i| scene.primitives[i].role == Role::Target)
            .collect();
        World {
            target_ids,
            small: Bvh::build(&pick(&small_ids)),
            large: Bvh::build(&pick(&large_ids)),
            small_ids,
            large_ids,
            boxes,
            solids,
            scene,
            thin_radius,
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn fruit(&self) -> &Fruit {
        &self.scene.fruit
    }

    pub fn solid(&self, id: usize) -> &Solid {
        &self.solids[id]
    }

    /// Bounding box of primitive `id`.
    pub fn aabb(&self, id: usize) -> &Aabb {
        &self.boxes[id]
    }

    /// Number of primitives.
    pub fn len(&self) -> usize {
        self.solids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.solids.is_empty()
    }

    pub(crate) fn thin_radius(&self, id: usize) -> f64 {
        self.thin_radius[id]
    }

    /// Nearest primitive hit by the unit ray `o + t·d`, `t < t_max`.
    #[inline]
    pub fn cast_ray(&self, o: &V3, d: &V3, t_max: f64) -> Option<(usize, Hit)> {
        let mut best: Option<(usize, f64)> = None;
        let mut t_best = t_max;
        for (bvh, ids) in [
            (&self.small, &self.small_ids),
            (&self.large, &self.large_ids),
        ] {
            if let Some((k, t)) = bvh.cast(o, d, t_best, |k, t| {
                self.solids[ids[k]].ray(o, d, 1e-6, t).map(|h| h.t)
            }) {
                best = Some((ids[k], t));
                t_best = t;
            }
        }
        let (id, t) = best?;
        self.solids[id]
            .ray(o, d, 1e-6, t * (1.0 + 1e-9) + 1e-9)
            .map(|h| (id, h))
    }

    /// Calls `f(id, distance)` for every non-target primitive within `reach` of the
    /// capsule `a`–`b` of `radius` (distance is signed: negative = penetration depth).
    pub fn capsule_distances(
        &self,
        a: &V3,
        b: &V3,
        radius: f64,
        reach: f64,
        mut f: impl FnMut(usize, f64),
    ) {
        self.capsule_distances_below(a, b, radius, reach, |id, d| {
            f(id, d);
            reach
        });
    }

    /// Like [`World::capsule_distances`], but `f` returns a cutoff (≤ `reach`): later
    /// primitives farther than the smallest cutoff returned so far are skipped without
    /// their exact distance. Visiting order and the distances reported are those of
    /// `capsule_distances`; only primitives beyond the cutoff go unreported.
    pub(crate) fn capsule_distances_below(
        &self,
        a: &V3,
        b: &V3,
        radius: f64,
        reach: f64,
        mut f: impl FnMut(usize, f64) -> f64,
    ) {
        let query = Aabb::around_points(&[*a, *b], radius + reach);
        let mut cutoff = reach;
        for (bvh, ids) in [
            (&self.small, &self.small_ids),
            (&self.large, &self.large_ids),
        ] {
            bvh.overlapping(&query, |k| {
                let id = ids[k];
                if self.scene.primitives[id].role == Role::Target {
                    return;
                }
                let d = self.solids[id].segment_distance_pruned(
                    a,
                    b,
                    radius + reach,
                    radius + cutoff,
                    &self.boxes[id],
                ) - radius;
                if d <= cutoff {
                    cutoff = cutoff.min(f(id, d));
                }
            });
        }
    }

    /// Signed distance from a point to the fruit (body and calyx).
    pub fn fruit_distance(&self, p: &V3) -> f64 {
        self.target_ids
            .iter()
            .map(|&id| self.solids[id].point_distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    #[test]
    fn bvh_ray_cast_equals_brute_force() {
        let t = crate::trials::trial("tag:5".parse().unwrap(), 11).unwrap();
        let world = World::new(t.scene());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let o = V3::new(0.3, 0.0, 0.25);
        for _ in 0..2000 {
            let d = V3::new(
                1.0,
                rng.random_range(-0.8..0.8),
                rng.random_range(-0.8..0.6),
            )
            .normalize();
            let brute = (0..world.len())
                .filter_map(|i| world.solid(i).ray(&o, &d, 1e-6, 30.0).map(|h| (i, h.t)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let fast = world.cast_ray(&o, &d, 30.0).map(|(i, h)| (i, h.t));
            match (brute, fast) {
                (Some(a), Some(b)) => assert!((a.1 - b.1).abs() < 1e-9, "{a:?} {b:?}"),
                (a, b) => assert_eq!(a.map(|x| x.0), b.map(|x| x.0)),
            }
        }
    }
}
