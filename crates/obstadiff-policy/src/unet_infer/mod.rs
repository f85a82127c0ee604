//! Inference-only forward of the conditional U-Net ([`crate::unet`]) in plain Rust: the same
//! arithmetic as [`ConditionalUnet1d::forward`](crate::unet::ConditionalUnet1d::forward), without burn's per-op overhead, which was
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
//! nothing beyond the noise on this shared 2-core machine (figures in docs/performance.md);
//! a second thread also competes with the runtime's other work.
//!
//! With `policy.inference_weights = "f16"` the convolution panels hold half floats and the
//! products run [`half_gemm`](crate::half_gemm)'s kernel: the quick U-Net's 15.8 MB of convolution weights,
//! more than the L3 this machine shares, become 7.9 MB, and a step takes about half the
//! time (docs/performance.md). FiLM and step-embedding weights stay `f32`: they run once per
//! re-plan or scheduler.
//!
//! The files: `panels.rs` (the panels and their product), `buffers.rs` (recycled buffers,
//! padded sequences), `layers.rs` (convolutions, GroupNorm → Mish, the residual blocks) and
//! `network.rs` (the assembly, FiLM terms and forward).

mod buffers;
mod layers;
mod network;
mod panels;
#[cfg(test)]
mod tests;

pub use network::{GlobalFilm, InferenceUnet, StepFilm};
