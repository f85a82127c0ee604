//! The trials as they are evaluated: each scene of [`crate::trials`] with a reachable
//! target pose.
//!
//! Whoever sets up a trial of the paper's benchmark makes the target reachable, as the
//! teacher does for the demonstrations. A trial whose drawn scene leaves the expert no
//! bottleneck pose (no free approach: every line of sight that clears the foliage leads
//! through stems or leaves) is therefore redrawn ([`redrawn_trial`]: a new fruit position
//! in the same layout; for OLG, whose target stays fixed, the same plants at a new row
//! position) until it has one, at most [`MAX_TARGET_REDRAWS`] times, the rule the
//! collection applies to the training scenes. Without it 7 of the 61 trials of greenhouse
//! seed 2025 have no bottleneck (16 with the axis grid of before 22 Dec): the expert could
//! not start there and any policy had to touch a plant, so they would cap the expert's
//! success rate and put a floor under every method's collision rate. The training scenes
//! (`eval --settings train`) follow the same rule, so they are the scenes of the
//! collection's first draw wherever its demonstrator did not give up.

use obstadiff_core::env::TrialId;

use crate::expert::{Bottleneck, bottleneck};
use crate::trials::{MAX_TARGET_REDRAWS, Trial, redrawn_trial, trial};
use crate::{Sawyer, SimError, World};

/// One trial as evaluated.
#[derive(Clone, Debug)]
pub struct BenchmarkTrial {
    pub trial: Trial,
    /// How often it was redrawn (0: as drawn).
    pub redraws: usize,
    /// The scene's bottleneck pose; `None` only when no redraw found one (the trial is
    /// then kept as drawn).
    pub bottleneck: Option<Bottleneck>,
}

/// The trial `id` as evaluated (see the module docs).
pub fn benchmark_trial(id: TrialId, greenhouse_seed: u64) -> Result<BenchmarkTrial, SimError> {
    let drawn = trial(id, greenhouse_seed)?;
    let candidates = (0..=MAX_TARGET_REDRAWS).map(|r| redrawn_trial(drawn, r));
    Ok(match first_reachable(candidates) {
        Some((redraws, trial, b)) => BenchmarkTrial {
            trial,
            redraws,
            bottleneck: Some(b),
        },
        None => BenchmarkTrial {
            trial: drawn,
            redraws: 0,
            bottleneck: None,
        },
    })
}

/// The first of `candidates` whose scene has a bottleneck pose: its position in
/// `candidates`, the trial and the bottleneck. The search of the collection's redraws and
/// of the benchmark's.
pub fn first_reachable(
    candidates: impl IntoIterator<Item = Trial>,
) -> Option<(usize, Trial, Bottleneck)> {
    let arm = Sawyer::new();
    candidates
        .into_iter()
        .enumerate()
        .find_map(|(k, t)| bottleneck(&World::new(t.scene()), &arm).map(|b| (k, t, b)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SimConfig;

    #[test]
    fn a_trial_without_a_bottleneck_gets_a_reachable_target_pose_in_its_layout() {
        let seed = SimConfig::default().greenhouse_seed;
        // tpg:0 has a bottleneck as drawn, tpg:2 none (crate README).
        let kept = benchmark_trial("tpg:0".parse().unwrap(), seed).unwrap();
        assert_eq!(kept.redraws, 0);
        assert_eq!(kept.trial, trial("tpg:0".parse().unwrap(), seed).unwrap());
        assert!(kept.bottleneck.is_some());

        let id = "tpg:2".parse().unwrap();
        let drawn = trial(id, seed).unwrap();
        assert!(bottleneck(&World::new(drawn.scene()), &Sawyer::new()).is_none());
        let b = benchmark_trial(id, seed).unwrap();
        assert!(b.redraws >= 1, "{}", b.redraws);
        assert_eq!(b.trial, redrawn_trial(drawn, b.redraws));
        assert_eq!(b.trial.id, id);
        assert_eq!(b.trial.spec.layout, drawn.spec.layout);
        assert_eq!(b.trial.spec.target.variety, drawn.spec.target.variety);
        assert_eq!(
            b.trial.spec.target.orientation,
            drawn.spec.target.orientation
        );
        assert_ne!(b.trial.spec.target.position, drawn.spec.target.position);
        let found = b.bottleneck.expect("a redraw with a bottleneck");
        let again = bottleneck(&World::new(b.trial.scene()), &Sawyer::new()).unwrap();
        assert_eq!(found.pose, again.pose);
    }
}
