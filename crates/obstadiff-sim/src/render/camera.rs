//! The wrist-mounted RealSense D455 model: colour intrinsics, mount, and the depth
//! sensor's range, noise and dropout parameters.
//!
//! Published D455 figures (Intel RealSense D400 series datasheet, rev. 2023): colour
//! sensor OV9782, field of view 90° × 65° (H × V) on its 16:10 sensor; at the 4:3 mode
//! 640×480 the vertical field of view is kept, so `f = 240 / tan(32.5°) = 376.7 px`
//! (`fx = fy`, principal point at the image centre; HFOV 80.8°). Stereo baseline 95 mm.
//! Depth: ideal range 0.6–6 m, Min-Z ≈ 0.52 m at 1280×720, scaling with the depth
//! resolution's focal length to ≈ 0.26 m at 640×480 (our default `depth_min_m`); RMS error
//! < 2 % at 4 m, modelled as stereo error `σ = k z²` with
//! `k = subpixel / (f_depth · b) = 0.08 / (337 · 0.095) ≈ 0.0025 /m`.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use obstadiff_core::Pose;

use crate::config::SimConfig;
use crate::geometry::V3;

/// Pinhole intrinsics in pixels; pixel `(i, j)` has its centre at `(i + 0.5, j + 0.5)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// D455 colour stream at 640×480.
    pub fn d455() -> Self {
        let f = 240.0 / 32.5f64.to_radians().tan();
        Intrinsics {
            width: 640,
            height: 480,
            fx: f,
            fy: f,
            cx: 320.0,
            cy: 240.0,
        }
    }

    /// The D455 model rendered at `width × height` (intrinsics scaled, same field of view).
    pub fn d455_at(width: u32, height: u32) -> Self {
        let b = Self::d455();
        let sx = f64::from(width) / f64::from(b.width);
        let sy = f64::from(height) / f64::from(b.height);
        Intrinsics {
            width,
            height,
            fx: b.fx * sx,
            fy: b.fy * sy,
            cx: b.cx * sx,
            cy: b.cy * sy,
        }
    }

    /// Pixel coordinates of a point in the optical frame (z forward, x right, y down);
    /// `None` behind the camera.
    pub fn project(&self, p: &V3) -> Option<[f64; 2]> {
        (p.z > 1e-9).then(|| [self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy])
    }

    /// The point at pixel coordinates `(u, v)` with depth `z` (along the optical axis).
    pub fn deproject(&self, u: f64, v: f64, z: f64) -> V3 {
        V3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }
}

/// The optical frame of the camera in the end-effector (tool-tip) frame.
///
/// Tool frame: z = approach direction, x = "down" at the home pose (the camera sits on
/// the −x side, above the gripper). The camera looks along the tool z, 7 cm above and
/// 10 cm behind the tip, so the gripper stays just below the image.
pub fn camera_in_tool() -> Pose {
    let m = Matrix3::new(0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Pose::new(V3::new(-0.07, 0.0, -0.10), r)
}

/// The depth sensor's imperfections.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthSensor {
    pub min_m: f64,
    pub max_m: f64,
    pub noise_per_m2: f64,
    pub baseline_m: f64,
    pub thin_px: f64,
    pub thin_dropout: f64,
}

impl DepthSensor {
    pub fn from_config(c: &SimConfig) -> Self {
        DepthSensor {
            min_m: c.depth_min_m,
            max_m: c.depth_max_m,
            noise_per_m2: c.depth_noise_per_m2,
            baseline_m: c.stereo_baseline_m,
            thin_px: c.thin_structure_px,
            thin_dropout: c.thin_dropout,
        }
    }

    /// A perfect sensor (no noise, no dropout, no shadows), for tests and ground truth.
    pub fn ideal() -> Self {
        DepthSensor {
            min_m: 0.0,
            max_m: 60.0,
            noise_per_m2: 0.0,
            baseline_m: 0.0,
            thin_px: 0.0,
            thin_dropout: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_deproject_round_trip() {
        for intr in [Intrinsics::d455(), Intrinsics::d455_at(160, 120)] {
            for (u, v, z) in [(0.5, 0.5, 0.3), (320.0, 240.0, 1.0), (100.2, 77.7, 4.5)] {
                let (u, v) = (
                    u * f64::from(intr.width) / 640.0,
                    v * f64::from(intr.height) / 480.0,
                );
                let p = intr.deproject(u, v, z);
                let [u2, v2] = intr.project(&p).unwrap();
                assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
                assert!((p.z - z).abs() < 1e-12);
            }
        }
        let i = Intrinsics::d455();
        let vfov = 2.0 * (240.0 / i.fy).atan();
        assert!((vfov.to_degrees() - 65.0).abs() < 1e-6);
        assert!(i.project(&V3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn camera_frame_is_a_rotation_looking_along_the_tool() {
        let c = camera_in_tool();
        let z = c.rotation * V3::z();
        assert!((z - V3::z()).norm() < 1e-12);
        // Image "down" is tool x.
        assert!((c.rotation * V3::y() - V3::x()).norm() < 1e-12);
    }
}
