//! The `collect` pipeline: expert alignment demonstrations (home → bottleneck) on the
//! training scenes and the interaction trajectories of the replay library, recorded
//! through the simulated greenhouse and appended to a Zarr dataset. Which jobs there are,
//! and how one is recorded, is the simulator's ([`obstadiff_sim::collection`]); this
//! module runs them.
//!
//! Episodes run in parallel ([`workers`]: one worker per rayon thread, each taking the
//! next episode in order) and are appended strictly in episode order, so the dataset is the
//! same whatever the thread count, and an interrupted collection resumes from the
//! manifest's committed counts ([`resume`]): finished episodes are kept, the rest is
//! recorded again. Each manifest scene records its `target_draw` and `target_redraws`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use obstadiff_core::dataset::{DatasetHeader, DatasetWriter, Resolution};
use obstadiff_sim::SimConfig;
use obstadiff_sim::collection::{Job, Plan, PlanParams, Recorded, plan};
use obstadiff_sim::expert::{DemoParams, ExpertError, PlannerParams};
use obstadiff_sim::trials::MAX_TARGET_REDRAWS;
use serde_json::json;

use crate::config::{CollectConfig, Config};

mod resume;
#[cfg(test)]
mod tests;
mod workers;

use resume::{check_settings, demonstrator_settings, resume_point};

/// The simulator settings collection renders with: the preset's image size, or 640×480.
pub fn sim_config(cfg: &Config) -> SimConfig {
    let mut sim = cfg.sim.clone();
    if cfg.collect.full_resolution {
        sim.image_width = 640;
        sim.image_height = 480;
    }
    sim
}

/// The scenes `[collect]` covers in `cfg`'s greenhouse.
fn plan_params(cfg: &Config) -> PlanParams {
    let c = &cfg.collect;
    PlanParams {
        n_configs: c.n_configs,
        poses_per_config: c.poses_per_config,
        draws_per_scene: c.draws_per_scene,
        n_replay: c.n_replay,
        greenhouse_seed: cfg.sim.greenhouse_seed,
    }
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
    } = plan(&plan_params(cfg))?;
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
    // Append in order as results arrive; a job the demonstrator gave up on is left out
    // (and listed), any other error stops the collection.
    let mut pending: BTreeMap<usize, Option<Recorded>> = BTreeMap::new();
    let mut written = 0usize;
    workers::record_all(&todo, &sim, cfg.collect.seed, &params, |j, demo| {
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
                    append(&mut writer, job, demo, &cfg.collect)?;
                    summary.new_episodes += 1;
                }
                (Some(demo), job @ Job::Interaction { .. }) => {
                    append(&mut writer, job, demo, &cfg.collect)?;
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
        Ok(written == todo.len())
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

/// Appends one recorded job to the dataset, with its scene's manifest entry.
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
