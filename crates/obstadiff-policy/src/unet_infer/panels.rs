//! Weight matrices stored as column panels ([`Panels`], `f32` or half floats) and the one
//! matrix product of the inference U-Net over them ([`matmul_rows`]).

use gemm::Parallelism;

use crate::config::InferenceWeights;
use crate::half_gemm;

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
pub(super) struct Panels {
    pub(super) data: PanelData,
    pub(super) depth: usize,
    n: usize,
    width: usize,
}

/// Panel values: `f32` for gemm, or half-float bits for [`half_gemm`].
#[derive(Debug)]
pub(super) enum PanelData {
    F32(Vec<f32>),
    F16(Vec<u16>),
}

impl Panels {
    /// From the row-major `w [depth, n]`, in `f32`.
    pub(super) fn new(w: &[f32], depth: usize, n: usize) -> Self {
        Self::with(w, depth, n, InferenceWeights::F32)
    }

    /// From the row-major `w [depth, n]`, stored as `weights` asks where this CPU can
    /// multiply it (`f16` needs [`half_gemm::available`]).
    pub(super) fn with(w: &[f32], depth: usize, n: usize, weights: InferenceWeights) -> Self {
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
pub(super) fn matmul_rows(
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
