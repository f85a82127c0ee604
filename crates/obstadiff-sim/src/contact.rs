//! Robot–scene contact and clearance queries.
//!
//! Every robot part is a capsule ([`crate::arm::ArmFrames::capsules`]); each is tested
//! against the scene primitives its (inflated) box overlaps in the BVH. Distances are
//! signed: a negative distance is a penetration of that depth.

use crate::arm::Capsule;
use crate::geometry::V3;
use crate::scene::Role;
use crate::world::World;

/// The deepest contact of one robot part with one kind of obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PartContact {
    pub part: &'static str,
    pub role: Role,
    /// Penetration depth, metres (> 0).
    pub depth: f64,
}

/// Result of checking one arm configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct Contacts {
    /// Contacts, at most one per (part, role): the deepest.
    pub contacts: Vec<PartContact>,
    /// Smallest signed distance of any part to any obstacle, capped at the query reach.
    pub min_clearance: f64,
    /// The tool tip is within the touch distance of the fruit.
    pub target_touched: bool,
}

/// Checks the parts against every non-target primitive, measuring clearance up to
/// `reach`; the tip touches the fruit within `touch` of its surface.
pub fn check(world: &World, parts: &[Capsule], tip: &V3, reach: f64, touch: f64) -> Contacts {
    let mut contacts: Vec<PartContact> = Vec::new();
    let mut min_clearance = reach;
    for c in parts {
        // Only distances below the clearance so far, or penetrations, change the result.
        world.capsule_distances_below(&c.a, &c.b, c.radius, reach, |id, d| {
            min_clearance = min_clearance.min(d);
            if d < 0.0 {
                let role = world.scene().primitives[id].role;
                match contacts
                    .iter_mut()
                    .find(|k| k.part == c.name && k.role == role)
                {
                    Some(k) => k.depth = k.depth.max(-d),
                    None => contacts.push(PartContact {
                        part: c.name,
                        role,
                        depth: -d,
                    }),
                }
            }
            min_clearance.max(0.0)
        });
    }
    Contacts {
        contacts,
        min_clearance,
        target_touched: world.fruit_distance(tip) <= touch,
    }
}

/// Smallest signed distance from the parts to the obstacles (all non-target
/// primitives), or `reach` if nothing is nearer.
pub fn clearance(world: &World, parts: &[Capsule], reach: f64) -> f64 {
    let mut best = reach;
    for c in parts {
        world.capsule_distances_below(&c.a, &c.b, c.radius, reach, |_, d| {
            best = best.min(d);
            best
        });
    }
    best
}

/// Whether any part comes closer than `margin` to an obstacle.
pub fn collides(world: &World, parts: &[Capsule], margin: f64) -> bool {
    parts.iter().any(|c| {
        let mut hit = false;
        world.capsule_distances_below(&c.a, &c.b, c.radius, margin, |_, d| {
            hit |= d < margin;
            if hit { f64::NEG_INFINITY } else { margin }
        });
        hit
    })
}
