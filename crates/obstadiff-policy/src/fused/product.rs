//! The one matrix product of the fused convolutions: gemm on strided `f32` slices.

use gemm::Parallelism;

/// An operand of [`product`]: a matrix in `data` with the given row and column strides
/// (a transposed operand swaps them).
#[derive(Clone, Copy)]
pub(super) struct View<'a> {
    data: &'a [f32],
    rs: usize,
    cs: usize,
}

impl<'a> View<'a> {
    /// A row-major matrix with `cols` columns.
    pub fn rows(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [f32], cols: usize) -> Self {
        Self {
            data,
            rs: 1,
            cs: cols,
        }
    }
}

/// Index one past the last element of an `rows × cols` matrix with strides `rs`, `cs`.
fn extent(rs: usize, cs: usize, rows: usize, cols: usize) -> usize {
    if rows == 0 || cols == 0 {
        0
    } else {
        (rows - 1) * rs + (cols - 1) * cs + 1
    }
}

/// burn-flex's rule for threading a product (its matmul's `PARALLEL_THRESHOLD`): on the
/// rayon pool from `192³` multiply-adds, on the calling thread below.
pub(super) fn parallelism(m: usize, n: usize, k: usize) -> Parallelism {
    if m.saturating_mul(n).saturating_mul(k) >= 192 * 192 * 192 {
        Parallelism::Rayon(0)
    } else {
        Parallelism::None
    }
}

/// `dst [m, n] (+)= lhs [m, k] · rhs [k, n]`, `dst` with strides `(rs, cs)`.
pub(super) fn product(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: View,
    rhs: View,
    parallelism: Parallelism,
) {
    assert!(dst.len() >= extent(dst_rs, dst_cs, m, n));
    assert!(lhs.data.len() >= extent(lhs.rs, lhs.cs, m, k));
    assert!(rhs.data.len() >= extent(rhs.rs, rhs.cs, k, n));
    // Two distinct output elements must not share a place, or gemm's writes would race.
    assert!(m <= 1 || n <= 1 || dst_rs >= n * dst_cs || dst_cs >= m * dst_rs);
    if m == 0 || n == 0 {
        return;
    }
    // SAFETY: the asserts keep every element gemm reads (`lhs`, `rhs` at their strides)
    // and writes (`dst` at its strides, no two outputs in one place) inside its slice;
    // `dst` is a unique borrow, so it aliases neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.cs as isize,
            lhs.rs as isize,
            rhs.data.as_ptr(),
            rhs.cs as isize,
            rhs.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}
