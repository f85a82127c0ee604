//! Colour of a hit: Lambertian shading under the scene's [`Illumination`] (direct light of
//! the given colour temperature + diffuse sky light, exposure gain, sRGB-like gamma
//! 1/2.2), leaf textures, and the light thin blades transmit from behind.

use crate::geometry::{Hit, V3, fract};
use crate::noise;
use crate::scene::{Illumination, Texture};

/// Colour of rays that leave the greenhouse (sky through the roof).
const SKY: [f64; 3] = [0.70, 0.76, 0.82];

pub(super) struct Light {
    dir: V3,
    /// Direct light colour × intensity × exposure.
    direct: [f64; 3],
    /// Diffuse light colour × ambient × exposure.
    ambient: [f64; 3],
    exposure: f64,
    tint: [f64; 3],
}

impl Light {
    pub(super) fn new(il: &Illumination) -> Self {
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

    pub(super) fn sky(&self) -> [u8; 3] {
        std::array::from_fn(|k| encode(SKY[k] * (0.5 + 0.5 * self.tint[k]) * self.exposure * 1.2))
    }

    pub(super) fn shade(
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
