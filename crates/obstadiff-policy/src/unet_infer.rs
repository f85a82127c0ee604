//! Inference-only forward of the conditional U-Net ([`crate::unet`]) in plain Rust: the same
//! arithmetic as [`ConditionalUnet1d::forward`], without burn's per-op overhead, which was
//! most of a batch-1 denoising step (the work per step is tens of MFLOP).
//!
//! [`InferenceUnet::new`] copies the weights out of the burn module once, pre-arranged for
//! the matrix products: a convolution's weight `[C_out, C_in, k]` becomes `[k·C_in, C_out]`
//! with rows ordered `(tap, channel)`, stored as contiguous panels of 16 output channels (64 with AVX-512)
//! (`Panels`). Activations are channel-last sequences with zero rows
//! around each sample (`Seq`), so the receptive field of every output position is one
//! contiguous slice of the buffer and a convolution is a single matrix product whose
//! left-hand rows are overlapping windows of the buffer (no im2col copy). The stride-2
//! downsample is the same product with windows two rows apart; the transposed convolution
//! (k4, s2, p1) is one product with the four taps side by side, `[C_in, 4·C_out]`,
//! followed by the scatter `y[2u] = x[u]·W₁ + x[u−1]·W₃`, `y[2u+1] = x[u+1]·W₀ + x[u]·W₂`.
//! Bias, GroupNorm, Mish, FiLM and the residual sum are one pass over each conv's output.
//! Buffers are recycled between calls (`Buffers`): after the first forward a step
//! allocates nothing but the few-element list of skips.
//!
//! FiLM is `Linear(Mish([s; g]))` with `s` the step embedding and `g` the global condition;
//! because Mish acts per element this equals `W_s·Mish(s) + b + W_g·Mish(g)`: the step part
//! is computed once per scheduler ([`StepFilm`]), the global part once per re-plan
//! ([`GlobalFilm`]), and a denoising step adds the two rows.
//!
//! The matrix products use the `gemm` crate (the one burn-flex itself uses, so no new code
//! in the build), one call per weight panel. At batch 1 a product has 4–16 rows, so a step
//! is bound by reading the weights (15 MB for the quick U-Net, 1 GB for the paper's);
//! panels made a skinny product ~2× faster than the row-major `[k·C_in, C_out]` matrix
//! (4 × 1280 × 256: 58 vs 116 µs; 4 × 10240 × 2048: 4.4 vs 8.6 ms). It runs on one thread:
//! `gemm`'s own split of the row-major products over the two cores gained ~13 % per step,
//! less than the panels on one core, and splitting the panels over two rayon tasks gave
//! nothing beyond the noise on this shared 2-core machine (figures in the crate README);
//! a second thread also competes with the runtime's other work.
//!
//! With `policy.inference_weights = "f16"` the convolution panels hold half floats and the
//! products run [`half_gemm`]'s kernel: the quick U-Net's 15.8 MB of convolution weights,
//! more than the L3 this machine shares, become 7.9 MB, and a step takes about half the
//! time (crate README). FiLM and step-embedding weights stay `f32`: they run once per
//! re-plan or scheduler.

use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{GroupNorm, Linear};
use burn::tensor::Tensor;
use gemm::Parallelism;

use crate::config::InferenceWeights;
use crate::fused::mish_f32;
use crate::half_gemm;
use crate::unet::{
    ConditionalResidualBlock1d, ConditionalUnet1d, Conv1dBlock, sinusoidal_embedding,
};
use crate::{Error, Result};

fn values<const D: usize>(t: Tensor<D>, what: &str) -> Result<Vec<f32>> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Data(format!("reading the U-Net's {what}: {e:?}")))
}

/// Columns per weight panel: 16 (two AVX2 vectors, the row block of gemm's f32 kernel), or
/// 64 when gemm has its AVX-512 kernels (feature `x86-v4`) and the CPU runs them. Measured
/// on the product sequence of one quick-preset step (idle machine): 1.19 ms at 16 columns
/// with either kernel set, 1.01 ms at 64 with AVX-512; AVX2 at 64 columns took 1.52 ms.
fn panel_width() -> usize {
    #[cfg(all(feature = "x86-v4", target_arch = "x86_64"))]
    if std::arch::is_x86_feature_detected!("avx512f") {
        return 64;
    }
    16
}

/// A weight matrix `[depth, n]` as column panels of `width` columns, each panel
/// `[depth, width]` contiguous (the last one zero-padded). The product kernel walks a
/// panel as one forward stream; on the row-major matrix it read `depth` rows `4·n` bytes
/// apart, a page each at the paper's widths.
#[derive(Debug)]
struct Panels {
    data: PanelData,
    depth: usize,
    n: usize,
    width: usize,
}

/// Panel values: `f32` for gemm, or half-float bits for [`half_gemm`].
#[derive(Debug)]
enum PanelData {
    F32(Vec<f32>),
    F16(Vec<u16>),
}

impl Panels {
    /// From the row-major `w [depth, n]`, in `f32`.
    fn new(w: &[f32], depth: usize, n: usize) -> Self {
        Self::with(w, depth, n, InferenceWeights::F32)
    }

    /// From the row-major `w [depth, n]`, stored as `weights` asks where this CPU can
    /// multiply it (`f16` needs [`half_gemm::available`]).
    fn with(w: &[f32], depth: usize, n: usize, weights: InferenceWeights) -> Self {
        let half = weights == InferenceWeights::F16 && half_gemm::available();
        let width = if half {
            half_gemm::WIDTH
        } else {
            panel_width()
        };
        let mut data = vec![0.0; n.div_ceil(width) * depth * width];
        for (q, row) in w.chunks_exact(n).enumerate() {
            for (o, &v) in row.iter().enumerate() {
                data[(o / width * depth + q) * width + o % width] = v;
            }
        }
        let data = if half {
            PanelData::F16(data.into_iter().map(half_gemm::to_bits).collect())
        } else {
            PanelData::F32(data)
        };
        Self {
            data,
            depth,
            n,
            width,
        }
    }

    /// Values held per panel.
    fn panel_len(&self) -> usize {
        self.depth * self.width
    }

    /// Number of values held.
    fn len(&self) -> usize {
        match &self.data {
            PanelData::F32(d) => d.len(),
            PanelData::F16(d) => d.len(),
        }
    }
}

/// `out[i, :] (+)= Σ_q lhs[start + i·step + q] · w[q, :]` for `i < rows`, `q < depth`, with
/// `out` row-major `[rows, n]`. The windows of `lhs` may overlap (`step < depth`): that is
/// how a convolution reads its receptive fields.
fn matmul_rows(
    lhs: &[f32],
    start: usize,
    step: usize,
    rows: usize,
    w: &Panels,
    out: &mut [f32],
    accumulate: bool,
) {
    let (depth, n, width) = (w.depth, w.n, w.width);
    if rows == 0 || n == 0 {
        return;
    }
    assert!(depth > 0 && start + (rows - 1) * step + depth <= lhs.len());
    assert_eq!(w.len(), n.div_ceil(width) * w.panel_len());
    assert!(out.len() >= rows * n);
    match &w.data {
        PanelData::F32(d) => {
            for (p, panel) in d.chunks_exact(w.panel_len()).enumerate() {
                let cols = width.min(n - p * width);
                // SAFETY: the asserts above keep every element gemm reads (the `lhs`
                // windows, this panel) and writes (`out` rows `< rows`, columns
                // `p·width .. p·width + cols`) inside the slices; `out` does not alias the
                // inputs. gemm's view is transposed: `out^T [cols, rows] = panel^T · windows^T`.
                unsafe {
                    gemm::gemm(
                        cols,
                        rows,
                        depth,
                        out.as_mut_ptr().add(p * width),
                        n as isize,
                        1,
                        accumulate,
                        panel.as_ptr(),
                        width as isize,
                        1,
                        lhs.as_ptr().add(start),
                        step as isize,
                        1,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        Parallelism::None,
                    );
                }
            }
        }
        PanelData::F16(d) => {
            for (p, panel) in d.chunks_exact(w.panel_len()).enumerate() {
                let cols = width.min(n - p * width);
                half_gemm::panel_product(
                    &lhs[start..],
                    step,
                    rows,
                    depth,
                    panel,
                    cols,
                    &mut out[p * width..],
                    n,
                    accumulate,
                );
            }
        }
    }
}

/// Reusable buffers: `zeros` hands out a recycled vector when there is one, so repeated
/// forwards of the same shape stop allocating.
#[derive(Debug, Default)]
struct Buffers {
    free: Vec<Vec<f32>>,
}

impl Buffers {
    fn zeros(&mut self, n: usize) -> Vec<f32> {
        let mut v = self.free.pop().unwrap_or_default();
        v.clear();
        v.resize(n, 0.0);
        v
    }

    fn recycle(&mut self, v: Vec<f32>) {
        self.free.push(v);
    }
}

/// A batch of channel-last sequences `[B, pad + T + pad, C]` whose `pad` rows around each
/// sample are zero.
#[derive(Debug)]
struct Seq {
    data: Vec<f32>,
    batch: usize,
    len: usize,
    channels: usize,
    pad: usize,
}

impl Seq {
    fn zeros(bufs: &mut Buffers, batch: usize, len: usize, channels: usize, pad: usize) -> Self {
        Self {
            data: bufs.zeros(batch * (len + 2 * pad) * channels),
            batch,
            len,
            channels,
            pad,
        }
    }

    /// Rows per sample, padding included.
    fn stride(&self) -> usize {
        self.len + 2 * self.pad
    }

    /// The `T × C` values of sample `b`.
    fn sample(&self, b: usize) -> &[f32] {
        let start = (b * self.stride() + self.pad) * self.channels;
        &self.data[start..start + self.len * self.channels]
    }

    fn sample_mut(&mut self, b: usize) -> &mut [f32] {
        let start = (b * self.stride() + self.pad) * self.channels;
        &mut self.data[start..start + self.len * self.channels]
    }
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
struct Dense {
    w: Panels,
    b: Vec<f32>,
}

impl Dense {
    fn new(l: &Linear) -> Result<Self> {
        let (w, b, [d_in, d_out]) = linear_values(l)?;
        Ok(Self {
            w: Panels::new(&w, d_in, d_out),
            b,
        })
    }

    /// `x [rows, d_in]` → `[rows, d_out]`.
    fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y: Vec<f32> = (0..rows).flat_map(|_| self.b.iter().copied()).collect();
        matmul_rows(x, 0, self.w.depth, rows, &self.w, &mut y, true);
        y
    }
}

/// A convolution as `[k·C_in, C_out]`, rows `(tap, input channel)`.
#[derive(Debug)]
struct Conv {
    w: Panels,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
    k: usize,
}

impl Conv {
    fn new(conv: &Conv1d, weights: InferenceWeights) -> Result<Self> {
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
    fn same(&self, x: &Seq, bufs: &mut Buffers) -> Vec<f32> {
        let p = self.k / 2;
        assert!(x.channels == self.c_in && x.pad >= p);
        let rows = x.batch * x.stride() - 2 * x.pad;
        let mut out = bufs.zeros(rows * self.c_out);
        let c = x.channels;
        matmul_rows(&x.data, (x.pad - p) * c, c, rows, &self.w, &mut out, false);
        out
    }

    /// The stride-2 convolution (k3, p1): `T → T/2`.
    fn downsample(&self, x: &Seq, bufs: &mut Buffers) -> Seq {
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
struct Upsample {
    w: Panels,
    bias: Vec<f32>,
    c_in: usize,
    c_out: usize,
}

impl Upsample {
    fn new(conv: &ConvTranspose1d, weights: InferenceWeights) -> Result<Self> {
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
    fn forward(&self, x: &Seq, bufs: &mut Buffers) -> Seq {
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
struct ConvBlock {
    conv: Conv,
    norm: Norm,
}

impl ConvBlock {
    fn new(b: &Conv1dBlock, weights: InferenceWeights) -> Result<Self> {
        let conv = Conv::new(&b.conv, weights)?;
        let norm = Norm::new(&b.norm, conv.c_out)?;
        Ok(Self { conv, norm })
    }

    /// The block's output `[B·S − 2·pad, C_out]` in [`Conv::same`]'s row layout.
    fn forward(&self, x: &Seq, bufs: &mut Buffers) -> Vec<f32> {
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
struct ResBlock {
    block1: ConvBlock,
    block2: ConvBlock,
    /// FiLM `Linear(cond, 2C)` split by input rows: step embedding, global condition.
    film_step: Panels,
    film_global: Panels,
    film_bias: Vec<f32>,
    residual: Option<Conv>,
    channels: usize,
    film_offset: usize,
}

impl ResBlock {
    /// The FiLM projections stay `f32` whatever `weights` says: they run once per re-plan
    /// or scheduler, not per step.
    fn new(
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
    fn forward(&self, x: &Seq, film: &[f32], width: usize, bufs: &mut Buffers) -> Seq {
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

#[derive(Debug)]
struct DownLevel {
    res1: ResBlock,
    res2: ResBlock,
    downsample: Option<Conv>,
}

#[derive(Debug)]
struct UpLevel {
    res1: ResBlock,
    res2: ResBlock,
    upsample: Upsample,
}

/// FiLM step terms `W_s·Mish(s) + b` of every residual block, one row per scheduler
/// timestep.
#[derive(Clone, Debug)]
pub struct StepFilm {
    rows: usize,
    terms: Vec<f32>,
}

/// FiLM global terms `W_g·Mish(g)` of every residual block, one row per sample.
#[derive(Clone, Debug)]
pub struct GlobalFilm {
    batch: usize,
    terms: Vec<f32>,
}

impl GlobalFilm {
    /// Samples in the batch.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

/// The U-Net's weights in plain vectors with the buffers of its forward.
#[derive(Debug)]
pub struct InferenceUnet {
    step_mlp1: Dense,
    step_mlp2: Dense,
    down: Vec<DownLevel>,
    mid: Vec<ResBlock>,
    up: Vec<UpLevel>,
    final_block: ConvBlock,
    final_conv: Conv,
    step_embed_dim: usize,
    global_dim: usize,
    /// Width of a FiLM row: `Σ 2·C` over the residual blocks.
    film_width: usize,
    /// Zero rows around each sample: enough for the widest "same" padding and the
    /// resampling convs.
    pad: usize,
    bufs: Buffers,
}

impl InferenceUnet {
    /// Copies the weights of `unet` (any device; read once), the convolutions' stored as
    /// `weights` asks.
    pub fn new(unet: &ConditionalUnet1d, weights: InferenceWeights) -> Result<Self> {
        let mut offset = 0;
        let mut block = |r: &ConditionalResidualBlock1d| {
            let b = ResBlock::new(r, unet.step_embed_dim, offset, weights);
            offset += 2 * r.channels;
            b
        };
        let mut down = Vec::new();
        for l in &unet.down {
            down.push(DownLevel {
                res1: block(&l.res1)?,
                res2: block(&l.res2)?,
                downsample: l
                    .downsample
                    .as_ref()
                    .map(|c| Conv::new(c, weights))
                    .transpose()?,
            });
        }
        let mid = unet
            .mid
            .iter()
            .map(&mut block)
            .collect::<Result<Vec<_>>>()?;
        let mut up = Vec::new();
        for l in &unet.up {
            up.push(UpLevel {
                res1: block(&l.res1)?,
                res2: block(&l.res2)?,
                upsample: Upsample::new(&l.upsample, weights)?,
            });
        }
        let final_block = ConvBlock::new(&unet.final_block, weights)?;
        let final_conv = Conv::new(&unet.final_conv, weights)?;
        let kernel = final_block.conv.k;
        let first = &down
            .first()
            .ok_or_else(|| Error::Config("a U-Net without levels".into()))?
            .res1;
        let global_dim = first.film_global.depth;
        Ok(Self {
            step_mlp1: Dense::new(&unet.step_mlp1)?,
            step_mlp2: Dense::new(&unet.step_mlp2)?,
            down,
            mid,
            up,
            final_block,
            final_conv,
            step_embed_dim: unet.step_embed_dim,
            global_dim,
            film_width: offset,
            pad: (kernel / 2).max(1),
            bufs: Buffers::default(),
        })
    }

    fn blocks(&self) -> impl Iterator<Item = &ResBlock> {
        self.down
            .iter()
            .flat_map(|l| [&l.res1, &l.res2])
            .chain(&self.mid)
            .chain(self.up.iter().flat_map(|l| [&l.res1, &l.res2]))
    }

    /// How the convolution weights are stored: `F16` only where it was asked for and the
    /// CPU runs [`half_gemm`].
    pub fn weights(&self) -> InferenceWeights {
        match self.final_conv.w.data {
            PanelData::F32(_) => InferenceWeights::F32,
            PanelData::F16(_) => InferenceWeights::F16,
        }
    }

    /// Width of the global condition.
    pub fn global_dim(&self) -> usize {
        self.global_dim
    }

    /// FiLM step terms for the scheduler's `timesteps`.
    pub fn step_film(&self, timesteps: &[usize]) -> StepFilm {
        let (n, d) = (timesteps.len(), self.step_embed_dim);
        let mut h = self
            .step_mlp1
            .forward(&sinusoidal_embedding(timesteps, d), n);
        h.iter_mut().for_each(|v| *v = mish_f32(*v));
        let mut s = self.step_mlp2.forward(&h, n);
        s.iter_mut().for_each(|v| *v = mish_f32(*v));
        let mut terms = vec![0.0; n * self.film_width];
        for blk in self.blocks() {
            let w = blk.film_bias.len();
            let mut part: Vec<f32> = (0..n).flat_map(|_| blk.film_bias.iter().copied()).collect();
            matmul_rows(&s, 0, d, n, &blk.film_step, &mut part, true);
            for (row, p) in terms
                .chunks_exact_mut(self.film_width)
                .zip(part.chunks_exact(w))
            {
                row[blk.film_offset..blk.film_offset + w].copy_from_slice(p);
            }
        }
        StepFilm { rows: n, terms }
    }

    /// FiLM global terms for `batch` conditions `global [batch, global_dim]`.
    pub fn global_film(&self, global: &[f32], batch: usize) -> Result<GlobalFilm> {
        let g = self.global_dim;
        if batch == 0 || global.len() != batch * g {
            return Err(Error::Data(format!(
                "global condition of {} values for batch {batch} × {g}",
                global.len()
            )));
        }
        let m: Vec<f32> = global.iter().map(|&v| mish_f32(v)).collect();
        let mut terms = vec![0.0; batch * self.film_width];
        for blk in self.blocks() {
            let w = blk.film_bias.len();
            let mut part = vec![0.0; batch * w];
            matmul_rows(&m, 0, g, batch, &blk.film_global, &mut part, false);
            for (row, p) in terms
                .chunks_exact_mut(self.film_width)
                .zip(part.chunks_exact(w))
            {
                row[blk.film_offset..blk.film_offset + w].copy_from_slice(p);
            }
        }
        Ok(GlobalFilm { batch, terms })
    }

    /// The network output for `sample [B, T, A]` (`B = global.batch()`) at the timestep
    /// of row `index` of `step`, written to `out` (same shape). `T` must be divisible by
    /// `2^(levels − 1)`, as for the burn module.
    pub fn forward(
        &mut self,
        sample: &[f32],
        step: &StepFilm,
        index: usize,
        global: &GlobalFilm,
        out: &mut [f32],
    ) -> Result<()> {
        let a = self.final_conv.c_out;
        let batch = global.batch;
        let factor = 1 << (self.down.len() - 1);
        let len = sample.len() / (batch * a);
        if sample.len() != batch * len * a || len == 0 || !len.is_multiple_of(factor) {
            return Err(Error::Data(format!(
                "U-Net input of {} values is not {batch} sequences of T × {a} with T a multiple of {factor}",
                sample.len()
            )));
        }
        if out.len() != sample.len() || index >= step.rows {
            return Err(Error::Data(format!(
                "U-Net output of {} values for {} inputs, step index {index} of {}",
                out.len(),
                sample.len(),
                step.rows
            )));
        }
        let Self {
            down,
            mid,
            up,
            final_block,
            final_conv,
            film_width: fw,
            pad,
            bufs,
            ..
        } = self;
        let (fw, pad) = (*fw, *pad);
        let mut film = bufs.zeros(batch * fw);
        let step_row = &step.terms[index * fw..(index + 1) * fw];
        for (row, g) in film.chunks_exact_mut(fw).zip(global.terms.chunks_exact(fw)) {
            for ((f, g), s) in row.iter_mut().zip(g).zip(step_row) {
                *f = g + s;
            }
        }
        let mut h = Seq::zeros(bufs, batch, len, a, pad);
        for b in 0..batch {
            h.sample_mut(b)
                .copy_from_slice(&sample[b * len * a..(b + 1) * len * a]);
        }
        let mut skips = Vec::with_capacity(down.len());
        for l in down.iter() {
            let x = l.res1.forward(&h, &film, fw, bufs);
            bufs.recycle(h.data);
            let x = l.res2.forward(&x, &film, fw, bufs);
            h = match &l.downsample {
                Some(ds) => ds.downsample(&x, bufs),
                None => {
                    let mut copy = Seq::zeros(bufs, x.batch, x.len, x.channels, x.pad);
                    copy.data.copy_from_slice(&x.data);
                    copy
                }
            };
            skips.push(x);
        }
        for m in mid.iter() {
            let x = m.forward(&h, &film, fw, bufs);
            bufs.recycle(std::mem::replace(&mut h, x).data);
        }
        for l in up.iter() {
            let skip = skips
                .pop()
                .ok_or_else(|| Error::Config("fewer skips than up levels".into()))?;
            let (c1, c2) = (h.channels, skip.channels);
            let mut cat = Seq::zeros(bufs, batch, h.len, c1 + c2, pad);
            for b in 0..batch {
                let (x, s) = (h.sample(b), skip.sample(b));
                for ((row, x), s) in cat
                    .sample_mut(b)
                    .chunks_exact_mut(c1 + c2)
                    .zip(x.chunks_exact(c1))
                    .zip(s.chunks_exact(c2))
                {
                    row[..c1].copy_from_slice(x);
                    row[c1..].copy_from_slice(s);
                }
            }
            bufs.recycle(h.data);
            bufs.recycle(skip.data);
            let x = l.res1.forward(&cat, &film, fw, bufs);
            bufs.recycle(cat.data);
            let y = l.res2.forward(&x, &film, fw, bufs);
            bufs.recycle(x.data);
            h = l.upsample.forward(&y, bufs);
            bufs.recycle(y.data);
        }
        for s in skips {
            bufs.recycle(s.data);
        }
        let g = final_block.forward(&h, bufs);
        let c = final_block.conv.c_out;
        let s = h.stride();
        let mut f = Seq::zeros(bufs, batch, len, c, pad);
        for b in 0..batch {
            f.sample_mut(b)
                .copy_from_slice(&g[b * s * c..(b * s + len) * c]);
        }
        bufs.recycle(g);
        bufs.recycle(h.data);
        let y = final_conv.same(&f, bufs);
        for b in 0..batch {
            let src = &y[b * s * a..(b * s + len) * a];
            let dst = &mut out[b * len * a..(b + 1) * len * a];
            for (d, r) in dst.chunks_exact_mut(a).zip(src.chunks_exact(a)) {
                for i in 0..a {
                    d[i] = r[i] + final_conv.bias[i];
                }
            }
        }
        bufs.recycle(y);
        bufs.recycle(f.data);
        bufs.recycle(film);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::unet::UnetConfig;
    use burn::module::{Module, ModuleMapper, Param};
    use burn::tensor::{Device, TensorData};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    /// Adds seeded noise to every parameter, so that norms and biases are not the identity.
    struct Perturb(ChaCha8Rng);
    impl ModuleMapper for Perturb {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            p.map(|t| {
                let shape = t.dims();
                let noise: Vec<f32> = (0..shape.iter().product::<usize>())
                    .map(|_| 0.2 * self.0.sample::<f32, _>(StandardNormal))
                    .collect();
                let noise = Tensor::<D>::from_data(TensorData::new(noise, shape), &t.device());
                t + noise
            })
        }
    }

    /// Rounds every parameter to the nearest half float, so that `f16` storage loses
    /// nothing and the `f16` forward must match burn's as closely as the `f32` one.
    struct RoundToHalf;
    impl ModuleMapper for RoundToHalf {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            p.map(|t| {
                let shape = t.dims();
                let v: Vec<f32> = t
                    .into_data()
                    .iter::<f32>()
                    .map(|v| half::f16::from_f32(v).to_f32())
                    .collect();
                Tensor::<D>::from_data(TensorData::new(v, shape), &Device::flex())
            })
        }
    }

    fn normal(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.sample(StandardNormal)).collect()
    }

    /// Largest `|a − b| / max(1, |b|)`.
    fn max_rel_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs() / q.abs().max(1.0))
            .fold(0.0, f32::max)
    }

    fn check(down_dims: &[usize], kernel_size: usize, batch: usize, weights: InferenceWeights) {
        let device = Device::flex();
        device.seed(7);
        let config = UnetConfig {
            input_dim: 7,
            global_cond_dim: 12,
            step_embed_dim: 16,
            down_dims: down_dims.to_vec(),
            kernel_size,
            n_groups: 8,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut net = ConditionalUnet1d::new(&config, &device).map(&mut Perturb(rng.clone()));
        if weights == InferenceWeights::F16 {
            net = net.map(&mut RoundToHalf);
        }
        let horizon = 16;
        let x = normal(&mut rng, batch * horizon * 7);
        let g = normal(&mut rng, batch * 12);
        let timesteps = [90, 57, 3];
        let mut fast = InferenceUnet::new(&net, weights).unwrap();
        let step = fast.step_film(&timesteps);
        let global = fast.global_film(&g, batch).unwrap();
        for (index, &t) in timesteps.iter().enumerate() {
            let want: Vec<f32> = net
                .forward(
                    Tensor::<3>::from_data(
                        TensorData::new(x.clone(), [batch, horizon, 7]),
                        &device,
                    ),
                    &vec![t; batch],
                    Tensor::<2>::from_data(TensorData::new(g.clone(), [batch, 12]), &device),
                )
                .into_data()
                .try_to_vec()
                .unwrap();
            let mut got = vec![0.0; want.len()];
            // Twice: the second forward runs on recycled buffers.
            for _ in 0..2 {
                fast.forward(&x, &step, index, &global, &mut got).unwrap();
                let d = max_rel_diff(&got, &want);
                assert!(
                    d <= 1e-4,
                    "{weights:?} dims {down_dims:?} k {kernel_size} batch {batch} t {t}: differs by {d}"
                );
            }
            assert!(want.iter().any(|v| v.abs() > 0.1), "a trivial output");
        }
    }

    #[test]
    fn matches_the_burn_unet() {
        for dims in [&[16, 32][..], &[64, 128, 256]] {
            for kernel in [3, 5] {
                for batch in [1, 3] {
                    check(dims, kernel, batch, InferenceWeights::F32);
                }
            }
        }
    }

    #[test]
    fn half_weights_match_the_burn_unet_with_the_same_rounded_weights() {
        if !half_gemm::available() {
            eprintln!("no AVX2/FMA/F16C on this CPU: f16 weights fall back to f32 here");
        }
        for dims in [&[16, 32][..], &[64, 128, 256]] {
            for batch in [1, 3] {
                check(dims, 5, batch, InferenceWeights::F16);
            }
        }
        let device = Device::flex();
        let config = UnetConfig {
            input_dim: 7,
            global_cond_dim: 4,
            step_embed_dim: 16,
            down_dims: vec![16, 32],
            kernel_size: 5,
            n_groups: 8,
        };
        let net = ConditionalUnet1d::new(&config, &device);
        let fast = InferenceUnet::new(&net, InferenceWeights::F16).unwrap();
        let conv = &fast.down[0].res1.block1.conv.w;
        assert_eq!(
            matches!(conv.data, PanelData::F16(_)),
            half_gemm::available(),
            "the convolutions are stored in f16 exactly where the kernel runs"
        );
        assert_eq!(
            fast.weights() == InferenceWeights::F16,
            half_gemm::available()
        );
        assert!(matches!(
            fast.down[0].res1.film_global.data,
            PanelData::F32(_)
        ));
    }

    #[test]
    fn rejects_wrong_shapes() {
        let device = Device::flex();
        let config = UnetConfig {
            input_dim: 7,
            global_cond_dim: 4,
            step_embed_dim: 16,
            down_dims: vec![16, 32, 64],
            kernel_size: 5,
            n_groups: 8,
        };
        let mut fast = InferenceUnet::new(
            &ConditionalUnet1d::new(&config, &device),
            InferenceWeights::F32,
        )
        .unwrap();
        assert!(fast.global_film(&[0.0; 5], 1).is_err());
        let step = fast.step_film(&[1]);
        let global = fast.global_film(&[0.0; 4], 1).unwrap();
        // T = 6 is not a multiple of 4 (two downsamplings).
        let mut out = vec![0.0; 6 * 7];
        assert!(
            fast.forward(&[0.0; 6 * 7], &step, 0, &global, &mut out)
                .is_err()
        );
        let mut out = vec![0.0; 8 * 7];
        assert!(
            fast.forward(&[0.0; 8 * 7], &step, 1, &global, &mut out)
                .is_err()
        );
        assert!(
            fast.forward(&[0.0; 8 * 7], &step, 0, &global, &mut out)
                .is_ok()
        );
    }
}
