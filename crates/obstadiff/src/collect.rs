//! The `collect` pipeline: expert alignment demonstrations (home → bottleneck) on the
//! training scenes and the interaction trajectories of the replay library, recorded
//! through the simulated greenhouse and appended to a Zarr dataset.
//!
//! Episodes run in parallel (one worker per rayon thread, each taking the next episode
//! in order) and are appended strictly in episode order, so the dataset is the same
//! whatever the thread count, and an interrupted collection resumes from the manifest's
//! committed counts: finished episodes are kept, the rest is recorded again.
//!
//! Training scenes: a target pose without a bottleneck pose, or one the demonstrator gives
//! up on, is redrawn (`obstadiff_sim::redrawn_trial`), so the collection holds
//! `n_configs × poses_per_config × draws_per_scene` demonstrations (90 on both presets);
//! each manifest scene records its `target_draw` and `target_redraws`. Draw `k` of a scene
//! takes its target poses from redraw `k · (MAX_TARGET_REDRAWS + 1)` on: draw 0 is the
//! scene's own pose, the others new fruit positions, target-plant leaves and light in the
//! same obstacle configuration, its plants nudged by `collect.layout_jitter_*` (0 = the
//! same layout).
//!
//! Seeds: alignment episode `j` uses `splitmix(seed, j)`, replay entry `k`
//! `splitmix(seed ^ REPLAY, k)`; the demonstrator derives each retry's seed from it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use obstadiff_core::dataset::{DatasetHeader, DatasetWriter, Resolution};
use obstadiff_sim::expert::{
    Bottleneck, CAMERA_STANDOFF_M, Demo, DemoParams, ExpertError, PlannerParams, alignment_demo,
    interaction_demo, replay_scene_index,
};
use obstadiff_sim::trials::{MAX_TARGET_REDRAWS, Trial, nudged_layout};
use obstadiff_sim::{SimConfig, first_reachable, redrawn_trial, training_trial};
use rayon::prelude::*;
use serde_json::json;

use crate::config::{CollectConfig, Config};

/// One episode to record, with its scene's bottleneck.
// A collection has about a hundred jobs: the variants' size difference costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
enum Job {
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
const REPLAY_CANDIDATES: usize = 6;

const REPLAY_SEED: u64 = 0x4e70_1a7e;

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A recorded demonstration and, for alignment, how many times its training scene's
/// target pose was redrawn (0 for interaction).
struct Recorded {
    demo: Demo,
    redraws: usize,
}

/// The first of training scene `(config, index)`'s target poses of draw `draw` from redraw
/// `from` on that has a bottleneck pose, with its redraw count within the draw; `None` if
/// none up to `MAX_TARGET_REDRAWS` has. Draws after the first stand in the scene's layout
/// nudged by `collect.layout_jitter_*`, the same for every redraw of the draw.
fn free_scene(
    (config, index): (usize, usize),
    draw: usize,
    from: usize,
    greenhouse_seed: u64,
    c: &CollectConfig,
) -> Result<Option<(Trial, usize, Bottleneck)>, obstadiff_sim::SimError> {
    let first = draw * (MAX_TARGET_REDRAWS + 1);
    let own = training_trial(config, index, greenhouse_seed)?;
    let layout = if draw == 0 {
        own.spec.layout
    } else {
        let seed = splitmix(own.spec.scene_seed ^ splitmix(draw as u64));
        nudged_layout(
            own.spec.layout,
            seed,
            c.layout_jitter_m,
            c.layout_jitter_rad,
        )
    };
    let candidates = (from..=MAX_TARGET_REDRAWS).map(|redraw| {
        let mut t = redrawn_trial(own, first + redraw);
        t.spec.layout = layout;
        t
    });
    Ok(first_reachable(candidates).map(|(k, t, b)| (t, from + k, b)))
}

impl Job {
    fn run(
        &self,
        sim: &SimConfig,
        c: &CollectConfig,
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
                let seed = splitmix(c.seed ^ splitmix(*episode as u64));
                let (mut trial, mut redraws, mut b) = (*trial, *redraws, *bottleneck);
                loop {
                    match alignment_demo(sim, &trial, &b, seed, p) {
                        Err(e @ ExpertError::GaveUp { .. }) => {
                            match free_scene(*scene, *draw, redraws + 1, sim.greenhouse_seed, c)? {
                                Some(next) => (trial, redraws, b) = next,
                                None => return Err(e),
                            }
                        }
                        other => return other.map(|demo| Recorded { demo, redraws }),
                    }
                }
            }
            Job::Interaction { entry, candidates } => {
                let seed = splitmix(c.seed ^ REPLAY_SEED ^ splitmix(*entry as u64));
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

    fn trial(&self) -> &Trial {
        match self {
            Job::Alignment { trial, .. } => trial,
            Job::Interaction { candidates, .. } => &candidates[0].0,
        }
    }

    /// Whether a recorded manifest scene is one this job may have recorded (episodes from
    /// before `target_draw` existed are draw 0).
    fn may_record(&self, scene: &serde_json::Value) -> bool {
        let id = &scene["trial"];
        match self {
            Job::Alignment { trial, draw, .. } => {
                *id == json!(trial.id.to_string())
                    && scene["target_draw"].as_u64().unwrap_or(0) == *draw as u64
            }
            Job::Interaction { candidates, .. } => candidates
                .iter()
                .any(|(t, _)| *id == json!(t.id.to_string())),
        }
    }
}

/// The simulator settings collection renders with: the preset's image size, or 640×480.
pub fn sim_config(cfg: &Config) -> SimConfig {
    let mut sim = cfg.sim.clone();
    if cfg.collect.full_resolution {
        sim.image_width = 640;
        sim.image_height = 480;
    }
    sim
}

/// The collection's plan: alignment and interaction jobs in dataset order, and the
/// training scenes left out because they have no bottleneck pose.
struct Plan {
    align: Vec<Job>,
    inter: Vec<Job>,
    skipped: Vec<Trial>,
}

/// Every alignment and interaction job of the collection, in dataset order. A training
/// scene without a bottleneck pose (see `obstadiff_sim::expert::bottleneck`) has its target
/// pose redrawn (`obstadiff_sim::redrawn_trial`, as the teacher picks reachable
/// poses) until one has a bottleneck, at most `MAX_TARGET_REDRAWS` times; a scene still
/// without one is left out. The replay entries are spread over the scenes that have one.
/// The bottleneck is a function of the scene, so the plan (and a resumed collection's
/// check against it) is the same on every run.
fn plan(cfg: &Config) -> Result<Plan> {
    let c = &cfg.collect;
    let seed = cfg.sim.greenhouse_seed;
    let scenes: Vec<((usize, usize), usize)> = (0..c.n_configs)
        .flat_map(|config| (0..c.poses_per_config).map(move |index| (config, index)))
        .flat_map(|scene| (0..c.draws_per_scene).map(move |draw| (scene, draw)))
        .collect();
    let found = scenes
        .into_par_iter()
        .map(|(scene, draw)| Ok((scene, draw, free_scene(scene, draw, 0, seed, c)?)))
        .collect::<Result<Vec<_>>>()?;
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

/// Where a resumed collection continues in `jobs`: after the last job whose scene is
/// committed. The committed scenes must be, in order, scenes of these jobs (jobs that gave
/// up are missing from them); anything else means the configuration changed.
fn resume_point(committed: &[serde_json::Value], jobs: &[Job], dir: &Path) -> Result<usize> {
    let mut next = 0;
    for scene in committed {
        let Some(k) = jobs[next..].iter().position(|j| j.may_record(scene)) else {
            bail!(
                "{}: the episodes already collected there do not match this [collect] \
                 configuration (configs, poses or replay count changed); use another --out",
                dir.display()
            );
        };
        next += k + 1;
    }
    Ok(next)
}

/// The demonstrator settings every alignment scene of the manifest records: key, value
/// in `c`, and the value of episodes recorded before the setting existed.
fn demonstrator_settings(c: &CollectConfig) -> [(&'static str, serde_json::Value, f64); 7] {
    [
        ("disturbance_m", json!(c.disturbance_m), 0.0),
        ("disturbance_rad", json!(c.disturbance_rad), 0.0),
        ("draws_per_scene", json!(c.draws_per_scene), 1.0),
        ("plans_per_demo", json!(c.plans_per_demo), 1.0),
        ("layout_jitter_m", json!(c.layout_jitter_m), 0.0),
        ("layout_jitter_rad", json!(c.layout_jitter_rad), 0.0),
        ("clearance_m", json!(c.clearance_m), 0.012),
    ]
}

/// Refuses to continue a dataset whose alignment episodes were recorded with other
/// [`demonstrator_settings`].
fn check_settings(committed: &[serde_json::Value], cfg: &Config, dir: &Path) -> Result<()> {
    let settings = demonstrator_settings(&cfg.collect);
    for scene in committed {
        for (key, want, default) in &settings {
            let found = scene.get(*key).and_then(|v| v.as_f64()).unwrap_or(*default);
            if Some(found) != want.as_f64() {
                bail!(
                    "{}: its episodes were recorded with collect.{key} = {found}; cannot \
                     continue it with {want}; use another --out",
                    dir.display()
                );
            }
        }
    }
    Ok(())
}

/// The expert planner's settings under `[collect]`, for the demonstrator and for the
/// expert controller at test time.
pub fn planner_params(c: &CollectConfig) -> PlannerParams {
    PlannerParams {
        wide_margin: c.clearance_m,
        ..PlannerParams::default()
    }
}

/// What a collection did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CollectSummary {
    /// Episodes and replay entries found already committed.
    pub resumed_episodes: u64,
    pub resumed_replay: u64,
    /// Recorded by this run.
    pub new_episodes: u64,
    pub new_replay: u64,
    /// Training scenes left out for want of a bottleneck pose after
    /// `MAX_TARGET_REDRAWS` redraws of their target pose.
    pub skipped_scenes: u64,
    /// Episodes of the dataset (resumed ones too, from the manifest's `target_redraws`)
    /// whose training scene had its target pose redrawn, and the redraws in all.
    pub redrawn_scenes: u64,
    pub redraws: u64,
    /// Jobs of this run left out because the demonstrator gave up on them (no plan or no
    /// clean demonstration in `collect.max_attempts` attempts; for alignment, on every
    /// target pose up to the last redraw).
    pub given_up: u64,
}

/// Runs (or resumes) the collection into `out`. `stop_after` limits how many new
/// episodes this call appends (for tests of resumption); `None` = all.
pub fn collect(
    cfg: &Config,
    out: &Path,
    progress: bool,
    stop_after: Option<usize>,
) -> Result<CollectSummary> {
    let sim = sim_config(cfg);
    let header = DatasetHeader {
        seed: cfg.collect.seed,
        preset: cfg.preset.clone(),
        resolution: Resolution {
            width: sim.image_width,
            height: sim.image_height,
        },
        joint_dim: obstadiff_sim::arm::DOF as u32,
    };
    let mut writer = DatasetWriter::create_or_resume(out, header)?;
    let Plan {
        align,
        inter,
        skipped,
    } = plan(cfg)?;
    let m = writer.manifest();
    check_settings(&m.scenes, cfg, out)?;
    let align_from = resume_point(&m.scenes, &align, out)?;
    let inter_from = resume_point(&m.replay_scenes, &inter, out)?;
    let counts = m.counts;
    let todo: Vec<Job> = align[align_from..]
        .iter()
        .chain(&inter[inter_from..])
        .take(stop_after.unwrap_or(usize::MAX))
        .cloned()
        .collect();
    let bar = if progress {
        ProgressBar::new(todo.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} collect [{elapsed_precise}] {bar:30} {pos}/{len} episodes (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if !skipped.is_empty() {
        let ids: Vec<String> = skipped.iter().map(|t| t.id.to_string()).collect();
        bar.println(format!(
            "{} training scenes have no bottleneck pose after {MAX_TARGET_REDRAWS} redraws of \
             their target pose and are left out: {}",
            skipped.len(),
            ids.join(", ")
        ));
    }
    if counts.episodes + counts.replay_entries > 0 {
        bar.println(format!(
            "resuming {}: {} episodes and {} replay entries already collected",
            out.display(),
            counts.episodes,
            counts.replay_entries
        ));
    }
    let params = DemoParams {
        max_attempts: cfg.collect.max_attempts,
        plans_per_attempt: cfg.collect.plans_per_demo,
        disturbance_m: cfg.collect.disturbance_m,
        disturbance_rad: cfg.collect.disturbance_rad,
        planner: planner_params(&cfg.collect),
        ..DemoParams::default()
    };
    let mut summary = CollectSummary {
        resumed_episodes: counts.episodes,
        resumed_replay: counts.replay_entries,
        new_episodes: 0,
        new_replay: 0,
        skipped_scenes: skipped.len() as u64,
        redrawn_scenes: 0,
        redraws: 0,
        given_up: 0,
    };
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, Result<Recorded, ExpertError>)>();
    // The demonstrators run in a pool of their own: the writer's codecs run on rayon's
    // global pool from this thread, and while the demonstrators' loops held the global
    // pool's threads every append waited for the whole collection (nothing reached the disk
    // before the end, and every recorded demonstration waited in memory: 2 GB for the
    // quick preset).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .build()
        .context("starting the demonstrators' threads")?;
    std::thread::scope(|scope| -> Result<()> {
        let (todo, sim, params, next, stop) = (&todo, &sim, &params, &next, &stop);
        let (collect_cfg, pool) = (&cfg.collect, &pool);
        scope.spawn(move || {
            pool.scope(|s| {
                for _ in 0..pool.current_num_threads() {
                    let tx = tx.clone();
                    s.spawn(move |_| {
                        loop {
                            if stop.load(Ordering::Relaxed) {
                                break;
                            }
                            let j = next.fetch_add(1, Ordering::Relaxed);
                            let Some(job) = todo.get(j) else { break };
                            if tx.send((j, job.run(sim, collect_cfg, params))).is_err() {
                                break;
                            }
                        }
                    });
                }
            });
        });
        // Append in order as results arrive; a job the demonstrator gave up on is left out
        // (and listed), any other error stops the collection.
        let mut pending: BTreeMap<usize, Option<Recorded>> = BTreeMap::new();
        let mut written = 0usize;
        let result = (|| -> Result<()> {
            for (j, demo) in rx.iter() {
                let demo = match demo {
                    Err(e @ ExpertError::GaveUp { .. }) => {
                        bar.println(format!("left out: {e}"));
                        None
                    }
                    other => Some(other.with_context(|| {
                        format!(
                            "recording {} ({})",
                            todo[j].trial().id,
                            todo[j].trial().description()
                        )
                    })?),
                };
                pending.insert(j, demo);
                while let Some(demo) = pending.remove(&written) {
                    match (demo, &todo[written]) {
                        (None, _) => summary.given_up += 1,
                        (Some(demo), job @ Job::Alignment { .. }) => {
                            append(&mut writer, job, demo, collect_cfg)?;
                            summary.new_episodes += 1;
                        }
                        (Some(demo), job @ Job::Interaction { .. }) => {
                            append(&mut writer, job, demo, collect_cfg)?;
                            summary.new_replay += 1;
                        }
                    }
                    written += 1;
                    bar.inc(1);
                    let c = writer.manifest().counts;
                    bar.set_message(format!(
                        "{} demos, {} replay, {} retries",
                        c.episodes, c.replay_entries, c.planner_retries
                    ));
                }
                if written == todo.len() {
                    break;
                }
            }
            Ok(())
        })();
        stop.store(true, Ordering::Relaxed);
        result
    })?;
    bar.finish();
    if (summary.new_episodes + summary.new_replay + summary.given_up) as usize != todo.len() {
        bail!("collection stopped before all episodes were recorded");
    }
    for scene in &writer.manifest().scenes {
        let r = scene["target_redraws"].as_u64().unwrap_or(0);
        summary.redrawn_scenes += u64::from(r > 0);
        summary.redraws += r;
    }
    Ok(summary)
}

fn append(
    writer: &mut DatasetWriter,
    job: &Job,
    recorded: Recorded,
    c: &CollectConfig,
) -> Result<()> {
    let Recorded { demo, redraws } = recorded;
    let mut scene = json!(demo.info);
    match (job, demo.g0) {
        (Job::Alignment { draw, .. }, _) => {
            scene["target_draw"] = json!(draw);
            for (key, value, _) in demonstrator_settings(c) {
                scene[key] = value;
            }
            scene["target_redraws"] = json!(redraws);
            writer.append_episode(&demo.frames, scene, demo.planner)?
        }
        (Job::Interaction { .. }, Some(g0)) => {
            writer.append_replay(&demo.frames, g0, scene, demo.planner)?
        }
        (Job::Interaction { .. }, None) => {
            bail!("{}: interaction demonstration without g0", job.trial().id)
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::Pose;
    use obstadiff_core::dataset::Dataset;
    use obstadiff_core::env::Environment;
    use obstadiff_sim::GreenhouseEnv;
    use obstadiff_sim::scene::SceneSpec;

    /// 1 configuration × 4 poses and 2 replay entries, at a tiny image size.
    fn small() -> Config {
        let sets = [
            "sim.image_width=32",
            "sim.image_height=24",
            "switch.image_width=32.0",
            "switch.image_height=24.0",
            "collect.n_configs=1",
            "collect.poses_per_config=4",
            "collect.n_replay=2",
            // The clean demonstrator (the quick preset draws 3 × 6 noisy plans): these
            // tests count demonstrations per scene and turn each option on themselves.
            "collect.draws_per_scene=1",
            "collect.plans_per_demo=1",
            "collect.disturbance_m=0.0",
            "collect.disturbance_rad=0.0",
            "collect.layout_jitter_m=0.0",
            "collect.layout_jitter_rad=0.0",
        ];
        Config::load("quick", &sets.map(String::from)).unwrap()
    }

    #[test]
    fn further_draws_of_a_scene_take_new_target_poses_in_its_configuration() {
        let mut cfg = small();
        cfg.collect.poses_per_config = 2;
        cfg.collect.draws_per_scene = 3;
        let plan = plan(&cfg).unwrap();
        let jittered = CollectConfig {
            layout_jitter_m: 0.02,
            layout_jitter_rad: 0.5,
            ..cfg.collect.clone()
        };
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
            let own = training_trial(scene.0, scene.1, cfg.sim.greenhouse_seed).unwrap();
            for (draw, t) in &draws {
                assert_eq!(t.id, own.id);
                assert_eq!(t.spec.layout, own.spec.layout, "{scene:?} draw {draw}");
            }
            let nudged = free_scene(scene, 1, 0, cfg.sim.greenhouse_seed, &jittered)
                .unwrap()
                .map(|(t, _, _)| t.spec.layout);
            if let Some(l) = nudged {
                assert_eq!(l.order, own.spec.layout.order, "{scene:?}");
                assert_ne!(l, own.spec.layout, "{scene:?}: draw 1 not nudged");
            }
            let first = free_scene(scene, 0, 0, cfg.sim.greenhouse_seed, &jittered).unwrap();
            if let Some((t, _, _)) = first {
                assert_eq!(t.spec.layout, own.spec.layout, "{scene:?}: draw 0 nudged");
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
    fn interrupted_collection_resumes_and_every_demo_is_clean() {
        let cfg = small();
        let out = std::env::temp_dir().join(format!("obstadiff-collect-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        // "Interrupted" after three episodes: only those are committed.
        let first = collect(&cfg, &out, false, Some(3)).unwrap();
        assert_eq!((first.new_episodes, first.new_replay), (3, 0));
        assert_eq!(Dataset::open(&out).unwrap().n_episodes(), 3);
        // A rerun continues where it stopped.
        let second = collect(&cfg, &out, false, None).unwrap();
        assert_eq!((second.resumed_episodes, second.resumed_replay), (3, 0));
        // Every scene has a demonstration (a target pose without a bottleneck is redrawn).
        assert_eq!(second.skipped_scenes, 0);
        let n = 4;
        assert_eq!((second.new_episodes, second.new_replay), (n - 3, 2));
        let ds = Dataset::open(&out).unwrap();
        assert_eq!((ds.n_episodes() as u64, ds.n_replay_entries()), (n, 2));
        assert!(ds.replay_library().unwrap().len() == 2);
        // A third run has nothing left to do.
        let third = collect(&cfg, &out, false, None).unwrap();
        assert_eq!((third.new_episodes, third.new_replay), (0, 0));
        // Continuing it with noise injection would mix two kinds of demonstration.
        let mut noisy = cfg.clone();
        noisy.collect.disturbance_m = 0.02;
        let err = collect(&noisy, &out, false, None).unwrap_err();
        assert!(err.to_string().contains("disturbance_m = 0"), "{err}");
        // So would continuing it with more draws per scene.
        let mut more = cfg.clone();
        more.collect.draws_per_scene = 2;
        let err = collect(&more, &out, false, None).unwrap_err();
        assert!(err.to_string().contains("draws_per_scene = 1"), "{err}");

        // Every stored alignment demonstration, executed again, touches no obstacle and
        // ends at its bottleneck.
        let sim = sim_config(&cfg);
        let m = ds.manifest();
        let redraws: u64 = m
            .scenes
            .iter()
            .map(|s| s["target_redraws"].as_u64().unwrap())
            .sum();
        assert_eq!(redraws, second.redraws);
        for scene in &m.scenes {
            assert_eq!(
                (&scene["disturbance_m"], &scene["plans_per_demo"]),
                (&json!(0.0), &json!(1))
            );
        }
        for ep in 0..ds.n_episodes() {
            let f = ds.read_episodes(ep..ep + 1).unwrap();
            let spec: SceneSpec = serde_json::from_value(m.scenes[ep]["spec"].clone()).unwrap();
            let id = m.scenes[ep]["trial"].as_str().unwrap().parse().unwrap();
            let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
            env.reset(&Trial { id, spec }).unwrap();
            for a in &f.action[..f.len() - 1] {
                let r = env.step(&Pose::from_vec7(a).unwrap()).unwrap();
                assert!(r.events.is_empty(), "episode {ep}: {:?}", r.events);
            }
            let goal: Vec<f64> = serde_json::from_value(m.scenes[ep]["goal_pose"].clone()).unwrap();
            let goal = Pose::from_vec7(&goal).unwrap();
            let last = f.ee_pose(f.len() - 1).unwrap();
            assert!(
                last.distance(&goal) < 0.006 && last.angle_to(&goal) < 0.035,
                "episode {ep}"
            );
            assert!(
                f.target_bbox(f.len() - 1).unwrap().is_some(),
                "fruit in view at the end"
            );
        }
        // Every interaction demonstration touched the fruit (the demonstrator keeps only
        // those) brushing foliage less deeply than the environment's limit, with a finite g0.
        let library = ds.replay_library().unwrap();
        for (k, scene) in m.replay_scenes.iter().enumerate() {
            let depth = scene["contact_depth_m"].as_f64().unwrap();
            assert!(depth < cfg.sim.penetration_limit_m, "replay {k}: {depth}");
            assert!(library.entries()[k].g0.is_finite());
        }
        std::fs::remove_dir_all(&out).unwrap();
    }
}
