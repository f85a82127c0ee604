//! 2-D convolution as im2col + one GEMM per sample on contiguous `f32` buffers: the flex
//! kernels behind [`super::conv2d()`] (groups 1, dilation 1, symmetric zero padding).
//!
//! burn-flex 0.22.1 runs a conv2d as a direct 3-D convolution, and its weight gradient as
//! another convolution with batch and channels swapped (a kernel the size of the output
//! map), which made the image encoders about half of a quick-preset training step at 48×64
//! (docs/performance.md). Here the forward is `out_n [C_out, P] = W [C_out, K] · col_n [K, P]`
//! with `col_n` the sample's im2col (`K = C_in·kh·kw` rows in the weight's order, `P` output
//! positions); the backward is `dW = Σ_n dY_n · col_nᵀ`, `db = Σ_n Σ_p dY_n` and
//! `dx_n = col2im(Wᵀ · dY_n)`, the im2col recomputed from the saved input. Samples run in
//! parallel on rayon, each product single-threaded; per-sample weight gradients are summed
//! in sample order, so results do not depend on the thread count.

use gemm::Parallelism;
use rayon::prelude::*;

use super::Conv2dSpec;
use super::product::{View, product};

/// Sizes of one convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Geometry {
    pub batch: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub ho: usize,
    pub wo: usize,
}

impl Geometry {
    /// From the input `[N, C_in, H, W]` and weight `[C_out, C_in, kh, kw]` shapes; `None`
    /// when they do not fit together or the output would be empty.
    pub fn of(x: &[usize], weight: &[usize], spec: Conv2dSpec) -> Option<Self> {
        let (&[batch, c_in, h, w], &[c_out, wc_in, kh, kw]) = (x, weight) else {
            return None;
        };
        let [sh, sw] = spec.stride;
        let [ph, pw] = spec.padding;
        if wc_in != c_in || sh == 0 || sw == 0 || h + 2 * ph < kh || w + 2 * pw < kw {
            return None;
        }
        Some(Self {
            batch,
            c_in,
            h,
            w,
            c_out,
            kh,
            kw,
            stride: spec.stride,
            padding: spec.padding,
            ho: (h + 2 * ph - kh) / sh + 1,
            wo: (w + 2 * pw - kw) / sw + 1,
        })
    }

    /// Rows of the im2col matrix (the weight's reduction length).
    pub fn k(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Output positions per channel.
    pub fn p(&self) -> usize {
        self.ho * self.wo
    }

    fn in_len(&self) -> usize {
        self.c_in * self.h * self.w
    }

    fn out_len(&self) -> usize {
        self.c_out * self.p()
    }

    /// The output positions `lo..hi` along one axis whose tap `k` lands inside the input
    /// (`0 ≤ o·stride + k − pad < len`).
    fn valid(out: usize, len: usize, k: usize, stride: usize, pad: usize) -> (usize, usize) {
        let lo = pad.saturating_sub(k).div_ceil(stride);
        let hi = (len + pad)
            .checked_sub(k)
            .map_or(0, |end| end.div_ceil(stride));
        (lo.min(out), hi.min(out).max(lo.min(out)))
    }

    /// Visits the im2col's inside-the-image elements as runs along the output width:
    /// `(col index, input index, length)`, the input index advancing by the width stride.
    /// The padded elements are zero and skipped.
    fn for_each_run(&self, mut f: impl FnMut(usize, usize, usize)) {
        let [sh, sw] = self.stride;
        let [ph, pw] = self.padding;
        let p = self.p();
        for ci in 0..self.c_in {
            for ky in 0..self.kh {
                let (oy_lo, oy_hi) = Self::valid(self.ho, self.h, ky, sh, ph);
                for kx in 0..self.kw {
                    let (ox_lo, ox_hi) = Self::valid(self.wo, self.w, kx, sw, pw);
                    if ox_hi == ox_lo {
                        continue;
                    }
                    let row = ((ci * self.kh + ky) * self.kw + kx) * p;
                    for oy in oy_lo..oy_hi {
                        let iy = oy * sh + ky - ph;
                        let ix = ox_lo * sw + kx - pw;
                        f(
                            row + oy * self.wo + ox_lo,
                            (ci * self.h + iy) * self.w + ix,
                            ox_hi - ox_lo,
                        );
                    }
                }
            }
        }
    }

    /// The im2col `[K, P]` of one sample's input (`col` is overwritten).
    fn im2col(&self, x: &[f32], col: &mut [f32]) {
        col.fill(0.0);
        let sw = self.stride[1];
        self.for_each_run(|c, i, n| {
            let dst = &mut col[c..c + n];
            if sw == 1 {
                dst.copy_from_slice(&x[i..i + n]);
            } else {
                for (d, s) in dst.iter_mut().zip(x[i..].iter().step_by(sw)) {
                    *d = *s;
                }
            }
        });
    }

    /// Adds the im2col-shaped `col` back onto one sample's input gradient.
    fn col2im(&self, col: &[f32], dx: &mut [f32]) {
        let sw = self.stride[1];
        self.for_each_run(|c, i, n| {
            let src = &col[c..c + n];
            if sw == 1 {
                for (d, s) in dx[i..i + n].iter_mut().zip(src) {
                    *d += s;
                }
            } else {
                for (d, s) in dx[i..].iter_mut().step_by(sw).zip(src) {
                    *d += s;
                }
            }
        });
    }
}

/// `[N, C_out, Ho, Wo]` from `x [N, C_in, H, W]`, `weight [C_out, C_in, kh, kw]` and
/// `bias [C_out]`.
pub(crate) fn forward(x: &[f32], weight: &[f32], bias: &[f32], geo: Geometry) -> Vec<f32> {
    let (k, p) = (geo.k(), geo.p());
    let mut out = vec![0.0; geo.batch * geo.out_len()];
    if out.is_empty() {
        return out;
    }
    out.par_chunks_mut(geo.out_len())
        .zip(x.par_chunks(geo.in_len().max(1)))
        .for_each_init(
            || vec![0.0; k * p],
            |col, (out, x)| {
                geo.im2col(x, col);
                for (row, &b) in out.chunks_mut(p).zip(bias) {
                    row.fill(b);
                }
                product(
                    (geo.c_out, p, k),
                    out,
                    (p, 1),
                    true,
                    View::rows(weight, k),
                    View::rows(col, p),
                    Parallelism::None,
                );
            },
        );
    out
}

/// The input gradient `[N, C_in, H, W]` for the output gradient `grad [N, C_out, Ho, Wo]`.
pub(crate) fn input_backward(weight: &[f32], grad: &[f32], geo: Geometry) -> Vec<f32> {
    let (k, p) = (geo.k(), geo.p());
    let mut dx = vec![0.0; geo.batch * geo.in_len()];
    if dx.is_empty() || p == 0 {
        return dx;
    }
    dx.par_chunks_mut(geo.in_len())
        .zip(grad.par_chunks(geo.out_len()))
        .for_each_init(
            || vec![0.0; k * p],
            |col, (dx, grad)| {
                // col = Wᵀ [K, C_out] · dY_n [C_out, P]
                product(
                    (k, p, geo.c_out),
                    col,
                    (p, 1),
                    false,
                    View::transposed(weight, k),
                    View::rows(grad, p),
                    Parallelism::None,
                );
                geo.col2im(col, dx);
            },
        );
    dx
}

/// The weight `[C_out, C_in, kh, kw]` and bias `[C_out]` gradients for the output gradient
/// `grad [N, C_out, Ho, Wo]` of input `x`.
pub(crate) fn params_backward(x: &[f32], grad: &[f32], geo: Geometry) -> (Vec<f32>, Vec<f32>) {
    let (k, p) = (geo.k(), geo.p());
    let mut dw = vec![0.0; geo.c_out * k];
    if geo.batch == 0 || p == 0 {
        return (dw, vec![0.0; geo.c_out]);
    }
    let per_sample: Vec<(Vec<f32>, Vec<f64>)> = x
        .par_chunks(geo.in_len().max(1))
        .zip(grad.par_chunks(geo.out_len()))
        .map_init(
            || vec![0.0; k * p],
            |col, (x, grad)| {
                geo.im2col(x, col);
                let mut dw = vec![0.0; geo.c_out * k];
                // dW_n = dY_n [C_out, P] · col_nᵀ [P, K]
                product(
                    (geo.c_out, k, p),
                    &mut dw,
                    (k, 1),
                    false,
                    View::rows(grad, p),
                    View::transposed(col, p),
                    Parallelism::None,
                );
                let db = grad
                    .chunks(p)
                    .map(|row| row.iter().map(|&g| g as f64).sum())
                    .collect();
                (dw, db)
            },
        )
        .collect();
    let mut db_sum = vec![0.0f64; geo.c_out];
    for (sample_dw, sample_db) in &per_sample {
        for (a, b) in dw.iter_mut().zip(sample_dw) {
            *a += b;
        }
        for (a, b) in db_sum.iter_mut().zip(sample_db) {
            *a += b;
        }
    }
    (dw, db_sum.into_iter().map(|b| b as f32).collect())
}
