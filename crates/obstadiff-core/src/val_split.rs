//! The held-out episodes exactly as Diffusion Policy draws them, so that a model trained
//! on the paper's 90 demonstrations holds out the same 9 as the authors' code would.
//!
//! Diffusion Policy's `get_val_mask` (diffusion_policy/common/sampler.py) holds out
//! `min(max(1, round(n · ratio)), n − 1)` episodes — Python's `round`, ties to even — and
//! picks them with `np.random.default_rng(seed).choice(n, size, replace=False)`. This
//! module reproduces that bit for bit: numpy's `SeedSequence`, its `PCG64` bit generator
//! and `Generator.choice`'s two sampling branches, each in its own file.
//!
//! Inputs Diffusion Policy accepts but that can only be a mistake — a negative ratio, a
//! ratio of 1 or more, fewer than two episodes, more episodes than numpy's 32-bit bounded
//! draws cover — are refused; for every accepted input the result equals numpy's.

mod choice;
mod pcg64;
mod seed_sequence;

use crate::{Error, Result};

/// The held-out episode indices, sorted: `np.nonzero(get_val_mask(n_episodes, val_ratio,
/// seed))[0]`. A ratio of 0 holds out nothing.
pub fn val_episodes(n_episodes: usize, val_ratio: f64, seed: u64) -> Result<Vec<usize>> {
    let mut val = choice_order(n_episodes, val_ratio, seed)?;
    val.sort_unstable();
    Ok(val)
}

/// The held-out episodes in the order `default_rng(seed).choice(n_episodes, n_val,
/// replace=False)` returns them, before `get_val_mask` turns them into a mask; shown so
/// the whole draw, not only the chosen set, can be checked against numpy.
pub fn choice_order(n_episodes: usize, val_ratio: f64, seed: u64) -> Result<Vec<usize>> {
    let Some(n_val) = n_val(n_episodes, val_ratio)? else {
        return Ok(Vec::new());
    };
    // `n_val` checked that `n_episodes` fits in a `u32`.
    let (pop, size) = (n_episodes as u32, n_val as u32);
    let mut rng = pcg64::Pcg64::from_seed(seed);
    let idx = choice::choice_without_replacement(&mut rng, pop, size);
    Ok(idx.into_iter().map(|i| i as usize).collect())
}

/// How many episodes `get_val_mask` holds out, or `None` for a ratio of 0; an error for
/// inputs refused (see the module docs).
fn n_val(n_episodes: usize, val_ratio: f64) -> Result<Option<usize>> {
    if !val_ratio.is_finite() || !(0.0..1.0).contains(&val_ratio) {
        return Err(Error::InvalidValue(format!(
            "the validation ratio must be at least 0 and below 1, got {val_ratio}"
        )));
    }
    if val_ratio == 0.0 {
        return Ok(None);
    }
    if n_episodes < 2 {
        return Err(Error::InvalidValue(format!(
            "holding out a validation share needs at least 2 episodes (one to hold out, \
             one to train on), got {n_episodes}; set the ratio to 0 for no validation"
        )));
    }
    if u32::try_from(n_episodes).is_err() {
        return Err(Error::InvalidValue(format!(
            "{n_episodes} episodes are more than numpy's split is reproduced for ({})",
            u32::MAX
        )));
    }
    // Python's `round` of `n * ratio` (a double product) rounds half to even.
    let rounded = (n_episodes as f64 * val_ratio).round_ties_even() as usize;
    Ok(Some(rounded.clamp(1, n_episodes - 1)))
}

#[cfg(test)]
mod tests {
    use super::*;

    // Expected values: numpy's output for Diffusion Policy's `get_val_mask` and for
    // `np.random.default_rng(seed).choice(n, n_val, replace=False)`.

    #[test]
    fn the_papers_split_matches_numpy() {
        assert_eq!(
            val_episodes(90, 0.1, 42).unwrap(),
            [7, 18, 37, 54, 62, 64, 74, 85, 87]
        );
        assert_eq!(
            choice_order(90, 0.1, 42).unwrap(),
            [18, 64, 74, 54, 37, 62, 87, 85, 7]
        );
        assert_eq!(
            val_episodes(90, 0.1, 0).unwrap(),
            [1, 3, 6, 15, 22, 26, 42, 52, 69]
        );
        assert_eq!(
            val_episodes(270, 0.1, 42).unwrap(),
            [
                21, 23, 33, 48, 50, 98, 107, 108, 118, 132, 133, 161, 173, 175, 185, 188, 189, 195,
                203, 209, 213, 220, 247, 248, 249, 259, 269
            ]
        );
    }

    #[test]
    fn both_branches_of_numpys_choice_match() {
        // 20000 episodes, 5 %: numpy's partial shuffle; 1 %: Floyd's algorithm.
        let tail = val_episodes(20_000, 0.05, 42).unwrap();
        assert_eq!((tail.len(), tail.iter().sum::<usize>()), (1000, 10_099_666));
        assert_eq!(
            choice_order(20_000, 0.05, 42).unwrap()[..5],
            [9742, 18275, 6853, 10003, 11897]
        );
        let floyd = val_episodes(20_000, 0.01, 7).unwrap();
        assert_eq!((floyd.len(), floyd.iter().sum::<usize>()), (200, 2_057_229));
        assert_eq!(
            choice_order(20_000, 0.01, 7).unwrap()[..5],
            [7344, 837, 606, 8210, 8755]
        );
    }

    #[test]
    fn rounds_half_to_even_and_keeps_one_of_each() {
        let count = |n, r| n_val(n, r).unwrap().unwrap();
        assert_eq!(count(90, 0.1), 9);
        assert_eq!(count(10, 0.25), 2); // 2.5 → 2, not 3
        assert_eq!(count(26, 0.25), 6); // 6.5 → 6
        assert_eq!(count(14, 0.25), 4); // 3.5 → 4
        assert_eq!(count(2, 0.1), 1); // at least one held out
        assert_eq!(count(2, 0.9), 1); // at least one left to train on
        assert_eq!(n_val(90, 0.0).unwrap(), None);
    }

    #[test]
    fn refuses_inputs_that_can_only_be_mistakes() {
        for ratio in [-0.1, 1.0, 1.5, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert!(val_episodes(90, ratio, 0).is_err(), "ratio {ratio}");
        }
        assert!(val_episodes(1, 0.1, 0).is_err());
        assert!(val_episodes(0, 0.1, 0).is_err());
        assert_eq!(val_episodes(0, 0.0, 0).unwrap(), Vec::<usize>::new());
        assert_eq!(val_episodes(90, 0.0, 42).unwrap(), Vec::<usize>::new());
    }
}
