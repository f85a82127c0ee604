//! Channel-last 1-D convolution (`x [B, T, C_in]` → `[B, T_out, C_out]`, groups 1, dilation
//! 1, the same zero padding on both sides) as GEMMs over all `B·T_out` positions: the flex
//! kernels behind [`super::conv1d_last()`], the U-Net's convolutions.
//!
//! Composed from burn ops, the im2col was a `stack` of `k` shifted slices along a new last
//! axis — an element-by-element copy (`burn_flex::ops::cat`, 5 % of a quick-preset training
//! step's `perf` samples) — and its backward `k` zero-filled slice gradients summed. Here
//! the im2col `cols [B·T_out, C_in·k]` is written directly, row `(b, t)` holding input row
//! `t·stride − pad + j` at columns `c·k + j` (zeros outside the sequence): the order of the
//! weight `[C_out, C_in, k]`, which every product reads in place. One product each:
//! `y = bias + cols · Wᵀ`, `dW = dYᵀ · cols`, `dcols = dY · W`, `dx = col2im(dcols)`,
//! `db = Σ_rows dY`. The im2col is recomputed from the saved input in the backward; a
//! `k = 1`, stride-1, unpadded convolution uses `x` itself as its `cols`.
//!
//! A tap-major im2col (rows of contiguous copies) would need the weight permuted, or read
//! once per tap at stride `k`; the latter made the paper preset's batch-4 training step
//! slower than burn's composition (0.59 against 0.65 samples/s), where this order gave 0.73
//! against 0.50 (each pair run in the same minutes, on a noisy machine).

use std::borrow::Cow;

use super::product::{View, parallelism, product};

/// Sizes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geometry {
    pub batch: usize,
    pub len: usize,
    pub c_in: usize,
    pub c_out: usize,
    pub k: usize,
    pub stride: usize,
    pub padding: usize,
    pub out_len: usize,
}

impl Geometry {
    /// From the input `[B, T, C_in]` and weight `[C_out, C_in, k]` shapes; `None` when they
    /// do not fit together or the output would be empty.
    pub fn of(x: &[usize], weight: &[usize], stride: usize, padding: usize) -> Option<Self> {
        let (&[batch, len, c_in], &[c_out, wc_in, k]) = (x, weight) else {
            return None;
        };
        if wc_in != c_in || stride == 0 || k == 0 || len + 2 * padding < k {
            return None;
        }
        Some(Self {
            batch,
            len,
            c_in,
            c_out,
            k,
            stride,
            padding,
            out_len: (len + 2 * padding - k) / stride + 1,
        })
    }

    /// Output positions of the whole batch: the rows of every product.
    fn rows(&self) -> usize {
        self.batch * self.out_len
    }

    /// Length of one im2col row.
    fn width(&self) -> usize {
        self.k * self.c_in
    }

    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.padding == 0
    }

    /// Visits each tap that lands inside the sequence: `(cols row, tap, input row)`, rows
    /// counted over the whole batch.
    fn for_each_tap(&self, mut f: impl FnMut(usize, usize, usize)) {
        for b in 0..self.batch {
            for t in 0..self.out_len {
                for j in 0..self.k {
                    let i = (t * self.stride + j).checked_sub(self.padding);
                    if let Some(i) = i.filter(|&i| i < self.len) {
                        f(b * self.out_len + t, j, b * self.len + i);
                    }
                }
            }
        }
    }

    /// The im2col `[B·T_out, C_in·k]` of `x`.
    fn im2col<'a>(&self, x: &'a [f32]) -> Cow<'a, [f32]> {
        if self.is_pointwise() {
            return Cow::Borrowed(x);
        }
        let (c, k, w) = (self.c_in, self.k, self.width());
        let mut cols = vec![0.0; self.rows() * w];
        self.for_each_tap(|r, j, i| {
            let row = &mut cols[r * w..][..w];
            for (dst, &v) in row[j..].iter_mut().step_by(k).zip(&x[i * c..][..c]) {
                *dst = v;
            }
        });
        Cow::Owned(cols)
    }
}

/// `[B, T_out, C_out]` from `x [B, T, C_in]`, `weight [C_out, C_in, k]` and `bias [C_out]`.
pub(crate) fn forward(x: &[f32], weight: &[f32], bias: &[f32], geo: Geometry) -> Vec<f32> {
    let (w, m, n) = (geo.width(), geo.rows(), geo.c_out);
    let mut y: Vec<f32> = (0..m).flat_map(|_| bias.iter().copied()).collect();
    let cols = geo.im2col(x);
    let (lhs, rhs) = (View::rows(&cols, w), View::transposed(weight, w));
    product(
        (m, n, w),
        &mut y,
        (n, 1),
        true,
        lhs,
        rhs,
        parallelism(m, n, w),
    );
    y
}

/// The input gradient `[B, T, C_in]` for the output gradient `grad [B, T_out, C_out]`.
pub(crate) fn input_backward(weight: &[f32], grad: &[f32], geo: Geometry) -> Vec<f32> {
    let (c, k, w, m, n) = (geo.c_in, geo.k, geo.width(), geo.rows(), geo.c_out);
    let mut dcols = vec![0.0; m * w];
    let (lhs, rhs) = (View::rows(grad, n), View::rows(weight, w));
    product(
        (m, w, n),
        &mut dcols,
        (w, 1),
        false,
        lhs,
        rhs,
        parallelism(m, w, n),
    );
    if geo.is_pointwise() {
        return dcols;
    }
    let mut dx = vec![0.0; geo.batch * geo.len * c];
    geo.for_each_tap(|r, j, i| {
        let row = &dcols[r * w..][..w];
        for (d, &g) in dx[i * c..][..c].iter_mut().zip(row[j..].iter().step_by(k)) {
            *d += g;
        }
    });
    dx
}

/// The weight `[C_out, C_in, k]` and bias `[C_out]` gradients for the output gradient
/// `grad [B, T_out, C_out]` of input `x`.
pub(crate) fn params_backward(x: &[f32], grad: &[f32], geo: Geometry) -> (Vec<f32>, Vec<f32>) {
    let (w, m, n) = (geo.width(), geo.rows(), geo.c_out);
    let cols = geo.im2col(x);
    let mut dw = vec![0.0; n * w];
    let (lhs, rhs) = (View::transposed(grad, n), View::rows(&cols, w));
    product(
        (n, w, m),
        &mut dw,
        (w, 1),
        false,
        lhs,
        rhs,
        parallelism(n, w, m),
    );
    let mut db = vec![0.0f64; n];
    for row in grad.chunks(n.max(1)) {
        for (a, &g) in db.iter_mut().zip(row) {
            *a += f64::from(g);
        }
    }
    (dw, db.into_iter().map(|b| b as f32).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct sums over the definition: the reference of the kernels above.
    fn naive(x: &[f32], weight: &[f32], bias: &[f32], g: Geometry) -> Vec<f32> {
        let mut y = vec![0.0; g.rows() * g.c_out];
        for b in 0..g.batch {
            for t in 0..g.out_len {
                for o in 0..g.c_out {
                    let mut s = f64::from(bias[o]);
                    for j in 0..g.k {
                        let Some(i) = (t * g.stride + j).checked_sub(g.padding) else {
                            continue;
                        };
                        if i >= g.len {
                            continue;
                        }
                        for ci in 0..g.c_in {
                            let xv = x[(b * g.len + i) * g.c_in + ci];
                            s += f64::from(xv) * f64::from(weight[(o * g.c_in + ci) * g.k + j]);
                        }
                    }
                    y[(b * g.out_len + t) * g.c_out + o] = s as f32;
                }
            }
        }
        y
    }

    fn wave(n: usize, phase: f32) -> Vec<f32> {
        (0..n).map(|i| (i as f32 * 0.37 + phase).sin()).collect()
    }

    fn geometries() -> Vec<Geometry> {
        [
            ([3, 8, 5], [4, 5, 5], 1, 2),
            ([2, 8, 6], [6, 6, 3], 2, 1),
            ([2, 7, 4], [3, 4, 1], 1, 0),
            ([1, 2, 3], [2, 3, 5], 1, 2),
        ]
        .into_iter()
        .map(|(x, w, s, p)| Geometry::of(&x, &w, s, p).unwrap())
        .collect()
    }

    /// The forward and both backwards against the direct sums: the gradients are the
    /// forward's linear maps, so `⟨dY, conv(x)⟩` must equal `⟨dx, x⟩` (input gradient) and
    /// `⟨dW, W⟩ + ⟨db, b⟩` (parameter gradients) for any `dY`.
    #[test]
    fn kernels_match_the_definition() {
        for g in geometries() {
            let x = wave(g.batch * g.len * g.c_in, 0.1);
            let w = wave(g.c_out * g.c_in * g.k, 0.7);
            let bias = wave(g.c_out, 1.3);
            let y = forward(&x, &w, &bias, g);
            let want = naive(&x, &w, &bias, g);
            for (a, b) in y.iter().zip(&want) {
                assert!((a - b).abs() < 1e-4, "{g:?}: {a} vs {b}");
            }
            let dy = wave(y.len(), 2.9);
            let dot = |a: &[f32], b: &[f32]| -> f64 {
                a.iter()
                    .zip(b)
                    .map(|(p, q)| f64::from(*p) * f64::from(*q))
                    .sum()
            };
            let without_bias = naive(&x, &w, &vec![0.0; g.c_out], g);
            let dx = input_backward(&w, &dy, g);
            assert_eq!(dx.len(), x.len());
            let (lhs, rhs) = (dot(&dy, &without_bias), dot(&dx, &x));
            assert!((lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0), "{g:?}: dx");
            let (dw, db) = params_backward(&x, &dy, g);
            let rhs = dot(&dw, &w) + dot(&db, &bias);
            let lhs = dot(&dy, &y);
            assert!(
                (lhs - rhs).abs() < 1e-3 * lhs.abs().max(1.0),
                "{g:?}: dW, db"
            );
        }
    }

    #[test]
    fn mismatched_shapes_give_no_geometry() {
        assert!(Geometry::of(&[2, 8, 5], &[4, 6, 5], 1, 2).is_none());
        assert!(Geometry::of(&[2, 3, 5], &[4, 5, 5], 1, 0).is_none());
        assert!(Geometry::of(&[2, 8, 5], &[4, 5, 3], 0, 1).is_none());
    }
}
