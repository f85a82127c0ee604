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

/// Smooth 3-D value noise in `[0, 1]` (trilinear with smoothstep weights).
pub fn value_noise(x: f64, y: f64, z: f64) -> f64 {
    let (xi, yi, zi) = (x.floor(), y.floor(), z.floor());
    let (fx, fy, fz) = (x - xi, y - yi, z - zi);
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy, sz) = (s(fx), s(fy), s(fz));
    let corner = |dx: i64, dy: i64, dz: i64| {
        let h = splitmix64(
            ((xi as i64 + dx) as u64).wrapping_mul(0x8da6_b343)
                ^ ((yi as i64 + dy) as u64).wrapping_mul(0xd816_3841)
                ^ ((zi as i64 + dz) as u64).wrapping_mul(0xcb1a_b31f),
        );
        (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    };
    let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
    let x00 = lerp(corner(0, 0, 0), corner(1, 0, 0), sx);
    let x10 = lerp(corner(0, 1, 0), corner(1, 1, 0), sx);
    let x01 = lerp(corner(0, 0, 1), corner(1, 0, 1), sx);
    let x11 = lerp(corner(0, 1, 1), corner(1, 1, 1), sx);
    lerp(lerp(x00, x10, sy), lerp(x01, x11, sy), sz)
}
