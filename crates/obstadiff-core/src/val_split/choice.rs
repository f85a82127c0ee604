//! numpy's `Generator.choice(pop_size, size, replace=False, shuffle=True)` without `p`
//! (numpy/random/_generator.pyx), with the bounded draws it makes
//! (`random_bounded_uint64(…, use_masked=False)` in
//! numpy/random/src/distributions/distributions.c).

use std::collections::HashSet;

use super::pcg64::Pcg64;

/// Above this population a large sample is drawn by a partial shuffle.
const TAIL_SHUFFLE_MIN_POP: u32 = 10_000;
/// With `shuffle=True` the partial shuffle is taken when `size > pop_size / 50`.
const TAIL_SHUFFLE_CUTOFF: u32 = 50;

/// `size` distinct values of `0..pop_size` in the order numpy returns them (`size <=
/// pop_size`). Every bound is below `u32::MAX`, where numpy makes 32-bit draws.
pub(super) fn choice_without_replacement(rng: &mut Pcg64, pop_size: u32, size: u32) -> Vec<u32> {
    debug_assert!(size <= pop_size);
    if pop_size > TAIL_SHUFFLE_MIN_POP && size > pop_size / TAIL_SHUFFLE_CUTOFF {
        tail_shuffle(rng, pop_size, size)
    } else {
        floyd(rng, pop_size, size)
    }
}

/// numpy's large-sample branch: `_shuffle_int` over `0..pop_size` from the last position
/// down to `max(pop_size - size, 1)`, then the last `size` entries.
fn tail_shuffle(rng: &mut Pcg64, pop_size: u32, size: u32) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..pop_size).collect();
    shuffle_down_to(rng, &mut idx, (pop_size - size).max(1));
    idx.split_off((pop_size - size) as usize)
}

/// numpy's small-sample branch: Floyd's algorithm (for `j` in `pop_size - size..pop_size`,
/// draw from `0..=j` and take `j` itself if the draw was taken before), then a full
/// `_shuffle_int`. numpy's open-addressing table only answers "taken before?", so a
/// `HashSet` gives the same values.
fn floyd(rng: &mut Pcg64, pop_size: u32, size: u32) -> Vec<u32> {
    let mut taken = HashSet::with_capacity(size as usize);
    let mut idx = Vec::with_capacity(size as usize);
    for j in pop_size - size..pop_size {
        let val = bounded(rng, j);
        let pick = if taken.insert(val) { val } else { j };
        taken.insert(pick);
        idx.push(pick);
    }
    shuffle_down_to(rng, &mut idx, 1);
    idx
}

/// `_shuffle_int(n, first)`: Fisher–Yates from position `n - 1` down to `first`, each
/// swap partner drawn from `0..=i`.
fn shuffle_down_to(rng: &mut Pcg64, data: &mut [u32], first: u32) {
    let n = data.len() as u32;
    for i in (first..n).rev() {
        let j = bounded(rng, i);
        data.swap(i as usize, j as usize);
    }
}

/// `random_bounded_uint64(bitgen, 0, max, 0, use_masked=False)` for `max < u32::MAX`
/// (numpy draws 32 bits when the bound fits them): no draw for zero, else
/// `buffered_bounded_lemire_uint32`, Lemire's multiply-and-reject.
fn bounded(rng: &mut Pcg64, max: u32) -> u32 {
    if max == 0 {
        return 0;
    }
    debug_assert!(
        max < u32::MAX,
        "numpy draws a bound of u32::MAX differently"
    );
    let range = max + 1;
    let mut m = u64::from(rng.next_u32()) * u64::from(range);
    if (m as u32) < range {
        let threshold = (u32::MAX - max) % range;
        while (m as u32) < threshold {
            m = u64::from(rng.next_u32()) * u64::from(range);
        }
    }
    (m >> 32) as u32
}
