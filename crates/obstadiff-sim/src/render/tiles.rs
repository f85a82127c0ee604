//! Per-tile candidate lists of the primary rays (see [`super`]): every primitive's box is
//! projected once per frame and entered, with a per-row coverage mask, in the 16×16-pixel
//! tiles it covers, sorted by its distance from the camera.

use obstadiff_core::Pose;
use rayon::prelude::*;

use super::camera::Intrinsics;
use crate::geometry::{Hit, V3};
use crate::world::World;

/// Rays are traced no farther than this, metres.
pub(super) const FAR: f64 = 30.0;

const TILE: u32 = 16;

/// Screen-space slack around a primitive's projected oriented box, pixels (covers the
/// rounding of projection and ray tests many times over).
const COVER_SLACK_PX: f64 = 0.5;
/// Oriented boxes are clipped at this depth in front of the camera, metres.
const CLIP_Z: f64 = 1e-4;

/// A primitive in one tile's candidate list: its distance from the camera (the sort
/// key) and, per pixel row of the tile, the columns its projection may cover.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    near: f64,
    id: u32,
    rows: [u16; TILE as usize],
}

/// Per-tile candidate lists, each sorted by `near` (then id).
///
/// A primitive enters the tiles its box's screen rectangle covers, as before the
/// coverage masks existed; the masks only drop pixels that its oriented box's projection
/// misses by more than [`COVER_SLACK_PX`], whose rays cannot hit it. The primitives a
/// ray tests, their order and so every pixel are unchanged; only misses are skipped.
pub(super) struct Tiles {
    cols: u32,
    lists: Vec<Vec<Candidate>>,
}

impl Tiles {
    pub(super) fn build(world: &World, camera: &Pose, intr: &Intrinsics) -> Self {
        let cols = intr.width.div_ceil(TILE);
        let rows = intr.height.div_ceil(TILE);
        let placed: Vec<Vec<(u32, Candidate)>> = (0..world.len())
            .into_par_iter()
            .map(|id| place(world, id, camera, intr))
            .collect();
        let mut lists = vec![Vec::new(); (cols * rows) as usize];
        for (tile, c) in placed.into_iter().flatten() {
            lists[tile as usize].push(c);
        }
        lists.par_iter_mut().for_each(|l| {
            l.sort_by(|a, b| a.near.total_cmp(&b.near).then(a.id.cmp(&b.id)));
        });
        Tiles { cols, lists }
    }

    /// Nearest hit of the ray through pixel `(i, j)`.
    #[inline]
    pub(super) fn cast(
        &self,
        world: &World,
        o: &V3,
        d: &V3,
        i: u32,
        j: u32,
    ) -> Option<(usize, Hit)> {
        let list = &self.lists[((j / TILE) * self.cols + i / TILE) as usize];
        let (row, bit) = ((j % TILE) as usize, 1u16 << (i % TILE));
        let mut best: Option<(usize, Hit)> = None;
        let mut t_best = FAR;
        for f in list {
            if f.near >= t_best {
                break;
            }
            if f.rows[row] & bit == 0 {
                continue;
            }
            let id = f.id as usize;
            if let Some(hit) = world.solid(id).ray(o, d, 1e-6, t_best) {
                t_best = hit.t;
                best = Some((id, hit));
            }
        }
        best
    }
}

/// The tiles primitive `id` may cover, each with its candidate entry.
fn place(world: &World, id: usize, camera: &Pose, intr: &Intrinsics) -> Vec<(u32, Candidate)> {
    let cols = intr.width.div_ceil(TILE);
    let inv = camera.inverse();
    let (w, h) = (intr.width, intr.height);
    let mut placed = Vec::new();
    let b = world.aabb(id);
    let mut zmin = f64::INFINITY;
    let mut zmax = f64::NEG_INFINITY;
    let (mut umin, mut vmin, mut umax, mut vmax) = (
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    );
    for k in 0..8 {
        let corner = V3::new(
            if k & 1 == 0 { b.min.x } else { b.max.x },
            if k & 2 == 0 { b.min.y } else { b.max.y },
            if k & 4 == 0 { b.min.z } else { b.max.z },
        );
        let p = inv.rotation * corner + inv.position;
        zmin = zmin.min(p.z);
        zmax = zmax.max(p.z);
        if p.z > 1e-6 {
            let u = intr.fx * p.x / p.z + intr.cx;
            let v = intr.fy * p.y / p.z + intr.cy;
            umin = umin.min(u);
            umax = umax.max(u);
            vmin = vmin.min(v);
            vmax = vmax.max(v);
        }
    }
    if zmax <= 1e-6 {
        return placed; // Entirely behind the camera.
    }
    // A box reaching behind the image plane may cover any pixel.
    let (u0, v0, u1, v1) = if zmin <= 1e-3 {
        (0, 0, w - 1, h - 1)
    } else {
        if umax < 0.0 || vmax < 0.0 || umin >= f64::from(w) || vmin >= f64::from(h) {
            return placed;
        }
        let lo = |x: f64| x.floor().max(0.0) as u32;
        (lo(umin), lo(vmin), lo(umax).min(w - 1), lo(vmax).min(h - 1))
    };
    let c = camera.position;
    let near = (c - c.sup(&b.min).inf(&b.max)).norm();
    // Column span [first, last] of each pixel row v0..=v1 (empty: first > last).
    let mut spans = Vec::with_capacity((v1 - v0 + 1) as usize);
    let full = (i64::from(u0), i64::from(u1));
    // A point nearer than this to the camera that a pixel's ray reaches has z ≥ CLIP_Z.
    let clip_near = CLIP_Z
        * (1.0 + (f64::from(w) / intr.fx).powi(2) + (f64::from(h) / intr.fy).powi(2)).sqrt()
        * 2.0;
    // Distance to the oriented box (the primitive's own box may not hold all of a leaf's
    // teeth).
    let (oc, axes, half) = world.solid(id).oriented_box();
    let local = axes.tr_mul(&(c - oc));
    let box_near = (local - local.sup(&-half).inf(&half)).norm();
    if box_near > clip_near {
        match projected_hull(world, id, &inv, intr) {
            Some(hull) => row_spans(&hull, v0, v1, full, &mut spans),
            None => return placed, // No part in front of the camera.
        }
    } else {
        spans.extend((v0..=v1).map(|_| full));
    }
    for ty in v0 / TILE..=v1 / TILE {
        // Rows of this band within v0..=v1 and the columns they span.
        let (r0, r1) = ((ty * TILE).max(v0), (ty * TILE + TILE - 1).min(v1));
        let band = &spans[(r0 - v0) as usize..=(r1 - v0) as usize];
        let (lo, hi) = band
            .iter()
            .filter(|(a, z)| a <= z)
            .fold((i64::MAX, i64::MIN), |(lo, hi), &(a, z)| {
                (lo.min(a), hi.max(z))
            });
        if lo > hi {
            continue;
        }
        for tx in (lo as u32) / TILE..=(hi as u32) / TILE {
            let mut cand = Candidate {
                near,
                id: id as u32,
                rows: [0; TILE as usize],
            };
            let x0 = i64::from(tx * TILE);
            let mut any = 0u16;
            for (k, &(a, z)) in band.iter().enumerate() {
                let (a, z) = ((a - x0).max(0), (z - x0).min(i64::from(TILE) - 1));
                if a <= z {
                    let row = &mut cand.rows[(r0 - ty * TILE) as usize + k];
                    *row = (((1u32 << (z - a + 1)) - 1) << a) as u16;
                    any |= *row;
                }
            }
            if any != 0 {
                placed.push((ty * cols + tx, cand));
            }
        }
    }
    placed
}

/// Convex hull (counter-clockwise, in pixel coordinates) of the projection of the part
/// of primitive `id`'s oriented box at depth ≥ [`CLIP_Z`]; `None` if there is none.
fn projected_hull(
    world: &World,
    id: usize,
    inv: &Pose,
    intr: &Intrinsics,
) -> Option<Vec<[f64; 2]>> {
    let (center, axes, half) = world.solid(id).oriented_box();
    let corners: [V3; 8] = std::array::from_fn(|k| {
        let s = |bit: usize| if k & bit == 0 { -1.0 } else { 1.0 };
        let p = center + axes * V3::new(s(1) * half.x, s(2) * half.y, s(4) * half.z);
        inv.rotation * p + inv.position
    });
    let project = |p: &V3| [intr.fx * p.x / p.z + intr.cx, intr.fy * p.y / p.z + intr.cy];
    let mut pts: Vec<[f64; 2]> = Vec::with_capacity(20);
    for p in &corners {
        if p.z >= CLIP_Z {
            pts.push(project(p));
        }
    }
    // Box edges join corners that differ in one bit; add their crossings of z = CLIP_Z.
    for a in 0..8 {
        for bit in [1, 2, 4] {
            let b = a | bit;
            if b == a {
                continue;
            }
            let (pa, pb) = (&corners[a], &corners[b]);
            if (pa.z < CLIP_Z) != (pb.z < CLIP_Z) {
                let t = (CLIP_Z - pa.z) / (pb.z - pa.z);
                let mut p = pa + (pb - pa) * t;
                p.z = CLIP_Z;
                pts.push(project(&p));
            }
        }
    }
    if pts.is_empty() {
        return None;
    }
    Some(convex_hull(pts))
}

/// Andrew's monotone chain; counter-clockwise, without repeated points.
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: &[f64; 2], a: &[f64; 2], b: &[f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for p in iter {
            while hull.len() >= start + 2
                && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(*p);
        }
        hull.pop();
    }
    hull
}

/// Column spans of the pixel rows `v0..=v1` that the convex polygon `hull` may cover:
/// per row, the columns whose pixel squares (widened by [`COVER_SLACK_PX`]) meet the
/// polygon within the row (also widened), clamped to `cols`; empty when first > last.
fn row_spans(hull: &[[f64; 2]], v0: u32, v1: u32, cols: (i64, i64), out: &mut Vec<(i64, i64)>) {
    let rows = (v1 - v0 + 1) as usize;
    let mut x = vec![(f64::INFINITY, f64::NEG_INFINITY); rows];
    let n = hull.len();
    for k in 0..n {
        let (p, q) = (hull[k], hull[(k + 1) % n]);
        let (lo, hi) = (p[1].min(q[1]), p[1].max(q[1]));
        // Rows whose widened strip [v − s, v + 1 + s] meets the edge's y range.
        let first = (lo - 1.0 - COVER_SLACK_PX).ceil().max(f64::from(v0));
        let last = (hi + COVER_SLACK_PX).floor().min(f64::from(v1));
        if first > last {
            continue;
        }
        let flat = (q[1] - p[1]).abs() < 1e-12;
        let at = |y: f64| p[0] + (q[0] - p[0]) * ((y - p[1]) / (q[1] - p[1]));
        for v in first as u32..=last as u32 {
            let (y0, y1) = (
                f64::from(v) - COVER_SLACK_PX,
                f64::from(v) + 1.0 + COVER_SLACK_PX,
            );
            let (a, b) = if flat {
                (p[0], q[0])
            } else {
                (at(lo.max(y0)), at(hi.min(y1)))
            };
            let e = &mut x[(v - v0) as usize];
            e.0 = e.0.min(a.min(b));
            e.1 = e.1.max(a.max(b));
        }
    }
    out.extend(x.iter().map(|&(xmin, xmax)| {
        if xmin > xmax {
            return (1, 0);
        }
        let first = (xmin - COVER_SLACK_PX - 1.0).floor().clamp(-1.0, 1e9) as i64;
        let last = (xmax + COVER_SLACK_PX).floor().clamp(-1.0, 1e9) as i64;
        (first.max(cols.0), last.min(cols.1))
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::tests::forward_camera;

    #[test]
    fn coverage_masks_keep_every_pixel_a_primitive_can_hit() {
        // Every (pixel, primitive) pair whose ray hits the primitive inside its box (the
        // pairs the tile lists had before the masks) must still be a candidate.
        let trial = crate::trials::trial("olg:4".parse().unwrap(), 3).unwrap();
        let world = World::new(trial.scene());
        let arm = crate::Sawyer::new();
        let intr = Intrinsics::d455_at(64, 48);
        for cam in [
            arm.camera_pose(&arm.home()),
            Pose::new(V3::new(0.4, 0.05, 0.25), forward_camera().rotation),
        ] {
            let tiles = Tiles::build(&world, &cam, &intr);
            let rot = cam.rotation.to_rotation_matrix();
            let mut hits = 0;
            for j in 0..intr.height {
                for i in 0..intr.width {
                    let dc = intr.deproject(f64::from(i) + 0.5, f64::from(j) + 0.5, 1.0);
                    let d = rot * dc.normalize();
                    let list = &tiles.lists[((j / TILE) * tiles.cols + i / TILE) as usize];
                    for id in 0..world.len() {
                        let Some(hit) = world.solid(id).ray(&cam.position, &d, 1e-6, FAR) else {
                            continue;
                        };
                        let p = cam.position + d * hit.t;
                        let b = world.aabb(id);
                        if (0..3).any(|k| p[k] < b.min[k] || p[k] > b.max[k]) {
                            continue;
                        }
                        hits += 1;
                        let kept = list.iter().any(|c| {
                            c.id as usize == id
                                && c.rows[(j % TILE) as usize] & (1 << (i % TILE)) != 0
                        });
                        assert!(kept, "pixel ({i}, {j}) lost primitive {id}");
                    }
                }
            }
            assert!(hits > 1000, "{hits}");
        }
    }
}
