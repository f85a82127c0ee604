//! The product of a few activation rows with a weight panel stored as IEEE half floats,
//! for the inference U-Net's `f16` weights ([`crate::config::InferenceWeights::F16`]).
//!
//! At batch 1 a denoising step multiplies 4–16 rows by each convolution's weights, so it
//! is bound by reading the weights: the quick U-Net's convolutions are 15.8 MB in `f32`,
//! more than this machine's 16 MB L3 shares with everything else, and 7.9 MB in `f16`.
//! The kernel widens each weight to `f32` in registers (F16C `vcvtph2ps`) and accumulates
//! in `f32`; activations, outputs and every other operation stay `f32`. It needs AVX2,
//! FMA and F16C at run time ([`available`]); elsewhere the U-Net keeps `f32` weights.

/// Columns of an `f16` panel: two AVX2 vectors.
pub const WIDTH: usize = 16;

/// Rows per register block: `2 · ROWS` accumulators, two weight vectors and a broadcast
/// fit AVX2's 16 registers.
#[cfg(target_arch = "x86_64")]
const ROWS: usize = 6;

/// Whether this CPU runs the kernel.
pub fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("f16c")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `f32` → the bits of the nearest `f16` (round to nearest even; beyond ±65504 → ±∞).
pub fn to_bits(v: f32) -> u16 {
    half::f16::from_f32(v).to_bits()
}

/// `out[i·ldo + j] (+)= Σ_q lhs[i·step + q] · panel[q·WIDTH + j]` for `i < rows`,
/// `j < cols`, `q < depth`: one panel's columns of [`crate::unet_infer`]'s row product.
///
/// # Panics
/// When the slices are too short for those indices, `cols > WIDTH`, or [`available`] is
/// false.
#[allow(clippy::too_many_arguments)]
pub fn panel_product(
    lhs: &[f32],
    step: usize,
    rows: usize,
    depth: usize,
    panel: &[u16],
    cols: usize,
    out: &mut [f32],
    ldo: usize,
    accumulate: bool,
) {
    if rows == 0 || cols == 0 {
        return;
    }
    assert!(depth > 0 && cols <= WIDTH && available());
    assert!((rows - 1) * step + depth <= lhs.len());
    assert!(panel.len() >= depth * WIDTH);
    assert!((rows - 1) * ldo + cols <= out.len());
    // Unreachable elsewhere: `available()` is false there.
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (panel, accumulate);
    #[cfg(target_arch = "x86_64")]
    for r0 in (0..rows).step_by(ROWS) {
        let n = ROWS.min(rows - r0);
        let args = Block {
            lhs: &lhs[r0 * step..],
            step,
            depth,
            panel,
            cols,
            ldo,
            accumulate,
        };
        let out = &mut out[r0 * ldo..];
        // SAFETY: `available()` holds (asserted above), and the asserts keep every read
        // (`n` windows of `depth` from `args.lhs`, `depth` panel rows) and write (`n` rows
        // of `cols` at `ldo` apart in `out`) inside the slices.
        unsafe {
            match n {
                1 => block::<1>(&args, out),
                2 => block::<2>(&args, out),
                3 => block::<3>(&args, out),
                4 => block::<4>(&args, out),
                5 => block::<5>(&args, out),
                _ => block::<ROWS>(&args, out),
            }
        }
    }
}

/// One register block's inputs (see [`panel_product`]).
#[cfg(target_arch = "x86_64")]
struct Block<'a> {
    lhs: &'a [f32],
    step: usize,
    depth: usize,
    panel: &'a [u16],
    cols: usize,
    ldo: usize,
    accumulate: bool,
}

/// `R` rows of [`panel_product`] in `2·R` AVX2 accumulators.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn block<const R: usize>(b: &Block, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let (lhs, w) = (b.lhs.as_ptr(), b.panel.as_ptr());
    let mut acc = [[_mm256_setzero_ps(); 2]; R];
    for q in 0..b.depth {
        // SAFETY (all pointer reads): `q < depth`, rows `< R`, within the caller's bounds.
        let (w0, w1) = unsafe {
            let p = w.add(q * WIDTH);
            (
                _mm256_cvtph_ps(_mm_loadu_si128(p.cast())),
                _mm256_cvtph_ps(_mm_loadu_si128(p.add(8).cast())),
            )
        };
        for (r, acc) in acc.iter_mut().enumerate() {
            let a = unsafe { _mm256_set1_ps(*lhs.add(r * b.step + q)) };
            acc[0] = _mm256_fmadd_ps(a, w0, acc[0]);
            acc[1] = _mm256_fmadd_ps(a, w1, acc[1]);
        }
    }
    let mut row = [0.0f32; WIDTH];
    for (r, acc) in acc.iter().enumerate() {
        // SAFETY: `row` holds two vectors.
        unsafe {
            _mm256_storeu_ps(row.as_mut_ptr(), acc[0]);
            _mm256_storeu_ps(row.as_mut_ptr().add(8), acc[1]);
        }
        let dst = &mut out[r * b.ldo..r * b.ldo + b.cols];
        if b.accumulate {
            dst.iter_mut().zip(&row).for_each(|(d, v)| *d += v);
        } else {
            dst.copy_from_slice(&row[..b.cols]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn matches_the_f32_product_of_the_rounded_weights() {
        if !available() {
            // No AVX2/FMA/F16C here: the U-Net keeps f32 weights, and the kernel refuses.
            let refused = std::panic::catch_unwind(|| {
                panel_product(&[1.0], 1, 1, 1, &[to_bits(1.0)], 1, &mut [0.0], 1, false)
            });
            assert!(refused.is_err(), "the f16 kernel must refuse to run here");
            eprintln!("no AVX2/FMA/F16C on this CPU: checked that the f16 kernel refuses");
            return;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for (rows, step, depth, cols) in
            [(1, 3, 3, 16), (7, 5, 13, 9), (13, 4, 40, 16), (6, 6, 6, 1)]
        {
            let lhs: Vec<f32> = (0..(rows - 1) * step + depth)
                .map(|_| rng.random_range(-1.0..1.0))
                .collect();
            let panel: Vec<u16> = (0..depth * WIDTH)
                .map(|_| to_bits(rng.random_range(-1.0..1.0)))
                .collect();
            let ldo = cols + 3;
            for accumulate in [false, true] {
                let start: Vec<f32> = (0..rows * ldo).map(|i| i as f32).collect();
                let mut got = start.clone();
                panel_product(
                    &lhs, step, rows, depth, &panel, cols, &mut got, ldo, accumulate,
                );
                for i in 0..rows {
                    for j in 0..ldo {
                        let k = i * ldo + j;
                        let want = if j < cols {
                            let sum: f32 = (0..depth)
                                .map(|q| {
                                    lhs[i * step + q]
                                        * half::f16::from_bits(panel[q * WIDTH + j]).to_f32()
                                })
                                .sum();
                            sum + if accumulate { start[k] } else { 0.0 }
                        } else {
                            start[k]
                        };
                        assert!(
                            (got[k] - want).abs() <= 1e-4 * want.abs().max(1.0),
                            "rows {rows} depth {depth} cols {cols} acc {accumulate} ({i}, {j}): {} vs {want}",
                            got[k]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn rounding_is_to_nearest() {
        assert_eq!(half::f16::from_bits(to_bits(1.0)).to_f32(), 1.0);
        let v = 0.123_456_79_f32;
        let r = half::f16::from_bits(to_bits(v)).to_f32();
        assert!((r - v).abs() <= v * 2f32.powi(-11));
    }
}
