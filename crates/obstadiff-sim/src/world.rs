//! A scene compiled for queries: precomputed solids, a BVH, and the side tables
//! (labels, roles, appearances) that the camera and the contact checks read.

use crate::bvh::Bvh;
use crate::geometry::{Aabb, Hit, Shape, Solid, V3};
use crate::scene::{Fruit, Role, Scene};

/// The scene, ready for ray casts and distance queries.
#[derive(Clone, Debug)]
pub struct World {
    scene: Scene,
    solids: Vec<Solid>,
    bvh: Bvh,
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
            bvh: Bvh::build(&boxes),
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

    pub(crate) fn thin_radius(&self, id: usize) -> f64 {
        self.thin_radius[id]
    }

    /// Nearest primitive hit by the unit ray `o + t·d`, `t < t_max`.
    #[inline]
    pub fn cast_ray(&self, o: &V3, d: &V3, t_max: f64) -> Option<(usize, Hit)> {
        let (id, _) = self.bvh.cast(o, d, t_max, |id, t_best| {
            self.solids[id].ray(o, d, 1e-6, t_best).map(|h| h.t)
        })?;
        self.solids[id].ray(o, d, 1e-6, t_max).map(|h| (id, h))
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
        let query = Aabb::around_points(&[*a, *b], radius + reach);
        self.bvh.overlapping(&query, |id| {
            if self.scene.primitives[id].role == Role::Target {
                return;
            }
            let d = self.solids[id].segment_distance(a, b) - radius;
            if d <= reach {
                f(id, d);
            }
        });
    }

    /// Signed distance from a point to the fruit (body and calyx).
    pub fn fruit_distance(&self, p: &V3) -> f64 {
        self.target_ids
            .iter()
            .map(|&id| self.solids[id].point_distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}
