//! Orthographic top and side views of a simulated scene, with an end-effector path drawn
//! on top: how a trajectory went among the obstacles.
//!
//! The views are ray cast through the simulator's own geometry (so leaves have their real
//! shapes), coloured by label (obstacle green, target magenta, background grey) and
//! shaded by distance along the view ray. Walls and wires are skipped so that they do not
//! hide the plants. Top view: up = world +x (away from the robot), right = world −y.
//! Side view, seen from the robot's right: right = +x, up = +z.

use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use obstadiff_sim::World;
use obstadiff_sim::scene::ObjectKind;

use crate::viz::label_color;

/// Which projection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum View {
    Top,
    Side,
}

/// A rendered view and the map from world points to its pixels.
pub struct SceneView {
    pub image: RgbImage,
    view: View,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    px_per_m: f64,
}

impl SceneView {
    /// Ray casts the box `lo`–`hi` of `world` at `px_per_m`.
    pub fn render(
        world: &World,
        view: View,
        lo: Vector3<f64>,
        hi: Vector3<f64>,
        px_per_m: f64,
    ) -> Self {
        let size = hi - lo;
        let (w, h) = match view {
            View::Top => (size.y, size.x),
            View::Side => (size.x, size.z),
        };
        let (w, h) = ((w * px_per_m).ceil() as u32, (h * px_per_m).ceil() as u32);
        let mut sv = SceneView {
            image: RgbImage::new(w.max(1), h.max(1)),
            view,
            lo,
            hi,
            px_per_m,
        };
        let depth = match view {
            View::Top => size.z,
            View::Side => size.y,
        };
        for v in 0..sv.image.height() {
            for u in 0..sv.image.width() {
                let (a, b) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
                let (origin, dir) = match view {
                    View::Top => (
                        Vector3::new(hi.x - b / px_per_m, hi.y - a / px_per_m, hi.z),
                        Vector3::new(0.0, 0.0, -1.0),
                    ),
                    View::Side => (
                        Vector3::new(lo.x + a / px_per_m, lo.y, hi.z - b / px_per_m),
                        Vector3::new(0.0, 1.0, 0.0),
                    ),
                };
                let color = first_visible(world, &origin, &dir, depth).map_or(
                    Rgb([250, 250, 247]),
                    |(label, t)| {
                        let shade = 1.0 - 0.5 * (t / depth).clamp(0.0, 1.0);
                        let c = label_color(label)
                            .0
                            .map(|c| (f64::from(c) * shade + 255.0 * 0.25 * (1.0 - shade)) as u8);
                        Rgb(c)
                    },
                );
                sv.image.put_pixel(u, v, color);
            }
        }
        sv
    }

    /// Pixel coordinates of a world point.
    pub fn to_px(&self, p: &Vector3<f64>) -> (f64, f64) {
        let s = self.px_per_m;
        match self.view {
            View::Top => ((self.hi.y - p.y) * s, (self.hi.x - p.x) * s),
            View::Side => ((p.x - self.lo.x) * s, (self.hi.z - p.z) * s),
        }
    }

    /// Draws a polyline through `points`; segments ending at a flagged point are red.
    pub fn draw_path(&mut self, points: &[Vector3<f64>], flagged: &[bool], color: Rgb<u8>) {
        for (i, pair) in points.windows(2).enumerate() {
            let c = if flagged.get(i + 1).copied().unwrap_or(false) {
                Rgb([230, 20, 20])
            } else {
                color
            };
            let (a, b) = (self.to_px(&pair[0]), self.to_px(&pair[1]));
            self.line(a, b, c, 1.5);
        }
        for (p, &f) in points.iter().zip(flagged) {
            if f {
                self.disc(self.to_px(p), 3.0, Rgb([230, 20, 20]));
            }
        }
    }

    /// Draws a filled disc of `radius` pixels at a world point.
    pub fn mark(&mut self, p: &Vector3<f64>, radius: f64, color: Rgb<u8>) {
        self.disc(self.to_px(p), radius, color);
    }

    fn disc(&mut self, (cu, cv): (f64, f64), r: f64, c: Rgb<u8>) {
        let (w, h) = (
            f64::from(self.image.width()),
            f64::from(self.image.height()),
        );
        for v in (cv - r).floor().max(0.0) as u32..(cv + r + 1.0).min(h).max(0.0) as u32 {
            for u in (cu - r).floor().max(0.0) as u32..(cu + r + 1.0).min(w).max(0.0) as u32 {
                if (f64::from(u) + 0.5 - cu).hypot(f64::from(v) + 0.5 - cv) <= r {
                    self.image.put_pixel(u, v, c);
                }
            }
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: Rgb<u8>, r: f64) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.disc((a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t), r, c);
        }
    }
}

/// Label and distance of the first primitive along the ray that is not a wall or wire.
fn first_visible(
    world: &World,
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    t_max: f64,
) -> Option<(u8, f64)> {
    let scene = world.scene();
    let mut start = 0.0;
    for _ in 0..8 {
        let o = origin + dir * start;
        let (id, hit) = world.cast_ray(&o, dir, t_max - start)?;
        let prim = &scene.primitives[id];
        let kind = scene.objects.get(prim.object).map(|o| o.kind);
        if matches!(kind, Some(ObjectKind::Wall | ObjectKind::Wire)) {
            start += hit.t + 1e-4;
            continue;
        }
        return Some((prim.label, start + hit.t));
    }
    None
}

/// Top and side views side by side, with `path` (flagged points in red), the fruit and
/// the start of the path marked.
pub fn trajectory_views(
    world: &World,
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    path: &[Vector3<f64>],
    flagged: &[bool],
) -> RgbImage {
    let px_per_m = 300.0;
    let fruit = world.fruit().pose.position;
    let mut views: Vec<RgbImage> = [View::Top, View::Side]
        .into_iter()
        .map(|view| {
            let mut sv = SceneView::render(world, view, lo, hi, px_per_m);
            sv.draw_path(path, flagged, Rgb([20, 60, 200]));
            if let Some(p) = path.first() {
                sv.mark(p, 4.0, Rgb([20, 20, 20]));
            }
            sv.mark(&fruit, 3.0, Rgb([255, 230, 0]));
            sv.image
        })
        .collect();
    let side = views.pop().unwrap_or_default();
    let top = views.pop().unwrap_or_default();
    let gap = 6;
    let mut out = RgbImage::from_pixel(
        top.width() + side.width() + gap,
        top.height().max(side.height()),
        Rgb([255, 255, 255]),
    );
    image::imageops::replace(&mut out, &top, 0, 0);
    image::imageops::replace(&mut out, &side, i64::from(top.width() + gap), 0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::env::{Setting, TrialId};

    #[test]
    fn views_show_plants_and_the_path() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("scene-view.png");
        let cfg = obstadiff_sim::SimConfig::default();
        let trial = obstadiff_sim::trial(
            TrialId {
                setting: Setting::Tpg,
                index: 0,
            },
            cfg.greenhouse_seed,
        )
        .unwrap();
        let world = World::new(trial.scene());
        let (lo, hi) = (Vector3::new(0.1, -0.6, -0.3), Vector3::new(1.2, 0.6, 0.9));
        let fruit = world.fruit().pose.position;
        let path = vec![Vector3::new(0.3, 0.0, 0.3), fruit];
        let img = trajectory_views(&world, lo, hi, &path, &[false, true]);
        assert!(img.width() > 300 && img.height() > 300);
        let green = img
            .pixels()
            .filter(|p| {
                let [r, g, b] = p.0.map(i32::from);
                g > r + 40 && g > b + 40
            })
            .count();
        assert!(green > 500, "obstacle pixels: {green}");
        let red = img.pixels().filter(|p| p.0 == [230, 20, 20]).count();
        assert!(red > 20, "flagged path pixels: {red}");
        img.save(out).unwrap();
    }
}
