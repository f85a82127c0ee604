//! GroupNorm → activation on contiguous `f32` buffers: the flex kernels behind
//! [`super::group_norm_act`]. Statistics as burn's `GroupNorm` (mean and biased variance over
//! the group's channels and all positions), then `act(γ·x̂ + β)`. The backward recomputes the
//! group statistics from the input instead of saving them: one extra pass over data that is
//! in cache, no extra tensors in the graph.
//!
//! A group is visited as contiguous runs: one channel's positions (channels first) or the
//! group's channels at one position (channels last). Sums run over eight independent `f32`
//! lanes, so they vectorise, and each run's total is added in `f64`.

use super::{Activation, ChannelAxis, GroupNormSpec, mish_f32, mish_slope_f32};

/// The shape of a GroupNorm input: `batch` samples of `channels × positions`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geometry {
    pub batch: usize,
    pub channels: usize,
    pub positions: usize,
}

impl Geometry {
    /// From a shape `[N, C, S…]` (channels first) or `[N, S, C]` (channels last).
    pub fn of(dims: &[usize], axis: ChannelAxis) -> Self {
        let (batch, rest) = (dims[0], &dims[1..]);
        let (channels, positions) = match axis {
            ChannelAxis::First => (rest[0], rest[1..].iter().product()),
            ChannelAxis::Last => (
                rest[rest.len() - 1],
                rest[..rest.len() - 1].iter().product(),
            ),
        };
        Self {
            batch,
            channels,
            positions,
        }
    }
}

/// One contiguous run of a group: elements `start .. start + len`, of channel `channel`
/// (channels first) or of channels `channel .. channel + len` (channels last).
#[derive(Clone, Copy)]
struct Run {
    start: usize,
    len: usize,
    channel: usize,
}

/// The runs of group `g` of sample `b`.
fn runs(geo: Geometry, spec: GroupNormSpec, b: usize, g: usize) -> impl Iterator<Item = Run> {
    let per_group = geo.channels / spec.groups;
    let sample = b * geo.channels * geo.positions;
    let (count, first) = match spec.axis {
        ChannelAxis::First => (per_group, true),
        ChannelAxis::Last => (geo.positions, false),
    };
    (0..count).map(move |i| {
        if first {
            let channel = g * per_group + i;
            Run {
                start: sample + channel * geo.positions,
                len: geo.positions,
                channel,
            }
        } else {
            Run {
                start: sample + i * geo.channels + g * per_group,
                len: per_group,
                channel: g * per_group,
            }
        }
    })
}

const LANES: usize = 8;

/// `Σ f(a_i, b_i)` over eight lanes.
fn lane_sum(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f64 {
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&x, &y)| f(x, y) as f64)
        .sum();
    for (xa, xb) in ca.zip(cb) {
        for l in 0..LANES {
            acc[l] += f(xa[l], xb[l]);
        }
    }
    acc.iter().map(|&v| v as f64).sum::<f64>() + tail
}

/// Mean and `1/√(var + ε)` of one group (two passes, as burn).
fn group_stats(x: &[f32], geo: Geometry, spec: GroupNormSpec, b: usize, g: usize) -> (f32, f32) {
    let count = (geo.channels / spec.groups * geo.positions) as f64;
    let slice = |r: Run| &x[r.start..r.start + r.len];
    let sum: f64 = runs(geo, spec, b, g)
        .map(|r| lane_sum(slice(r), slice(r), |v, _| v))
        .sum();
    let mean = (sum / count) as f32;
    let squares: f64 = runs(geo, spec, b, g)
        .map(|r| lane_sum(slice(r), slice(r), |v, _| (v - mean) * (v - mean)))
        .sum();
    (mean, (1.0 / (squares / count + spec.epsilon).sqrt()) as f32)
}

fn activate(act: Activation, z: f32) -> f32 {
    match act {
        Activation::Identity => z,
        Activation::Relu => z.max(0.0),
        Activation::Mish => mish_f32(z),
    }
}

fn slope(act: Activation, z: f32) -> f32 {
    match act {
        Activation::Identity => 1.0,
        Activation::Relu => {
            if z > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Activation::Mish => mish_slope_f32(z),
    }
}

/// `(γ, β)` of element `k` of a run.
fn affine<'a>(
    spec: GroupNormSpec,
    run: Run,
    gamma: &'a [f32],
    beta: &'a [f32],
) -> impl Fn(usize) -> (f32, f32) + 'a {
    let (c, last) = (run.channel, spec.axis == ChannelAxis::Last);
    move |k| {
        let c = if last { c + k } else { c };
        (gamma[c], beta[c])
    }
}

/// `act(γ·x̂ + β)` for every group.
pub(crate) fn forward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    geo: Geometry,
    spec: GroupNormSpec,
) -> Vec<f32> {
    let mut y = vec![0.0f32; x.len()];
    for b in 0..geo.batch {
        for g in 0..spec.groups {
            let (mean, rstd) = group_stats(x, geo, spec, b, g);
            for run in runs(geo, spec, b, g) {
                let ab = affine(spec, run, gamma, beta);
                let span = run.start..run.start + run.len;
                for (k, (yo, &xi)) in y[span.clone()].iter_mut().zip(&x[span]).enumerate() {
                    let (ga, be) = ab(k);
                    *yo = activate(spec.act, (xi - mean) * rstd * ga + be);
                }
            }
        }
    }
    y
}

/// The gradients `(dx, dγ, dβ)` of `Σ grad·act(γ·x̂ + β)`:
/// with `dz = grad·act'(z)` and `h = dz·γ`, `dx = rstd·(h − mean(h) − x̂·mean(h·x̂))` per
/// group, `dγ_c = Σ dz·x̂`, `dβ_c = Σ dz` over the batch and positions.
pub(crate) fn backward(
    x: &[f32],
    gamma: &[f32],
    beta: &[f32],
    grad: &[f32],
    geo: Geometry,
    spec: GroupNormSpec,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    // dz first, in dx's buffer; then the sums; then dx in place.
    let mut dx = vec![0.0f32; x.len()];
    let mut dgamma = vec![0.0f64; geo.channels];
    let mut dbeta = vec![0.0f64; geo.channels];
    let count = (geo.channels / spec.groups * geo.positions) as f64;
    let last = spec.axis == ChannelAxis::Last;
    for b in 0..geo.batch {
        for g in 0..spec.groups {
            let (mean, rstd) = group_stats(x, geo, spec, b, g);
            let (mut sum_h, mut sum_hx) = (0.0f64, 0.0f64);
            for run in runs(geo, spec, b, g) {
                let ab = affine(spec, run, gamma, beta);
                let span = run.start..run.start + run.len;
                let (xs, dz) = (&x[span.clone()], &mut dx[span.clone()]);
                for (k, (d, (&xi, &gi))) in
                    dz.iter_mut().zip(xs.iter().zip(&grad[span])).enumerate()
                {
                    let (ga, be) = ab(k);
                    *d = gi * slope(spec.act, (xi - mean) * rstd * ga + be);
                }
                if last {
                    // Channels along the run: per-channel sums, h = dz·γ_c element-wise.
                    let c = run.channel..run.channel + run.len;
                    for (k, (&d, &xi)) in dz.iter().zip(xs).enumerate() {
                        let xh = (xi - mean) * rstd;
                        let ga = gamma[c.start + k];
                        dgamma[c.start + k] += (d * xh) as f64;
                        dbeta[c.start + k] += d as f64;
                        sum_h += (d * ga) as f64;
                        sum_hx += (d * ga * xh) as f64;
                    }
                } else {
                    // One channel: γ_c factors out of the run's sums.
                    let s_dz = lane_sum(dz, dz, |d, _| d);
                    let s_dzxh = lane_sum(dz, xs, |d, xi| d * (xi - mean)) * rstd as f64;
                    let ga = gamma[run.channel] as f64;
                    dgamma[run.channel] += s_dzxh;
                    dbeta[run.channel] += s_dz;
                    sum_h += s_dz * ga;
                    sum_hx += s_dzxh * ga;
                }
            }
            let (mean_h, mean_hx) = ((sum_h / count) as f32, (sum_hx / count) as f32);
            for run in runs(geo, spec, b, g) {
                let ab = affine(spec, run, gamma, beta);
                let span = run.start..run.start + run.len;
                for (k, (d, &xi)) in dx[span.clone()].iter_mut().zip(&x[span]).enumerate() {
                    let xh = (xi - mean) * rstd;
                    *d = rstd * (*d * ab(k).0 - mean_h - xh * mean_hx);
                }
            }
        }
    }
    let narrow = |v: Vec<f64>| v.into_iter().map(|s| s as f32).collect();
    (dx, narrow(dgamma), narrow(dbeta))
}
