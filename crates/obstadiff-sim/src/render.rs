//! Ray-cast RGB-D rendering with ground-truth labels, parallel over image rows.
//!
//! Primary rays of a pinhole camera are cast against per-tile candidate lists instead of
//! the BVH: every primitive's box is projected once per frame to a screen rectangle and
//! entered in the 16×16-pixel tiles it covers, sorted by its distance from the camera; a
//! ray tests its tile's candidates front to back and stops once the next box lies
//! beyond its nearest hit. (A BVH walk cost ~1.5 µs per ray here; the tile lists are
//! exact for primary rays and several times cheaper.)
//!
//! Colour: Lambertian shading under the scene's [`Illumination`] (direct light of the
//! given colour temperature + diffuse sky light, exposure gain, sRGB-like gamma 1/2.2);
//! thin leaf blades also transmit some light from behind. No cast shadows (a greenhouse's
//! light is mostly diffuse). Depth: z along the optical axis with the D455's range,
//! stereo noise, dropout of thin structures and the stereo occlusion shadow on the left
//! of near edges (the left imager is the depth reference, the right imager is `baseline`
//! to its right). Labels and the target box come from the primitive each ray hits, so
//! illumination changes RGB only.

use image::{ImageBuffer, Luma};
use obstadiff_core::Pose;
use obstadiff_core::frame::{BBox, DepthImage, IndexMap, RgbImage, label};
use rayon::prelude::*;

use crate::camera::{DepthSensor, Intrinsics};
use crate::geometry::{Hit, V3, fract};
use crate::noise;
use crate::scene::{Illumination, Texture};
use crate::world::World;

/// One rendered frame.
#[derive(Clone, Debug)]
pub struct Frame {
    pub rgb: RgbImage,
    /// Millimetres, 0 = invalid.
    pub depth: DepthImage,
    /// Ground-truth index map (`frame::label`).
    pub seg: IndexMap,
    /// Box around the visible target pixels, if any are visible.
    pub target_box: Option<BBox>,
}

/// Colour of rays that leave the greenhouse (sky through the roof).
const SKY: [f64; 3] = [0.70, 0.76, 0.82];
/// Rays are traced no farther than this, metres.
const FAR: f64 = 30.0;

/// Renders the view of a camera whose optical frame (z forward, x right, y down) is at
/// `camera` in the world. `noise_key` seeds the per-pixel depth noise of this frame.
pub fn render(
    world: &World,
    camera: &Pose,
    intr: &Intrinsics,
    sensor: &DepthSensor,
    noise_key: u64,
) -> Frame {
    let (w, h) = (intr.width as usize, intr.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0u16; w * h];
    let mut seg = vec![0u8; w * h];
    let light = Light::new(&world.scene().illumination);
    let rot = camera.rotation.to_rotation_matrix();
    let origin = camera.position;
    let tiles = Tiles::build(world, camera, intr);
    // Thin-structure and stereo-shadow widths are defined at the native 640 px width.
    let native_fx = intr.fx * 640.0 / f64::from(intr.width);

    rgb.par_chunks_mut(w * 3)
        .zip(depth.par_chunks_mut(w))
        .zip(seg.par_chunks_mut(w))
        .enumerate()
        .for_each(|(j, ((rgb_row, depth_row), seg_row))| {
            let mut z_row = vec![0.0f64; w];
            let mut cache = noise::NoiseCache::default();
            for i in 0..w {
                let dc = V3::new(
                    (i as f64 + 0.5 - intr.cx) / intr.fx,
                    (j as f64 + 0.5 - intr.cy) / intr.fy,
                    1.0,
                );
                let norm = dc.norm();
                let d = rot * (dc / norm);
                let (color, lab, z) = match tiles.cast(world, &origin, &d, i as u32, j as u32) {
                    Some((id, hit)) => {
                        let prim = &world.scene().primitives[id];
                        let z = hit.t / norm;
                        let p = origin + d * hit.t;
                        let c = light.shade(
                            &prim.appearance.color,
                            &prim.appearance.texture,
                            &p,
                            &hit,
                            &d,
                            &mut cache,
                        );
                        let thin = world.thin_radius(id);
                        let dropped = thin > 0.0
                            && 2.0 * thin * native_fx / z < sensor.thin_px
                            && noise::uniform(noise_key ^ 0x7417, (j * w + i) as u64, 1)
                                < sensor.thin_dropout;
                        (c, prim.label, if dropped { 0.0 } else { z })
                    }
                    None => (light.sky(), label::BACKGROUND, 0.0),
                };
                rgb_row[3 * i..3 * i + 3].copy_from_slice(&color);
                seg_row[i] = lab;
                z_row[i] = z;
            }
            depth_row_from_z(&z_row, depth_row, intr, native_fx, sensor, noise_key, j);
        });

    let rgb = RgbImage::from_raw(w as u32, h as u32, rgb).unwrap_or_default();
    let depth: DepthImage =
        ImageBuffer::<Luma<u16>, Vec<u16>>::from_raw(w as u32, h as u32, depth).unwrap_or_default();
    let seg = IndexMap::from_raw(w as u32, h as u32, seg).unwrap_or_default();
    let target_box = label_box(&seg, label::TARGET);
    Frame {
        rgb,
        depth,
        seg,
        target_box,
    }
}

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
struct Tiles {
    cols: u32,
    lists: Vec<Vec<Candidate>>,
}

impl Tiles {
    fn build(world: &World, camera: &Pose, intr: &Intrinsics) -> Self {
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
    fn cast(&self, world: &World, o: &V3, d: &V3, i: u32, j: u32) -> Option<(usize, Hit)> {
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

/// Applies the stereo shadow, range limits, noise and millimetre quantisation to one row.
fn depth_row_from_z(
    z: &[f64],
    out: &mut [u16],
    intr: &Intrinsics,
    native_fx: f64,
    sensor: &DepthSensor,
    key: u64,
    row: usize,
) {
    let w = z.len();
    // Disparity in render pixels; a point at column x appears at x − d in the right image.
    let scale = intr.fx / native_fx;
    let mut right_min = f64::INFINITY;
    for i in (0..w).rev() {
        let zi = z[i];
        out[i] = 0;
        if zi <= 0.0 {
            continue;
        }
        let d = native_fx * sensor.baseline_m / zi * scale;
        let r = i as f64 - d;
        let occluded = right_min < r - 0.5;
        right_min = right_min.min(r);
        if occluded || zi < sensor.min_m || zi > sensor.max_m {
            continue;
        }
        let sigma = sensor.noise_per_m2 * zi * zi;
        let zn = zi + sigma * noise::normal(key, (row * w + i) as u64, 0);
        out[i] = (zn * 1000.0).round().clamp(1.0, 65535.0) as u16;
    }
}

/// Bounding box of the pixels carrying `value`, in the frame's pixel convention.
pub fn label_box(seg: &IndexMap, value: u8) -> Option<BBox> {
    let (w, h) = seg.dimensions();
    let (mut x1, mut y1, mut x2, mut y2) = (u32::MAX, u32::MAX, 0u32, 0u32);
    for (j, row) in seg.as_raw().chunks(w as usize).enumerate() {
        for (i, &v) in row.iter().enumerate() {
            if v == value {
                x1 = x1.min(i as u32);
                x2 = x2.max(i as u32 + 1);
                y1 = y1.min(j as u32);
                y2 = y2.max(j as u32 + 1);
            }
        }
    }
    (x1 < x2 && y1 < y2 && x2 <= w && y2 <= h)
        .then(|| BBox::new(x1 as f32, y1 as f32, x2 as f32, y2 as f32))
}

struct Light {
    dir: V3,
    /// Direct light colour × intensity × exposure.
    direct: [f64; 3],
    /// Diffuse light colour × ambient × exposure.
    ambient: [f64; 3],
    exposure: f64,
    tint: [f64; 3],
}

impl Light {
    fn new(il: &Illumination) -> Self {
        let tint = kelvin_to_rgb(il.color_temperature_k);
        let dir = V3::from(il.direction).normalize();
        Light {
            dir,
            direct: tint.map(|c| c * il.intensity * il.exposure),
            ambient: tint.map(|c| (0.5 * c + 0.5) * il.ambient * il.exposure),
            exposure: il.exposure,
            tint,
        }
    }

    fn sky(&self) -> [u8; 3] {
        std::array::from_fn(|k| encode(SKY[k] * (0.5 + 0.5 * self.tint[k]) * self.exposure * 1.2))
    }

    fn shade(
        &self,
        base: &[f32; 3],
        texture: &Texture,
        p: &V3,
        hit: &Hit,
        ray: &V3,
        cache: &mut noise::NoiseCache,
    ) -> [u8; 3] {
        let tex = match *texture {
            Texture::Plain => 1.0,
            Texture::Mottled { scale, amount } => {
                let s = f64::from(scale);
                1.0 + f64::from(amount)
                    * (2.0 * noise::value_noise(p.x * s, p.y * s, p.z * s, cache) - 1.0)
            }
            Texture::Veined { amount } => {
                let [s, y] = hit.surface;
                let a = f64::from(amount);
                let midrib = (1.0 - (y.abs() / 0.07)).max(0.0);
                let lateral = (fract(s * 9.0 - y.abs() * 1.2) - 0.5).abs() < 0.06;
                let mottle =
                    2.0 * noise::value_noise(p.x * 90.0, p.y * 90.0, p.z * 90.0, cache) - 1.0;
                1.0 + a * (0.8 * midrib + if lateral { 0.35 } else { 0.0 }) + 0.1 * mottle
                    - 0.25 * a * y.abs()
            }
        };
        let cos = hit.normal.dot(&self.dir);
        // Thin blades transmit part of the light falling on their far side.
        let diffuse = if matches!(texture, Texture::Veined { .. }) {
            cos.max(0.0) + 0.35 * (-cos).max(0.0)
        } else {
            cos.max(0.0)
        };
        // Surfaces seen at grazing angles look slightly darker (rough dielectric).
        let facing = 0.85 + 0.15 * (-hit.normal.dot(ray)).max(0.0);
        std::array::from_fn(|k| {
            let albedo = f64::from(base[k]) * tex;
            encode(albedo * (self.ambient[k] + self.direct[k] * diffuse) * facing)
        })
    }
}

/// Resolution of the gamma lookup table.
const GAMMA_STEPS: usize = 4096;

/// Linear intensity to an 8-bit value with gamma 1/2.2 (table lookup: `powf` per
/// channel was a seventh of the frame time).
fn encode(x: f64) -> u8 {
    static LUT: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    let lut = LUT.get_or_init(|| {
        (0..=GAMMA_STEPS)
            .map(|k| ((k as f64 / GAMMA_STEPS as f64).powf(1.0 / 2.2) * 255.0).round() as u8)
            .collect()
    });
    lut[(x.clamp(0.0, 1.0) * GAMMA_STEPS as f64) as usize]
}

/// Approximate RGB of a black body at `k` kelvin, normalised to white at 6500 K
/// (Tanner Helland's fit of Mitchell Charity's table).
pub fn kelvin_to_rgb(k: f64) -> [f64; 3] {
    let raw = |k: f64| {
        let t = (k / 100.0).clamp(10.0, 400.0);
        let r = if t <= 66.0 {
            255.0
        } else {
            329.698_727_446 * (t - 60.0).powf(-0.133_204_759_2)
        };
        let g = if t <= 66.0 {
            99.470_802_586_1 * t.ln() - 161.119_568_166_1
        } else {
            288.122_169_528_3 * (t - 60.0).powf(-0.075_514_849_2)
        };
        let b = if t >= 66.0 {
            255.0
        } else if t <= 19.0 {
            0.0
        } else {
            138.517_731_223_1 * (t - 10.0).ln() - 305.044_792_730_7
        };
        [r, g, b].map(|c: f64| c.clamp(0.0, 255.0) / 255.0)
    };
    let c = raw(k);
    let white = raw(6500.0);
    std::array::from_fn(|i| c[i] / white[i].max(1e-6))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Shape;
    use crate::scene::{Appearance, Fruit, Primitive, Role, Scene, SceneSpec, Variety};
    use nalgebra::UnitQuaternion;

    /// A scene of hand-placed primitives, everything else empty.
    pub(crate) fn hand_scene(prims: Vec<(Shape, u8)>) -> Scene {
        let spec: SceneSpec = crate::trials::trial("tpg:0".parse().unwrap(), 1)
            .unwrap()
            .spec;
        let look = Appearance {
            color: [0.5, 0.5, 0.5],
            texture: Texture::Plain,
        };
        Scene {
            spec,
            primitives: prims
                .into_iter()
                .map(|(shape, label)| Primitive {
                    shape,
                    label,
                    role: if label == label::TARGET {
                        Role::Target
                    } else {
                        Role::Foliage
                    },
                    appearance: look,
                    object: 0,
                })
                .collect(),
            objects: vec![],
            illumination: Illumination {
                direction: [0.0, 0.0, 1.0],
                intensity: 1.0,
                ambient: 0.4,
                color_temperature_k: 6500.0,
                exposure: 1.0,
                hour: 12.0,
            },
            fruit: Fruit {
                pose: Pose::IDENTITY,
                radii: [0.03; 3],
                variety: Variety::Purple,
            },
        }
    }

    /// A camera at the origin looking along world +x (image right = −y, down = −z).
    fn forward_camera() -> Pose {
        let m = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        Pose::new(V3::zeros(), UnitQuaternion::from_matrix(&m))
    }

    #[test]
    fn plane_and_sphere_depth_within_a_millimetre() {
        let sphere_c = V3::new(0.8, 0.05, 0.02);
        let r = 0.06;
        let scene = hand_scene(vec![
            (
                Shape::Cuboid {
                    center: V3::new(1.5 + 0.01, 0.0, 0.0),
                    rotation: UnitQuaternion::identity(),
                    half: V3::new(0.01, 3.0, 3.0),
                },
                label::BACKGROUND,
            ),
            (
                Shape::Ellipsoid {
                    center: sphere_c,
                    rotation: UnitQuaternion::identity(),
                    radii: V3::repeat(r),
                },
                label::TARGET,
            ),
        ]);
        let world = World::new(scene);
        let intr = Intrinsics::d455_at(160, 120);
        let cam = forward_camera();
        let f = render(&world, &cam, &intr, &DepthSensor::ideal(), 0);
        let mut sphere_px = 0;
        for j in 0..120u32 {
            for i in 0..160u32 {
                let z = f64::from(f.depth.get_pixel(i, j)[0]) / 1000.0;
                let (u, v) = (f64::from(i) + 0.5, f64::from(j) + 0.5);
                let dc = intr.deproject(u, v, 1.0);
                let dw = cam.rotation * dc;
                // Expected: the sphere if the ray hits it, else the plane x = 1.5.
                let dn = dw.normalize();
                let b = dn.dot(&sphere_c);
                let disc = b * b - (sphere_c.norm_squared() - r * r);
                let expect = if disc >= 0.0 {
                    sphere_px += 1;
                    assert_eq!(f.seg.get_pixel(i, j)[0], label::TARGET);
                    (b - disc.sqrt()) / dw.norm()
                } else {
                    assert_eq!(f.seg.get_pixel(i, j)[0], label::BACKGROUND);
                    1.5 / dw.x
                };
                assert!((z - expect).abs() <= 0.001, "({i},{j}) {z} vs {expect}");
            }
        }
        assert!(sphere_px > 50);
        let b = f.target_box.unwrap();
        let [u, v] = intr.project(&(cam.inverse().rotation * sphere_c)).unwrap();
        assert!((b.center().0 - u).abs() < 1.5 && (b.center().1 - v).abs() < 1.5);
    }

    #[test]
    fn labels_of_a_hand_built_scene() {
        // A leaf (obstacle) in front of a fruit (target) in front of a wall (background).
        let scene = hand_scene(vec![
            (
                Shape::Cuboid {
                    center: V3::new(2.0, 0.0, 0.0),
                    rotation: UnitQuaternion::identity(),
                    half: V3::new(0.01, 3.0, 3.0),
                },
                label::BACKGROUND,
            ),
            (
                Shape::Ellipsoid {
                    center: V3::new(1.0, 0.0, 0.0),
                    rotation: UnitQuaternion::identity(),
                    radii: V3::repeat(0.1),
                },
                label::TARGET,
            ),
            (
                Shape::Leaf {
                    base: V3::new(0.5, 0.0, 0.0),
                    rotation: UnitQuaternion::from_euler_angles(
                        0.0,
                        -std::f64::consts::FRAC_PI_2,
                        0.0,
                    ),
                    length: 0.2,
                    width: 0.1,
                    teeth: 0,
                    tooth_depth: 0.0,
                    asymmetry: 0.0,
                },
                label::OBSTACLE,
            ),
        ]);
        let world = World::new(scene);
        let intr = Intrinsics::d455_at(64, 48);
        let f = render(&world, &forward_camera(), &intr, &DepthSensor::ideal(), 0);
        let at = |i, j| f.seg.get_pixel(i, j)[0];
        // The leaf rises from the image centre upwards; the fruit surrounds its base.
        assert_eq!(at(32, 20), label::OBSTACLE);
        assert_eq!(at(32, 27), label::TARGET);
        assert_eq!(at(2, 2), label::BACKGROUND);
        assert_eq!(at(29, 26), label::TARGET);
        let z_leaf = f.depth.get_pixel(32, 20)[0];
        assert!((f64::from(z_leaf) - 500.0).abs() <= 1.0, "{z_leaf}");
    }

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

    #[test]
    fn illumination_changes_rgb_only_and_noise_is_deterministic() {
        let trial = crate::trials::trial("tpg:3".parse().unwrap(), 5).unwrap();
        let mut scene = trial.scene();
        let intr = Intrinsics::d455_at(80, 60);
        let cam = Pose::new(V3::new(0.4, 0.0, 0.2), forward_camera().rotation);
        let sensor = DepthSensor::from_config(&crate::SimConfig::default());
        let a = render(&World::new(scene.clone()), &cam, &intr, &sensor, 9);
        let a2 = render(&World::new(scene.clone()), &cam, &intr, &sensor, 9);
        assert_eq!(a.rgb, a2.rgb);
        assert_eq!(a.depth, a2.depth);
        scene.illumination.intensity *= 0.5;
        scene.illumination.color_temperature_k = 3000.0;
        let b = render(&World::new(scene), &cam, &intr, &sensor, 9);
        assert_ne!(a.rgb, b.rgb);
        assert_eq!(a.depth, b.depth);
        assert_eq!(a.seg, b.seg);
        let invalid = a.depth.as_raw().iter().filter(|&&d| d == 0).count();
        assert!(invalid > 0, "the sensor model drops some depth");
    }
}
