//! What a demonstration collection records (§4.1): its jobs in dataset order ([`plan`])
//! and the recording of one job ([`Job::record`]). Writing the dataset, resuming it and
//! running the jobs in parallel are the caller's.
//!
//! Training scenes: a target pose without a bottleneck pose, or one the demonstrator gives
//! up on, is redrawn ([`redrawn_trial`]), so the collection holds
//! `n_configs × poses_per_config × draws_per_scene` demonstrations (90 on both presets);
//! each job knows its draw and its redraw count. Draw `k` of a scene takes its target
//! poses from redraw `k · (MAX_TARGET_REDRAWS + 1)` on: draw 0 is the scene's own pose,
//! the others new fruit positions, target-plant leaves and light in the same obstacle
//! layout.
//!
//! Seeds: alignment episode `j` uses `splitmix64(seed ^ splitmix64(j))`, replay entry `k`
//! `splitmix64(seed ^ REPLAY_SEED ^ splitmix64(k))`, `seed` the demonstrator's; the
//! demonstrator derives each retry's seed from it.

use rayon::prelude::*;

use crate::SimError;
use crate::benchmark::first_reachable;
use crate::config::SimConfig;
use crate::expert::{
    Bottleneck, CAMERA_STANDOFF_M, Demo, DemoParams, ExpertError, alignment_demo, interaction_demo,
};
use crate::noise::splitmix64;
use crate::trials::{MAX_TARGET_REDRAWS, Trial, redrawn_trial, training_trial};

/// Which scenes a collection covers: `[collect]`'s counts and the greenhouse.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlanParams {
    /// Obstacle configurations (at most [`crate::trials::TRAIN_CONFIGS`]).
    pub n_configs: usize,
    /// Target poses per configuration (at most [`crate::trials::TRAIN_POSES_PER_CONFIG`]).
    pub poses_per_config: usize,
    /// Demonstrations per training scene, each on its own target pose.
    pub draws_per_scene: usize,
    /// Interaction trajectories of the replay library.
    pub n_replay: usize,
    pub greenhouse_seed: u64,
}

/// One episode to record, with its scene's bottleneck.
// A collection has about a hundred jobs: the variants' size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum Job {
    Alignment {
        episode: usize,
        /// Configuration and pose index of the training scene.
        scene: (usize, usize),
        /// Which of the scene's `draws_per_scene` target poses.
        draw: usize,
        /// The scene with its target pose redrawn `redraws` times past the draw's first:
        /// the first that has a bottleneck.
        trial: Trial,
        redraws: usize,
        bottleneck: Bottleneck,
    },
    Interaction {
        entry: usize,
        /// The entry's scene, then the scenes tried in turn if no demonstration from it
        /// succeeds (a perturbed start can leave every attempt in foliage).
        candidates: Vec<(Trial, Bottleneck)>,
    },
}

/// Scenes an interaction job may try, its own first.
pub const REPLAY_CANDIDATES: usize = 6;

/// Folded into the demonstrator's seed for the replay entries.
const REPLAY_SEED: u64 = 0x4e70_1a7e;

/// A recorded demonstration and, for alignment, how many times its training scene's
/// target pose was redrawn (0 for interaction).
pub struct Recorded {
    pub demo: Demo,
    pub redraws: usize,
}

/// The first of training scene `(config, index)`'s target poses of draw `draw` from redraw
/// `from` on that has a bottleneck pose, with its redraw count within the draw; `None` if
/// none up to `MAX_TARGET_REDRAWS` has.
pub fn free_scene(
    (config, index): (usize, usize),
    draw: usize,
    from: usize,
    greenhouse_seed: u64,
) -> Result<Option<(Trial, usize, Bottleneck)>, SimError> {
    let first = draw * (MAX_TARGET_REDRAWS + 1);
    let own = training_trial(config, index, greenhouse_seed)?;
    let candidates = (from..=MAX_TARGET_REDRAWS).map(|redraw| redrawn_trial(own, first + redraw));
    Ok(first_reachable(candidates).map(|(k, t, b)| (t, from + k, b)))
}

impl Job {
    /// Records the job's demonstration with the demonstrator seeded `seed`. A job the
    /// demonstrator gives up on ends in [`ExpertError::GaveUp`].
    pub fn record(
        &self,
        sim: &SimConfig,
        seed: u64,
        p: &DemoParams,
    ) -> Result<Recorded, ExpertError> {
        match self {
            Job::Alignment {
                episode,
                scene,
                draw,
                trial,
                redraws,
                bottleneck,
            } => {
                // A scene whose bottleneck the demonstrator cannot reach (no plan or no
                // clean execution in `max_attempts`) is not a reachable pose either: its
                // target pose is redrawn as one without a bottleneck is.
                let seed = splitmix64(seed ^ splitmix64(*episode as u64));
                let (mut trial, mut redraws, mut b) = (*trial, *redraws, *bottleneck);
                loop {
                    match alignment_demo(sim, &trial, &b, seed, p) {
                        Err(e @ ExpertError::GaveUp { .. }) => {
                            match free_scene(*scene, *draw, redraws + 1, sim.greenhouse_seed)? {
                                Some(next) => (trial, redraws, b) = next,
                                None => return Err(e),
                            }
                        }
                        other => return other.map(|demo| Recorded { demo, redraws }),
                    }
                }
            }
            Job::Interaction { entry, candidates } => {
                let seed = splitmix64(seed ^ REPLAY_SEED ^ splitmix64(*entry as u64));
                let mut result = Err(ExpertError::GaveUp {
                    trial: String::new(),
                    attempts: 0,
                });
                for (trial, bottleneck) in candidates {
                    result = interaction_demo(sim, trial, bottleneck, seed, p);
                    if !matches!(result, Err(ExpertError::GaveUp { .. })) {
                        break;
                    }
                }
                result.map(|demo| Recorded { demo, redraws: 0 })
            }
        }
    }

    /// The job's scene (an interaction job's own, before its fallbacks).
    pub fn trial(&self) -> &Trial {
        match self {
            Job::Alignment { trial, .. } => trial,
            Job::Interaction { candidates, .. } => &candidates[0].0,
        }
    }
}

/// The collection's plan: alignment and interaction jobs in dataset order, and the
/// training scenes left out because they have no bottleneck pose.
pub struct Plan {
    pub align: Vec<Job>,
    pub inter: Vec<Job>,
    pub skipped: Vec<Trial>,
}

/// Every alignment and interaction job of the collection, in dataset order. A training
/// scene without a bottleneck pose (see [`crate::expert::bottleneck`]) has its target
/// pose redrawn ([`redrawn_trial`], as the teacher picks reachable poses) until one has a
/// bottleneck, at most `MAX_TARGET_REDRAWS` times; a scene still without one is left out.
/// The replay entries are spread over the scenes that have one. The bottleneck is a
/// function of the scene, so the plan (and a resumed collection's check against it) is
/// the same on every run.
pub fn plan(c: &PlanParams) -> Result<Plan, SimError> {
    let seed = c.greenhouse_seed;
    let scenes: Vec<((usize, usize), usize)> = (0..c.n_configs)
        .flat_map(|config| (0..c.poses_per_config).map(move |index| (config, index)))
        .flat_map(|scene| (0..c.draws_per_scene).map(move |draw| (scene, draw)))
        .collect();
    let found = scenes
        .into_par_iter()
        .map(|(scene, draw)| Ok((scene, draw, free_scene(scene, draw, 0, seed)?)))
        .collect::<Result<Vec<_>, SimError>>()?;
    let mut align = Vec::new();
    let mut skipped = Vec::new();
    for (scene, draw, free) in found {
        match free {
            Some((trial, redraws, bottleneck)) => align.push(Job::Alignment {
                episode: align.len(),
                scene,
                draw,
                trial,
                redraws,
                bottleneck,
            }),
            None => skipped.push(training_trial(scene.0, scene.1, seed)?),
        }
    }
    // The replay entries start from bottlenecks at the nominal stand-off only. The switch
    // fires as soon as the target is within ε_d of the deepest entry's g0 depth, so a single
    // entry recorded from farther away made every trial switch early, before the tool was
    // on its approach axis (measured on the quick preset: the one entry at 0.36 m was
    // chosen in all 55 trials that switched, and 42 of them then collided).
    let nominal: Vec<(Trial, Bottleneck)> = align
        .iter()
        .filter_map(|job| match job {
            Job::Alignment {
                trial, bottleneck, ..
            } if bottleneck.standoff_m == CAMERA_STANDOFF_M => Some((*trial, *bottleneck)),
            _ => None,
        })
        .collect();
    let inter = (0..c.n_replay)
        .filter(|_| !nominal.is_empty())
        .map(|entry| {
            let first = replay_scene_index(entry, c.n_replay, nominal.len());
            Job::Interaction {
                entry,
                candidates: (0..REPLAY_CANDIDATES.min(nominal.len()))
                    .map(|k| nominal[(first + k) % nominal.len()])
                    .collect(),
            }
        })
        .collect();
    Ok(Plan {
        align,
        inter,
        skipped,
    })
}

/// The training scene of replay entry `k` of `n` among `total` training scenes: spread
/// evenly, wrapping round when the library is larger than the scene set.
pub fn replay_scene_index(k: usize, n: usize, total: usize) -> usize {
    if total == 0 {
        return 0;
    }
    if n <= total {
        k * total / n.max(1)
    } else {
        k % total
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    #[test]
    fn further_draws_of_a_scene_take_new_target_poses_in_its_configuration() {
        let params = PlanParams {
            n_configs: 1,
            poses_per_config: 2,
            draws_per_scene: 3,
            n_replay: 2,
            greenhouse_seed: SimConfig::default().greenhouse_seed,
        };
        let plan = plan(&params).unwrap();
        assert_eq!(plan.align.len() + plan.skipped.len(), 6);
        let mut by_scene: BTreeMap<(usize, usize), Vec<(usize, Trial)>> = BTreeMap::new();
        for job in &plan.align {
            let Job::Alignment {
                scene, draw, trial, ..
            } = job
            else {
                unreachable!("alignment jobs only")
            };
            by_scene.entry(*scene).or_default().push((*draw, *trial));
        }
        for (scene, draws) in by_scene {
            let own = training_trial(scene.0, scene.1, params.greenhouse_seed).unwrap();
            for (draw, t) in &draws {
                assert_eq!(t.id, own.id);
                assert_eq!(t.spec.layout, own.spec.layout, "{scene:?} draw {draw}");
            }
            for (i, (_, a)) in draws.iter().enumerate() {
                for (_, b) in &draws[i + 1..] {
                    assert_ne!(
                        a.spec.target.position, b.spec.target.position,
                        "{scene:?}: a target pose repeats"
                    );
                }
            }
        }
    }

    #[test]
    fn replay_entries_spread_over_the_scenes_and_wrap_round() {
        assert_eq!(
            (0..3)
                .map(|k| replay_scene_index(k, 3, 9))
                .collect::<Vec<_>>(),
            [0, 3, 6]
        );
        assert_eq!(
            (0..4)
                .map(|k| replay_scene_index(k, 4, 3))
                .collect::<Vec<_>>(),
            [0, 1, 2, 0]
        );
        assert_eq!(replay_scene_index(5, 8, 0), 0);
    }
}
