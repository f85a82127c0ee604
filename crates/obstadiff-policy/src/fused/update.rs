//! Parameter updates in one pass over contiguous `f32` buffers: the flex kernels behind
//! [`super::adamw_step`] and [`super::ema_blend`]. Each does the same `f32` operations in
//! the same order as burn's composition (burn-optim's `AdamW`, our EMA's two scaled terms),
//! so the results are bit-for-bit those of burn's ops, without their intermediate passes.

use rayon::prelude::*;

use super::AdamWStep;

/// Elements per parallel chunk: large enough that a chunk outweighs rayon's scheduling.
const CHUNK: usize = 1 << 15;

/// One AdamW step in place: the moments `m`, `v` and the parameter `p` from its gradient
/// `g`, as burn-optim 0.22.1's `AdamW` without AMSGrad or cautious decay.
pub(crate) fn adamw(p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], s: AdamWStep) {
    let (f1, f2) = (1.0 - s.beta_1, 1.0 - s.beta_2);
    let update = |p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32]| {
        for (((p, m), v), &g) in p.iter_mut().zip(m).zip(v).zip(g) {
            *m = *m * s.beta_1 + g * f1;
            *v = *v * s.beta_2 + g * g * f2;
            let delta = (*m / s.correction_1) / ((*v / s.correction_2).sqrt() + s.epsilon);
            *p = *p * s.decay - delta * s.lr;
        }
    };
    p.par_chunks_mut(CHUNK)
        .zip(m.par_chunks_mut(CHUNK))
        .zip(v.par_chunks_mut(CHUNK))
        .zip(g.par_chunks(CHUNK))
        .for_each(|(((p, m), v), g)| update(p, m, v, g));
}

/// `average·keep + current·take` in place.
pub(crate) fn blend(average: &mut [f32], current: &[f32], keep: f32, take: f32) {
    average
        .par_chunks_mut(CHUNK)
        .zip(current.par_chunks(CHUNK))
        .for_each(|(a, c)| {
            for (a, &c) in a.iter_mut().zip(c) {
                *a = *a * keep + c * take;
            }
        });
}
