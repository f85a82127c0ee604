//! Training scenes and the TPG / OLG / TAG trial sets of §4.1, all deterministic.
//!
//! - Training: 3 obstacle configurations × 30 target poses (purple pepper). The three
//!   configurations are the three *cyclic* orderings of the species.
//! - TPG: 10 new target positions × 2 orientations = 20, on the training configurations.
//! - OLG: target fixed at the centre of the region; the three *mirrored* orderings (never
//!   used in training) × 7 row positions = 21.
//! - TAG: 2 green varieties × 10 new target poses = 20, on the training configurations.
//!
//! Target positions come from a Halton sequence over the target region; training uses
//! indices 1..=90, TPG 101..=110, TAG 201..=220, so no evaluation pose is a training pose.
//!
//! The human teacher picks 30 *reachable* target poses per configuration, and whoever sets
//! up an evaluation trial makes it reachable too. Where a scene leaves the expert no
//! bottleneck pose, it is redrawn ([`redrawn_trial`]) from the scene seed with the redraw
//! counter folded in, at most [`MAX_TARGET_REDRAWS`] times — by the collection for the
//! training scenes, by [`crate::benchmark`] for the trials as evaluated: a new fruit
//! position uniform over the target region (and new target-plant leaves and light), the
//! layout, orientation and variety kept; for OLG, which keeps the target fixed, the same
//! plants in the same order at a new row position and turn instead.

use obstadiff_core::env::{Setting, TrialId};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::plants::Species::{self, BroadLeaf as B, BushySmallLeaf as S, TallThin as T};
use crate::scene::{ObstacleLayout, Scene, SceneSpec, TARGET_REGION, TargetPlacement, Variety};

/// Number of obstacle configurations used for demonstrations.
pub const TRAIN_CONFIGS: usize = 3;
/// Target poses per training configuration.
pub const TRAIN_POSES_PER_CONFIG: usize = 30;

/// Most redraws of one scene's target pose (see [`redrawn_trial`]). With greenhouse seed
/// 2025 no scene needs more than a few (see the crate README).
pub const MAX_TARGET_REDRAWS: usize = 12;

const TRAIN_ORDERS: [[Species; 3]; 3] = [[B, T, S], [T, S, B], [S, B, T]];
const TRAIN_SHIFTS: [[f64; 2]; 3] = [[0.0, 0.0], [0.02, -0.03], [-0.02, 0.03]];
const TRAIN_YAWS: [[f64; 3]; 3] = [[0.0, 1.0, 2.0], [2.5, 0.4, 4.0], [1.3, 3.3, 5.2]];

const OLG_ORDERS: [[Species; 3]; 3] = [[B, S, T], [S, T, B], [T, B, S]];
/// Largest row shift of the OLG positions below, metres per axis: the bounds of a redrawn
/// OLG position.
const OLG_SHIFT_MAX: [f64; 2] = [0.03, 0.05];
const OLG_SHIFTS: [[f64; 2]; 7] = [
    [0.0, 0.05],
    [0.0, -0.05],
    [0.03, 0.0],
    [-0.03, 0.0],
    [0.03, 0.045],
    [-0.03, -0.045],
    [0.015, -0.015],
];

/// One scene to run: its name and everything needed to rebuild it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub id: TrialId,
    pub spec: SceneSpec,
}

impl Trial {
    /// Builds the trial's scene.
    pub fn scene(&self) -> Scene {
        Scene::build(&self.spec)
    }

    /// One line: species order, target position and orientation, variety.
    pub fn description(&self) -> String {
        let t = &self.spec.target;
        let l = &self.spec.layout;
        format!(
            "obstacles {}/{}/{} shift ({:+.3}, {:+.3}) | target {} at ({:.3}, {:+.3}, {:.3}) {}",
            l.order[0].name(),
            l.order[1].name(),
            l.order[2].name(),
            l.shift[0],
            l.shift[1],
            t.variety.name(),
            t.position[0],
            t.position[1],
            t.position[2],
            if t.orientation == 0 {
                "upright"
            } else {
                "tilted"
            },
        )
    }
}

/// Number of trials in a setting (training: all 90 demonstration scenes).
pub fn setting_len(setting: Setting) -> usize {
    match setting {
        Setting::Tpg => 20,
        Setting::Olg => 21,
        Setting::Tag => 20,
        Setting::Train => TRAIN_CONFIGS * TRAIN_POSES_PER_CONFIG,
    }
}

/// All trials of a setting, in index order.
pub fn trials(setting: Setting, greenhouse_seed: u64) -> Vec<Trial> {
    (0..setting_len(setting))
        .filter_map(|index| trial(TrialId { setting, index }, greenhouse_seed).ok())
        .collect()
}

/// The training scene of demonstration `index` (0..30) in configuration `config` (0..3);
/// its id is `train:(config · 30 + index)`.
pub fn training_trial(
    config: usize,
    index: usize,
    greenhouse_seed: u64,
) -> Result<Trial, SimError> {
    if config >= TRAIN_CONFIGS || index >= TRAIN_POSES_PER_CONFIG {
        return Err(SimError::NoSuchTrial(format!(
            "training scene (config {config}, index {index}): configs 0..{TRAIN_CONFIGS}, indices 0..{TRAIN_POSES_PER_CONFIG}"
        )));
    }
    trial(
        TrialId {
            setting: Setting::Train,
            index: config * TRAIN_POSES_PER_CONFIG + index,
        },
        greenhouse_seed,
    )
}

/// `t` redrawn `redraw` times, from `seed = splitmix64(scene_seed ^ redraw · φ)`; `redraw
/// = 0` is `t` itself. The same id, fruit orientation and variety; otherwise
/// - OLG (the target stays where it is): the same scene seed and species order, a row
///   shift uniform within the OLG positions' bounds and each plant turned uniformly;
/// - every other setting: the same obstacle layout, the scene seed `seed` (target-plant
///   leaves and light) and a fruit position drawn uniformly over [`TARGET_REGION`].
pub fn redrawn_trial(mut t: Trial, redraw: usize) -> Trial {
    if redraw == 0 {
        return t;
    }
    let seed = crate::noise::splitmix64(
        t.spec.scene_seed ^ (redraw as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    if t.id.setting == Setting::Olg {
        let layout = &mut t.spec.layout;
        layout.shift =
            std::array::from_fn(|k| rng.random_range(-OLG_SHIFT_MAX[k]..=OLG_SHIFT_MAX[k]));
        layout.yaw = std::array::from_fn(|_| rng.random_range(0.0..std::f64::consts::TAU));
    } else {
        let (lo, hi) = TARGET_REGION;
        t.spec.scene_seed = seed;
        t.spec.target.position = std::array::from_fn(|k| rng.random_range(lo[k]..hi[k]));
    }
    t
}

/// The trial named `id`.
pub fn trial(id: TrialId, greenhouse_seed: u64) -> Result<Trial, SimError> {
    let n = setting_len(id.setting);
    if id.index >= n {
        return Err(SimError::NoSuchTrial(format!(
            "{id}: {} has trials 0..{n}",
            id.setting
        )));
    }
    let i = id.index;
    let train_layout = |c: usize| ObstacleLayout {
        order: TRAIN_ORDERS[c],
        shift: TRAIN_SHIFTS[c],
        yaw: TRAIN_YAWS[c],
    };
    let (target, layout) = match id.setting {
        Setting::Train => {
            let config = i / TRAIN_POSES_PER_CONFIG;
            (
                placement(1 + i, i % 2, Variety::Purple),
                train_layout(config),
            )
        }
        Setting::Tpg => (
            placement(101 + i / 2, i % 2, Variety::Purple),
            train_layout(i % TRAIN_CONFIGS),
        ),
        Setting::Olg => {
            let (lo, hi) = TARGET_REGION;
            let centre = std::array::from_fn(|k| 0.5 * (lo[k] + hi[k]));
            let order = i / OLG_SHIFTS.len();
            let pos = i % OLG_SHIFTS.len();
            (
                TargetPlacement {
                    position: centre,
                    orientation: 0,
                    variety: Variety::Purple,
                },
                ObstacleLayout {
                    order: OLG_ORDERS[order],
                    shift: OLG_SHIFTS[pos],
                    yaw: [
                        0.7 * pos as f64,
                        2.0 + 0.5 * pos as f64,
                        4.0 - 0.6 * pos as f64,
                    ],
                },
            )
        }
        Setting::Tag => {
            let variety = if i < 10 {
                Variety::GreenBell
            } else {
                Variety::GreenLong
            };
            (
                placement(201 + i, i % 2, variety),
                train_layout(i % TRAIN_CONFIGS),
            )
        }
    };
    Ok(Trial {
        id,
        spec: SceneSpec {
            greenhouse_seed,
            scene_seed: scene_seed(id, greenhouse_seed),
            target,
            layout,
        },
    })
}

fn placement(halton_index: usize, orientation: usize, variety: Variety) -> TargetPlacement {
    let (lo, hi) = TARGET_REGION;
    let h = [
        halton(halton_index, 2),
        halton(halton_index, 3),
        halton(halton_index, 5),
    ];
    TargetPlacement {
        position: std::array::from_fn(|k| lo[k] + h[k] * (hi[k] - lo[k])),
        orientation: orientation as u8,
        variety,
    }
}

/// Radical inverse of `i` in `base`.
fn halton(mut i: usize, base: usize) -> f64 {
    let mut f = 1.0;
    let mut r = 0.0;
    while i > 0 {
        f /= base as f64;
        r += f * (i % base) as f64;
        i /= base;
    }
    r
}

/// A per-trial seed (SplitMix64 of the setting, index and greenhouse seed).
fn scene_seed(id: TrialId, greenhouse_seed: u64) -> u64 {
    let s = match id.setting {
        Setting::Tpg => 1u64,
        Setting::Olg => 2,
        Setting::Tag => 3,
        Setting::Train => 4,
    };
    crate::noise::splitmix64(greenhouse_seed ^ (s << 56) ^ id.index as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEED: u64 = 7;

    #[test]
    fn trial_sets_have_the_papers_sizes() {
        assert_eq!(trials(Setting::Tpg, SEED).len(), 20);
        assert_eq!(trials(Setting::Olg, SEED).len(), 21);
        assert_eq!(trials(Setting::Tag, SEED).len(), 20);
        assert_eq!(trials(Setting::Train, SEED).len(), 90);
        assert!(trial("tpg:20".parse().unwrap(), SEED).is_err());
        assert!(training_trial(3, 0, SEED).is_err());
        assert_eq!(training_trial(2, 29, SEED).unwrap().id.index, 89);
    }

    #[test]
    fn evaluation_is_disjoint_from_training() {
        let train = trials(Setting::Train, SEED);
        let train_layouts: Vec<_> = train.iter().map(|t| t.spec.layout).collect();
        let train_targets: Vec<_> = train.iter().map(|t| t.spec.target).collect();
        for t in trials(Setting::Olg, SEED) {
            assert!(!train_layouts.contains(&t.spec.layout), "{}", t.id);
            // Same species, new arrangement.
            let mut o = t.spec.layout.order;
            o.sort();
            assert_eq!(o, [B, T, S]);
        }
        for s in [Setting::Tpg, Setting::Tag] {
            for t in trials(s, SEED) {
                assert!(!train_targets.contains(&t.spec.target), "{}", t.id);
                let p = t.spec.target.position;
                assert!(train_targets.iter().all(|q| q.position != p), "{}", t.id);
            }
        }
        let tag = trials(Setting::Tag, SEED);
        assert!(tag.iter().all(|t| t.spec.target.variety != Variety::Purple));
        assert!(
            train
                .iter()
                .all(|t| t.spec.target.variety == Variety::Purple)
        );
        let distinct: std::collections::HashSet<String> = trials(Setting::Olg, SEED)
            .iter()
            .map(|t| format!("{:?}", t.spec.layout))
            .collect();
        assert_eq!(distinct.len(), 21);
    }

    #[test]
    fn a_redrawn_training_scene_keeps_its_obstacles_and_moves_its_target() {
        let own = training_trial(2, 7, SEED).unwrap();
        assert_eq!(redrawn_trial(own, 0), own);
        let (lo, hi) = TARGET_REGION;
        let mut positions = vec![own.spec.target.position];
        for r in 1..=MAX_TARGET_REDRAWS {
            let t = redrawn_trial(own, r);
            assert_eq!(t, redrawn_trial(own, r));
            assert_eq!((t.id, t.spec.layout), (own.id, own.spec.layout));
            assert_eq!(t.spec.target.orientation, own.spec.target.orientation);
            assert_eq!(t.spec.target.variety, Variety::Purple);
            assert_ne!(t.spec.scene_seed, own.spec.scene_seed);
            let p = t.spec.target.position;
            assert!((0..3).all(|k| lo[k] <= p[k] && p[k] < hi[k]), "{p:?}");
            assert!(!positions.contains(&p), "redraw {r} repeats a position");
            positions.push(p);
        }
    }

    #[test]
    fn a_redrawn_olg_trial_keeps_its_target_and_species_order() {
        let own = trial("olg:9".parse().unwrap(), SEED).unwrap();
        let mut layouts = vec![own.spec.layout];
        for r in 1..=MAX_TARGET_REDRAWS {
            let t = redrawn_trial(own, r);
            assert_eq!(t, redrawn_trial(own, r));
            assert_eq!((t.id, t.spec.target), (own.id, own.spec.target));
            assert_eq!(t.spec.scene_seed, own.spec.scene_seed);
            let l = t.spec.layout;
            assert_eq!(l.order, own.spec.layout.order);
            assert!(
                (0..2).all(|k| l.shift[k].abs() <= OLG_SHIFT_MAX[k]),
                "{l:?}"
            );
            assert!(
                l.yaw
                    .iter()
                    .all(|y| (0.0..std::f64::consts::TAU).contains(y))
            );
            assert!(!layouts.contains(&l), "redraw {r} repeats a layout");
            layouts.push(l);
        }
        assert!(
            OLG_SHIFTS
                .iter()
                .all(|s| (0..2).all(|k| s[k].abs() <= OLG_SHIFT_MAX[k]))
        );
    }

    #[test]
    fn same_seed_same_scene_and_json_round_trip() {
        let t = trial("olg:4".parse().unwrap(), SEED).unwrap();
        let a = t.scene();
        let b = trial("olg:4".parse().unwrap(), SEED).unwrap().scene();
        assert_eq!(a, b);
        let json = a.to_json().unwrap();
        assert_eq!(Scene::from_json(&json).unwrap(), a);
        let c = trial("olg:4".parse().unwrap(), SEED + 1).unwrap().scene();
        assert_ne!(a.primitives, c.primitives);
    }
}
