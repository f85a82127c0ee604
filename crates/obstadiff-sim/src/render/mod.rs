//! Ray-cast RGB-D rendering with ground-truth labels, parallel over image rows.
//!
//! Primary rays of a pinhole camera are cast against per-tile candidate lists instead of
//! the BVH: every primitive's box is projected once per frame to a screen rectangle and
//! entered in the 16×16-pixel tiles it covers, sorted by its distance from the camera; a
//! ray tests its tile's candidates front to back and stops once the next box lies
//! beyond its nearest hit. (A BVH walk cost ~1.5 µs per ray here; the tile lists are
//! exact for primary rays and several times cheaper.)
//!
//! Colour: Lambertian shading under the scene's
//! [`Illumination`](crate::scene::Illumination) (direct light of the given colour
//! temperature + diffuse sky light, exposure gain, sRGB-like gamma 1/2.2); thin leaf
//! blades also transmit some light from behind. No cast shadows (a greenhouse's
//! light is mostly diffuse). Depth: z along the optical axis with the D455's range,
//! stereo noise, dropout of thin structures and the stereo occlusion shadow on the left
//! of near edges (the left imager is the depth reference, the right imager is `baseline`
//! to its right). Labels and the target box come from the primitive each ray hits, so
//! illumination changes RGB only.
//!
//! - [`camera`]: the D455's intrinsics, its mount and the depth sensor's parameters;
//! - `tiles`: the per-tile candidate lists of the primary rays;
//! - `shading`: the colour of a hit under the scene's light;
//! - `depth`: the depth sensor's model applied to the rendered depth.

use image::{ImageBuffer, Luma};
use obstadiff_core::Pose;
use obstadiff_core::frame::{BBox, DepthImage, IndexMap, RgbImage, label};
use rayon::prelude::*;

use crate::geometry::V3;
use crate::noise;
use crate::world::World;

pub mod camera;
mod depth;
mod shading;
mod tiles;

use camera::{DepthSensor, Intrinsics};
pub use shading::kelvin_to_rgb;
use tiles::Tiles;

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
    let light = shading::Light::new(&world.scene().illumination);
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
                        let dropped = depth::thin_dropout(
                            sensor,
                            world.thin_radius(id),
                            z,
                            native_fx,
                            noise_key,
                            (j * w + i) as u64,
                        );
                        (c, prim.label, if dropped { 0.0 } else { z })
                    }
                    None => (light.sky(), label::BACKGROUND, 0.0),
                };
                rgb_row[3 * i..3 * i + 3].copy_from_slice(&color);
                seg_row[i] = lab;
                z_row[i] = z;
            }
            depth::depth_row_from_z(&z_row, depth_row, intr, native_fx, sensor, noise_key, j);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Shape;
    use crate::scene::{
        Appearance, Fruit, Illumination, Primitive, Role, Scene, SceneSpec, Texture, Variety,
    };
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
    pub(super) fn forward_camera() -> Pose {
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
