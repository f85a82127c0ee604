//! The U-Net's layers on [`Seq`] batches: the step MLP's dense layers, the convolutions
//! (stride 1, the stride-2 downsample, the transposed upsample) as panel products, GroupNorm
//! with Mish, the Conv1d → GroupNorm → Mish block and the FiLM-conditioned residual block.

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear};
use burn::tensor::Tensor;

use super::buffers::{Buffers, Seq};
use super::panels::{Panels, matmul_rows};
use crate::config::InferenceWeights;
use crate::fused::mish_f32;
use crate::unet::{ConditionalResidualBlock1d, Conv1dBlock};
use crate::{Error, Result};

fn values<const D: usize>(t: Tensor<D>, what: &str) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Data(format!("reading the U-Net's {what}: {e:?}")))
}

/// A `Linear`'s weight `[d_in, d_out]` (burn's layout, row-major) and bias.
fn linear_values(l: &Linear) -> Result<(Vec<f32>, Vec<f32>, [usize; 2])> {
    let w = l.weight.val();
    let dims = w.dims();
    let b = match &l.bias {
        Some(b) => values(b.val(), "linear bias")?,
        None => vec![0.0; dims[1]],
    };
    Ok((values(w, "linear weight")?, b, dims))
}

/// `Linear` as `y = x·W + b`.
#[derive(Debug)]
pub(super) struct Dense {
    w: Panels,
    b: Vec<f32>,
}

impl Dense {
    pub(super) fn new(l: &Linear) -> Result<Self> {
        let (w, b, [d_in, d_out]) = linear_values(l)?;
        Ok(Self {
            w: Panels::new(&w, d_in, d_out),
            b,
        })
    }

    /// `x [rows, d_in]` → `[rows, d_out]`.
    pub(super) fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y: Vec<f32> = (0..rows).flat_map(|_| self.b.iter().copied()).collect();
        matmul_rows(x, 0, self.w.depth, rows, &self.w, &mut y, true);
        y
    }
}

/// A convolution as `[k·C_in, C_out]`, rows `(tap, input channel)`.
#[derive(Debug)]
pub(super) struct Conv {
    pub(super) w: Panels,
    pub(super) bias: Vec<f32>,
    c_in: usize,
    pub(super) c_out: usize,
    pub(super) k: usize,
}

impl Conv {
    pub(super) fn new(conv: &Conv1d, weights: InferenceWeights) -> Result<Self> {
        let w = conv.weight.val();
        let [c_out, c_in, k] = w.dims();
        let v = values(w, "conv weight")?;
        let mut t = vec![0.0; k * c_in * c_out];
        for o in 0..c_out {
            for c in 0..c_in {
                for j in 0..k {
                    t[(j * c_in + c) * c_out + o] = v[(o * c_in + c) * k + j];
                }
            }
        }
        let bias = match &conv.bias {
            Some(b) => values(b.val(), "conv bias")?,
            None => vec![0.0; c_out],
        };
        Ok(Self {
            w: Panels::with(&t, k * c_in, c_out, weights),
            bias,
            c_in,
            c_out,
            k,
        })
    }

    /// Stride-1 convolution with `k/2` zero padding, bias not added: `[B·S − 2·pad, C_out]`
    /// with row `b·S + t` for position `(b, t)` (`S` = rows per sample of `x`; the rows
    /// between samples are discarded windows).
    pub(super) fn same(&self, x: &Seq, bufs: &mut Buffers) -> Vec<f32> {
        let p = self.k / 2;
        assert!(x.channels == self.c_in && x.pad >= p);
        let rows = x.batch * x.stride() - 2 * x.pad;
        let mut out = bufs.zeros(rows * self.c_out);
        let c = x.channels;
        matmul_rows(&x.data, (x.pad - p) * c, c, rows, &self.w, &mut out, false);
        out
    }

    /// The stride-2 convolution (k3, p1): `T → T/2`.
    pub(super) fn downsample(&self, x: &Seq, bufs: &mut Buffers) -> Seq {
        assert!(x.channels == self.c_in && self.k == 3 && x.pad >= 1 && x.len.is_multiple_of(2));
        let (c, half, per_sample) = (x.channels, x.len / 2, x.stride() / 2);
        let rows = (x.batch - 1) * per_sample + half;
        let mut g = bufs.zeros(rows * self.c_out);
        matmul_rows(
            &x.data,
            (x.pad - 1) * c,
            2 * c,
            rows,
            &self.w,
            &mut g,
            false,
        );
        let mut y = Seq::zeros(bufs, x.batch, half, self.c_out, x.pad);
        for b in 0..x.batch {
            let src = &g[b * per_sample * self.c_out..][..half * self.c_out];
            for (dst, src) in y
                .sample_mut(b)
                .chunks_exact_mut(self.c_out)
                .zip(src.chunks_exact(self.c_out))
            {
                for ((d, s), bias) in dst.iter_mut().zip(src).zip(&self.bias) {
                    *d = s + bias;
                }
            }
        }
        bufs.recycle(g);
        y
    }
}

/// ConvTranspose1d (k4, s2, p1) as `[C_in, 4·C_out]`, columns `(tap, output channel)`.
#[derive(Debug)]
pub(super) struct Upsample {
    w: Panels,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

impl Upsample {
    pub(super) fn new(conv: &ConvTranspose1d, weights: InferenceWeights) -> Result<Self> {
        let w = conv.weight.val();
        let [c_in, c_out, k] = w.dims();
        if k != 4 {
            return Err(Error::Config(format!("upsample kernel {k}, expected 4")));
        }
        let v = values(w, "transposed conv weight")?;
        let mut t = vec![0.0; c_in * 4 * c_out];
        for c in 0..c_in {
            for o in 0..c_out {
                for j in 0..4 {
                    t[c * 4 * c_out + j * c_out + o] = v[(c * c_out + o) * 4 + j];
                }
            }
        }
        let bias = match &conv.bias {
            Some(b) => values(b.val(), "transposed conv bias")?,
            None => vec![0.0; c_out],
        };
        Ok(Self {
            w: Panels::with(&t, c_in, 4 * c_out, weights),
            bias,
            c_in,
            c_out,
        })
    }

    /// `T → 2T`: output `t_o` sums input `t` through tap `j = t_o + 1 − 2t`.
    pub(super) fn forward(&self, x: &Seq, bufs: &mut Buffers) -> Seq {
        assert!(x.channels == self.c_in && x.pad >= 1);
        let (co, n, s) = (self.c_out, 4 * self.c_out, x.stride());
        let rows = x.batch * s;
        let mut z = bufs.zeros(rows * n);
        matmul_rows(&x.data, 0, x.channels, rows, &self.w, &mut z, false);
        let mut y = Seq::zeros(bufs, x.batch, 2 * x.len, co, x.pad);
        // Tap `j` of input row `r` (a padding row's product is zero).
        let tap = |r: usize, j: usize| &z[r * n + j * co..][..co];
        for b in 0..x.batch {
            let out = y.sample_mut(b);
            for u in 0..x.len {
                let r = b * s + x.pad + u;
                let (even, odd) = out[2 * u * co..(2 * u + 2) * co].split_at_mut(co);
                for (i, e) in even.iter_mut().enumerate() {
                    *e = self.bias[i] + tap(r, 1)[i] + tap(r - 1, 3)[i];
                }
                for (i, o) in odd.iter_mut().enumerate() {
                    *o = self.bias[i] + tap(r + 1, 0)[i] + tap(r, 2)[i];
                }
            }
        }
        bufs.recycle(z);
        y
    }
}

/// GroupNorm's affine parameters and groups.
#[derive(Debug)]
struct Norm {
    gamma: Vec<f32>,
    beta: Vec<f32>,
    groups: usize,
    eps: f32,
}

impl Norm {
    fn new(norm: &GroupNorm, channels: usize) -> Result<Self> {
        let gamma = match &norm.gamma {
            Some(g) => values(g.val(), "group norm gamma")?,
            None => vec![1.0; channels],
        };
        let beta = match &norm.beta {
            Some(b) => values(b.val(), "group norm beta")?,
            None => vec![0.0; channels],
        };
        if norm.num_groups == 0 || !channels.is_multiple_of(norm.num_groups) {
            return Err(Error::Config(format!(
                "{channels} channels in {} groups",
                norm.num_groups
            )));
        }
        Ok(Self {
            gamma,
            beta,
            groups: norm.num_groups,
            eps: norm.epsilon as f32,
        })
    }

    /// In place on one sample's `T × C` conv output: `+ bias`, GroupNorm (biased variance
    /// over the group's channels and all steps, as burn), Mish.
    fn bias_norm_mish(&self, rows: &mut [f32], bias: &[f32]) {
        let c = bias.len();
        let cg = c / self.groups;
        for row in rows.chunks_exact_mut(c) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
        let n = (rows.len() / c * cg) as f32;
        for g in 0..self.groups {
            let ch = g * cg..(g + 1) * cg;
            let mean = rows
                .chunks_exact(c)
                .map(|r| r[ch.clone()].iter().sum::<f32>())
                .sum::<f32>()
                / n;
            let var = rows
                .chunks_exact(c)
                .map(|r| {
                    r[ch.clone()]
                        .iter()
                        .map(|v| (v - mean) * (v - mean))
                        .sum::<f32>()
                })
                .sum::<f32>()
                / n;
            let inv = 1.0 / (var + self.eps).sqrt();
            for r in rows.chunks_exact_mut(c) {
                for i in ch.clone() {
                    r[i] = mish_f32((r[i] - mean) * inv * self.gamma[i] + self.beta[i]);
                }
            }
        }
    }
}

/// Conv1d → GroupNorm → Mish.
#[derive(Debug)]
pub(super) struct ConvBlock {
    pub(super) conv: Conv,
    norm: Norm,
}

impl ConvBlock {
    pub(super) fn new(b: &Conv1dBlock, weights: InferenceWeights) -> Result<Self> {
        let conv = Conv::new(&b.conv, weights)?;
        let norm = Norm::new(&b.norm, conv.c_out)?;
        Ok(Self { conv, norm })
    }

    /// The block's output `[B·S − 2·pad, C_out]` in [`Conv::same`]'s row layout.
    pub(super) fn forward(&self, x: &Seq, bufs: &mut Buffers) -> Vec<f32> {
        let mut g = self.conv.same(x, bufs);
        let (s, t, c) = (x.stride(), x.len, self.conv.c_out);
        for b in 0..x.batch {
            self.norm
                .bias_norm_mish(&mut g[b * s * c..(b * s + t) * c], &self.conv.bias);
        }
        g
    }
}

/// A conditional residual block; its FiLM terms sit at `film_offset` of a FiLM row.
#[derive(Debug)]
pub(super) struct ResBlock {
    pub(super) block1: ConvBlock,
    block2: ConvBlock,
    /// FiLM `Linear(cond, 2C)` split by input rows: step embedding, global condition.
    pub(super) film_step: Panels,
    pub(super) film_global: Panels,
    pub(super) film_bias: Vec<f32>,
    residual: Option<Conv>,
    channels: usize,
    pub(super) film_offset: usize,
}

impl ResBlock {
    /// The FiLM projections stay `f32` whatever `weights` says: they run once per re-plan
    /// or scheduler, not per step.
    pub(super) fn new(
        r: &ConditionalResidualBlock1d,
        step_dim: usize,
        film_offset: usize,
        weights: InferenceWeights,
    ) -> Result<Self> {
        let (w, film_bias, [d_in, d_out]) = linear_values(&r.cond_encoder)?;
        if d_in <= step_dim {
            return Err(Error::Config(format!(
                "FiLM input {d_in} not above the step embedding {step_dim}"
            )));
        }
        let (w_step, w_global) = w.split_at(step_dim * d_out);
        Ok(Self {
            block1: ConvBlock::new(&r.block1, weights)?,
            block2: ConvBlock::new(&r.block2, weights)?,
            film_step: Panels::new(w_step, step_dim, d_out),
            film_global: Panels::new(w_global, d_in - step_dim, d_out),
            film_bias,
            residual: r
                .residual
                .as_ref()
                .map(|c| Conv::new(c, weights))
                .transpose()?,
            channels: r.channels,
            film_offset,
        })
    }

    /// `x [B, T, C_in]` with `film` rows (`width` each, one per sample) → `[B, T, C]`.
    pub(super) fn forward(&self, x: &Seq, film: &[f32], width: usize, bufs: &mut Buffers) -> Seq {
        let (c, s, t) = (self.channels, x.stride(), x.len);
        let g = self.block1.forward(x, bufs);
        let mut h = Seq::zeros(bufs, x.batch, t, c, x.pad);
        for b in 0..x.batch {
            let (scale, shift) = film[b * width + self.film_offset..][..2 * c].split_at(c);
            let src = &g[b * s * c..(b * s + t) * c];
            for (dst, src) in h.sample_mut(b).chunks_exact_mut(c).zip(src.chunks_exact(c)) {
                for i in 0..c {
                    dst[i] = scale[i] * src[i] + shift[i];
                }
            }
        }
        bufs.recycle(g);
        let g = self.block2.forward(&h, bufs);
        bufs.recycle(h.data);
        let res = self.residual.as_ref().map(|r| (r.same(x, bufs), &r.bias));
        let mut y = Seq::zeros(bufs, x.batch, t, c, x.pad);
        for b in 0..x.batch {
            let src = &g[b * s * c..(b * s + t) * c];
            let out = y.sample_mut(b);
            match &res {
                Some((r, bias)) => {
                    let r = &r[b * s * c..(b * s + t) * c];
                    for (row, (src, r)) in out
                        .chunks_exact_mut(c)
                        .zip(src.chunks_exact(c).zip(r.chunks_exact(c)))
                    {
                        for i in 0..c {
                            row[i] = src[i] + r[i] + bias[i];
                        }
                    }
                }
                None => {
                    for ((o, v), r) in out.iter_mut().zip(src).zip(x.sample(b)) {
                        *o = v + r;
                    }
                }
            }
        }
        bufs.recycle(g);
        if let Some((r, _)) = res {
            bufs.recycle(r);
        }
        y
    }
}
