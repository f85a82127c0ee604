//! The U-Net assembled from its layers ([`InferenceUnet`]), its FiLM terms per scheduler and
//! per re-plan, and its forward.

use super::buffers::{Buffers, Seq};
use super::layers::{Conv, ConvBlock, Dense, ResBlock, Upsample};
use super::panels::{PanelData, matmul_rows};
use crate::config::InferenceWeights;
use crate::fused::mish_f32;
use crate::unet::{ConditionalResidualBlock1d, ConditionalUnet1d, sinusoidal_embedding};
use crate::{Error, Result};

#[derive(Debug)]
pub(super) struct DownLevel {
    pub(super) res1: ResBlock,
    res2: ResBlock,
    downsample: Option<Conv>,
}

#[derive(Debug)]
pub(super) struct UpLevel {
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
    pub(super) down: Vec<DownLevel>,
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
    /// CPU runs [`half_gemm`](crate::half_gemm).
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
