//! Training sequences as Diffusion Policy samples them, and the episode split (§4.1).
//!
//! A sample is a window of `horizon` consecutive frames of one episode; observations
//! are its first `T_o` frames and actions all `horizon` frames (the executed slice starts
//! at frame `T_o − 1`, the current step). Windows may start up to `pad_before` frames
//! before the episode and end up to `pad_after` frames after it; out-of-episode frames
//! repeat the first or last frame. With `T_o = 2`, `T_a = 8`: `pad_before = 1`,
//! `pad_after = 7`, so an episode of `L` frames gives `L − 16 + 1 + 7 + 1` samples.
//!
//! The split holds out `max(1, round(n · ratio))` episodes (at most `n − 1`), chosen by a
//! ChaCha8 generator seeded with the split seed (paper: seed 42, 10 %). The count follows
//! Diffusion Policy's `get_val_mask`; the choice itself is this crate's own generator, not
//! numpy's bit stream.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::{Error, Result};

/// Window length and padding of the sampler.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SequenceSpec {
    pub horizon: usize,
    pub pad_before: usize,
    pub pad_after: usize,
}

impl SequenceSpec {
    /// Diffusion Policy's padding for `T_o` observation and `T_a` action steps.
    pub fn diffusion_policy(horizon: usize, n_obs_steps: usize, n_action_steps: usize) -> Self {
        Self {
            horizon,
            pad_before: n_obs_steps.saturating_sub(1),
            pad_after: n_action_steps.saturating_sub(1),
        }
    }
}

/// Every training window of a set of episodes.
#[derive(Clone, Debug)]
pub struct SequenceSampler {
    spec: SequenceSpec,
    /// `(episode start, episode end, window offset)` per sample; the offset may be
    /// negative (padding before the episode).
    windows: Vec<(usize, usize, isize)>,
}

impl SequenceSampler {
    /// Windows of the chosen `episodes`, given the cumulative `episode_ends` of a buffer.
    pub fn new(episode_ends: &[u64], episodes: &[usize], spec: SequenceSpec) -> Result<Self> {
        if spec.horizon == 0 {
            return Err(Error::InvalidValue(
                "sequence horizon must be at least 1".into(),
            ));
        }
        check_episode_ends(episode_ends)?;
        let mut windows = Vec::new();
        for &ep in episodes {
            let end = *episode_ends.get(ep).ok_or_else(|| {
                Error::InvalidValue(format!(
                    "episode {ep} does not exist ({} episodes)",
                    episode_ends.len()
                ))
            })? as usize;
            let start = if ep == 0 {
                0
            } else {
                episode_ends[ep - 1] as usize
            };
            let len = (end - start) as isize;
            let min_offset = -(spec.pad_before as isize);
            let max_offset = len - spec.horizon as isize + spec.pad_after as isize;
            for offset in min_offset..=max_offset {
                windows.push((start, end, offset));
            }
        }
        Ok(Self { spec, windows })
    }

    pub fn len(&self) -> usize {
        self.windows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.windows.is_empty()
    }

    pub fn spec(&self) -> SequenceSpec {
        self.spec
    }

    /// The global frame range of the episode sample `i` comes from.
    pub fn episode(&self, i: usize) -> Option<std::ops::Range<usize>> {
        self.windows.get(i).map(|&(start, end, _)| start..end)
    }

    /// Global frame indices of sample `i`: `horizon` entries, padded by repetition.
    pub fn frames(&self, i: usize) -> Option<Vec<usize>> {
        let &(start, end, offset) = self.windows.get(i)?;
        Some(
            (0..self.spec.horizon as isize)
                .map(|k| {
                    (start as isize + offset + k).clamp(start as isize, end as isize - 1) as usize
                })
                .collect(),
        )
    }
}

/// Checks that `episode_ends` is strictly increasing and non-empty episodes only.
pub fn check_episode_ends(episode_ends: &[u64]) -> Result<()> {
    let mut prev = 0;
    for (i, &e) in episode_ends.iter().enumerate() {
        if e <= prev {
            return Err(Error::InvalidValue(format!(
                "episode_ends must be strictly increasing with no empty episode; entry {i} is {e} after {prev}"
            )));
        }
        prev = e;
    }
    Ok(())
}

/// `(train, validation)` episode indices, each sorted.
pub fn split_episodes(n_episodes: usize, val_ratio: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let all: Vec<usize> = (0..n_episodes).collect();
    if n_episodes < 2 || val_ratio <= 0.0 {
        return (all, Vec::new());
    }
    let n_val = ((n_episodes as f64 * val_ratio).round() as usize).clamp(1, n_episodes - 1);
    let mut order = all;
    order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let mut val = order[..n_val].to_vec();
    let mut train = order[n_val..].to_vec();
    val.sort_unstable();
    train.sort_unstable();
    (train, val)
}

#[cfg(test)]
mod tests {
    use super::*;

    const DP: SequenceSpec = SequenceSpec {
        horizon: 16,
        pad_before: 1,
        pad_after: 7,
    };

    #[test]
    fn padding_and_indexing_follow_diffusion_policy() {
        assert_eq!(SequenceSpec::diffusion_policy(16, 2, 8), DP);
        // Two episodes of 20 and 10 frames.
        let s = SequenceSampler::new(&[20, 30], &[0, 1], DP).unwrap();
        // 20 − 16 + 1 + 7 + 1 = 13 and 10 − 16 + 9 = 3 windows.
        assert_eq!(s.len(), 16);
        let first = s.frames(0).unwrap();
        assert_eq!(first[..3], [0, 0, 1]);
        assert_eq!(first[15], 14);
        let last_of_first = s.frames(12).unwrap();
        assert_eq!(last_of_first[0], 11);
        assert_eq!(last_of_first[8..], [19; 8]);
        // Second episode starts at global frame 20 and never reaches into the first.
        let second = s.frames(13).unwrap();
        assert_eq!(second[..2], [20, 20]);
        assert!(s.frames(15).unwrap().iter().all(|&f| (20..30).contains(&f)));
        assert_eq!(s.frames(16), None);
    }

    #[test]
    fn short_episodes_give_no_window_and_bad_input_errors() {
        let s = SequenceSampler::new(&[5], &[0], DP).unwrap();
        assert!(s.is_empty());
        assert!(SequenceSampler::new(&[5], &[1], DP).is_err());
        assert!(SequenceSampler::new(&[5, 5], &[0], DP).is_err());
        assert!(SequenceSampler::new(&[0], &[0], DP).is_err());
        assert!(check_episode_ends(&[3, 7, 9]).is_ok());
    }

    #[test]
    fn split_holds_out_ten_percent_reproducibly() {
        let (train, val) = split_episodes(90, 0.1, 42);
        assert_eq!((train.len(), val.len()), (81, 9));
        let mut all = [train.clone(), val.clone()].concat();
        all.sort_unstable();
        assert_eq!(all, (0..90).collect::<Vec<_>>());
        assert_eq!(split_episodes(90, 0.1, 42), (train, val.clone()));
        assert_ne!(split_episodes(90, 0.1, 7).1, val);
        // Tiny sets keep at least one training and one validation episode.
        assert_eq!(split_episodes(2, 0.1, 42).1.len(), 1);
        assert_eq!(split_episodes(1, 0.1, 42).1.len(), 0);
    }
}
