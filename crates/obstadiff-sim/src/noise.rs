//! Counter-based randomness for per-pixel effects: a pixel's noise depends only on
//! `(key, pixel)`, so rows rendered in parallel give the same bytes as a serial render.

/// SplitMix64 finaliser (Steele et al. 2014).
#[inline]
pub fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Uniform in `[0, 1)` from a hash of `(key, a, b)`.
#[inline]
pub fn uniform(key: u64, a: u64, b: u64) -> f64 {
    let h = splitmix64(key ^ splitmix64(a ^ splitmix64(b)));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Standard normal from a hash (Box–Muller on two hashed uniforms).
#[inline]
pub fn normal(key: u64, a: u64, b: u64) -> f64 {
    let u1 = uniform(key, a, b).max(1e-12);
    let u2 = uniform(key ^ 0x00a5_a5a5, a, b);
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// `x.floor()` without the library call for the magnitudes the textures use (same
/// value: the truncating cast is exact below 2^52).
#[inline]
pub fn floor(x: f64) -> f64 {
    if x.abs() < 4.0e15 {
        let t = x as i64 as f64;
        if t > x { t - 1.0 } else { t }
    } else {
        x.floor()
    }
}

/// The lattice values at the corners of the last cell [`value_noise`] sampled:
/// neighbouring pixels often fall into the same cell and skip the hashing.
#[derive(Clone, Debug, Default)]
pub struct NoiseCache {
    cell: Option<[i64; 3]>,
    corners: [f64; 8],
}

/// Smooth 3-D value noise in `[0, 1]` (trilinear with smoothstep weights).
pub fn value_noise(x: f64, y: f64, z: f64, cache: &mut NoiseCache) -> f64 {
    let (xi, yi, zi) = (floor(x), floor(y), floor(z));
    let (fx, fy, fz) = (x - xi, y - yi, z - zi);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(fx), s(fy), s(fz));
    let cell = [xi as i64, yi as i64, zi as i64];
    if cache.cell != Some(cell) {
        let corner = |dx: i64, dy: i64, dz: i64| {
            let h = splitmix64(
                ((cell[0] + dx) as u64).wrapping_mul(0x8da6_b343)
                    ^ ((cell[1] + dy) as u64).wrapping_mul(0xd816_3841)
                    ^ ((cell[2] + dz) as u64).wrapping_mul(0xcb1a_b31f),
            );
            (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
        };
        cache.corners = std::array::from_fn(|k| {
            corner((k & 1) as i64, ((k >> 1) & 1) as i64, ((k >> 2) & 1) as i64)
        });
        cache.cell = Some(cell);
    }
    let c = &cache.corners;
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = lerp(c[0], c[1], sx);
    let x10 = lerp(c[2], c[3], sx);
    let x01 = lerp(c[4], c[5], sx);
    let x11 = lerp(c[6], c[7], sx);
    lerp(lerp(x00, x10, sy), lerp(x01, x11, sy), sz)
}
