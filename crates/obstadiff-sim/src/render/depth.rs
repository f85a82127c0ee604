//! The depth sensor's model applied to the rendered depth (parameters in
//! [`super::camera::DepthSensor`]): z along the optical axis with the D455's range, stereo
//! noise, dropout of thin structures and the stereo occlusion shadow on the left of near
//! edges (the left imager is the depth reference, the right imager is `baseline` to its
//! right).

use super::camera::{DepthSensor, Intrinsics};
use crate::noise;

/// Whether a pixel whose ray hit a thin structure of radius `thin` (0 = not thin) at depth
/// `z` loses its depth: narrower than [`DepthSensor::thin_px`] at the native focal length
/// `native_fx`, with probability [`DepthSensor::thin_dropout`] (`pixel` indexes the frame).
pub(super) fn thin_dropout(
    sensor: &DepthSensor,
    thin: f64,
    z: f64,
    native_fx: f64,
    noise_key: u64,
    pixel: u64,
) -> bool {
    thin > 0.0
        && 2.0 * thin * native_fx / z < sensor.thin_px
        && noise::uniform(noise_key ^ 0x7417, pixel, 1) < sensor.thin_dropout
}

/// Applies the stereo shadow, range limits, noise and millimetre quantisation to one row.
pub(super) fn depth_row_from_z(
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
