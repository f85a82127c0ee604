//! The `collect` pipeline: expert alignment demonstrations (home → bottleneck) on the
//! training scenes and the interaction trajectories of the replay library, recorded
//! through the simulated greenhouse and appended to a Zarr dataset.
//!
//! Episodes run in parallel (one worker per rayon thread, each taking the next episode
//! in order) and are appended strictly in episode order, so the dataset is the same
//! whatever the thread count, and an interrupted collection resumes from the manifest's
//! committed counts: finished episodes are kept, the rest is recorded again.
//!
//! Seeds: alignment episode `j` uses `splitmix(seed, j)`, replay entry `k`
//! `splitmix(seed ^ REPLAY, k)`; the demonstrator derives each retry's seed from it.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use obstadiff_core::dataset::{DatasetHeader, DatasetWriter, Manifest, Resolution};
use obstadiff_sim::expert::{
    Bottleneck, Demo, DemoParams, ExpertError, alignment_demo, bottleneck, interaction_demo,
    replay_scene_index,
};
use obstadiff_sim::trials::Trial;
use obstadiff_sim::{Sawyer, SimConfig, World, training_trial};
use rayon::prelude::*;
use serde_json::json;

use crate::config::{CollectConfig, Config};

/// One episode to record, with its scene's bottleneck.
#[derive(Clone, Copy, Debug)]
enum Job {
    Alignment {
        episode: usize,
        trial: Trial,
        bottleneck: Bottleneck,
    },
    Interaction {
        entry: usize,
        trial: Trial,
        bottleneck: Bottleneck,
    },
}

const REPLAY_SEED: u64 = 0x4e70_1a7e;

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Job {
    fn run(&self, sim: &SimConfig, c: &CollectConfig, p: &DemoParams) -> Result<Demo, ExpertError> {
        match self {
            Job::Alignment {
                episode,
                trial,
                bottleneck,
            } => alignment_demo(
                sim,
                trial,
                bottleneck,
                splitmix(c.seed ^ splitmix(*episode as u64)),
                p,
            ),
            Job::Interaction {
                entry,
                trial,
                bottleneck,
            } => interaction_demo(
                sim,
                trial,
                bottleneck,
                splitmix(c.seed ^ REPLAY_SEED ^ splitmix(*entry as u64)),
                p,
            ),
        }
    }

    fn trial(&self) -> &Trial {
        match self {
            Job::Alignment { trial, .. } | Job::Interaction { trial, .. } => trial,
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
/// scene without a bottleneck pose (see `obstadiff_sim::expert::bottleneck`) has no
/// demonstration to record and is left out; the replay entries are spread over the scenes
/// that have one. The bottleneck is a function of the scene, so the plan (and a resumed
/// collection's check against it) is the same on every run.
fn plan(cfg: &Config) -> Result<Plan> {
    let c = &cfg.collect;
    let seed = cfg.sim.greenhouse_seed;
    let mut scenes = Vec::new();
    for config in 0..c.n_configs {
        for index in 0..c.poses_per_config {
            scenes.push(training_trial(config, index, seed)?);
        }
    }
    let arm = Sawyer::new();
    let found: Vec<(Trial, Option<Bottleneck>)> = scenes
        .into_par_iter()
        .map(|t| {
            let b = bottleneck(&World::new(t.scene()), &arm);
            (t, b)
        })
        .collect();
    let mut align = Vec::new();
    let mut skipped = Vec::new();
    for (trial, b) in found {
        match b {
            Some(bottleneck) => align.push(Job::Alignment {
                episode: align.len(),
                trial,
                bottleneck,
            }),
            None => skipped.push(trial),
        }
    }
    let mut inter = Vec::new();
    for entry in 0..c.n_replay {
        if align.is_empty() {
            break;
        }
        let j = replay_scene_index(entry, c.n_replay, align.len());
        if let Job::Alignment {
            trial, bottleneck, ..
        } = align[j]
        {
            inter.push(Job::Interaction {
                entry,
                trial,
                bottleneck,
            });
        }
    }
    Ok(Plan {
        align,
        inter,
        skipped,
    })
}

/// The committed episodes must be the ones this configuration would record first.
fn check_committed(m: &Manifest, align: &[Job], inter: &[Job], dir: &Path) -> Result<()> {
    let same = |scenes: &[serde_json::Value], jobs: &[Job]| {
        scenes.len() <= jobs.len()
            && scenes
                .iter()
                .zip(jobs)
                .all(|(s, j)| s["trial"] == json!(j.trial().id.to_string()))
    };
    if !same(&m.scenes, align) || !same(&m.replay_scenes, inter) {
        bail!(
            "{}: the episodes already collected there do not match this [collect] configuration \
             (configs, poses or replay count changed); use another --out",
            dir.display()
        );
    }
    Ok(())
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
    /// Training scenes left out for want of a bottleneck pose.
    pub skipped_scenes: u64,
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
    };
    let mut writer = DatasetWriter::create_or_resume(out, header)?;
    let Plan {
        align,
        inter,
        skipped,
    } = plan(cfg)?;
    check_committed(writer.manifest(), &align, &inter, out)?;
    let counts = writer.manifest().counts;
    let todo: Vec<Job> = align[counts.episodes as usize..]
        .iter()
        .chain(&inter[counts.replay_entries as usize..])
        .copied()
        .take(stop_after.unwrap_or(usize::MAX))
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
            "{} training scenes have no bottleneck pose and are left out: {}",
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
        ..DemoParams::default()
    };
    let mut summary = CollectSummary {
        resumed_episodes: counts.episodes,
        resumed_replay: counts.replay_entries,
        new_episodes: 0,
        new_replay: 0,
        skipped_scenes: skipped.len() as u64,
    };
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, Result<Demo, ExpertError>)>();
    std::thread::scope(|scope| -> Result<()> {
        let (todo, sim, params, next, stop) = (&todo, &sim, &params, &next, &stop);
        let collect_cfg = &cfg.collect;
        scope.spawn(move || {
            rayon::scope(|s| {
                for _ in 0..rayon::current_num_threads() {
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
        // Append in order as results arrive.
        let mut pending: BTreeMap<usize, Demo> = BTreeMap::new();
        let mut written = 0usize;
        let result = (|| -> Result<()> {
            for (j, demo) in rx.iter() {
                let demo = demo.with_context(|| {
                    format!(
                        "recording {} ({})",
                        todo[j].trial().id,
                        todo[j].trial().description()
                    )
                })?;
                pending.insert(j, demo);
                while let Some(demo) = pending.remove(&written) {
                    append(&mut writer, &todo[written], demo)?;
                    match todo[written] {
                        Job::Alignment { .. } => summary.new_episodes += 1,
                        Job::Interaction { .. } => summary.new_replay += 1,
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
    if (summary.new_episodes + summary.new_replay) as usize != todo.len() {
        bail!("collection stopped before all episodes were recorded");
    }
    Ok(summary)
}

fn append(writer: &mut DatasetWriter, job: &Job, demo: Demo) -> Result<()> {
    let scene = json!(demo.info);
    match (job, demo.g0) {
        (Job::Alignment { .. }, _) => writer.append_episode(&demo.frames, scene, demo.planner)?,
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
        ];
        Config::load("quick", &sets.map(String::from)).unwrap()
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
        let n = 4 - second.skipped_scenes;
        assert_eq!((second.new_episodes, second.new_replay), (n - 3, 2));
        let ds = Dataset::open(&out).unwrap();
        assert_eq!((ds.n_episodes() as u64, ds.n_replay_entries()), (n, 2));
        assert!(ds.replay_library().unwrap().len() == 2);
        // A third run has nothing left to do.
        let third = collect(&cfg, &out, false, None).unwrap();
        assert_eq!((third.new_episodes, third.new_replay), (0, 0));

        // Every stored alignment demonstration, executed again, touches no obstacle and
        // ends at its bottleneck.
        let sim = sim_config(&cfg);
        let m = ds.manifest();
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
