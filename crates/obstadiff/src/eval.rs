//! Evaluation on the TPG / OLG / TAG trial sets (§4.1): every trial runs the two-stage
//! runtime in the simulated greenhouse with the simulated detector, in parallel over
//! trials, and leaves `trials.csv`, `summary.json`, `table.md`, a TSR/OCR bar chart,
//! top/side views of every executed path and one contact sheet per setting.
//!
//! A finished trial is saved in `logs/` with a fingerprint of what produced it; an
//! interrupted evaluation rerun into the same folder reuses the trials whose fingerprint
//! matches and runs only the rest.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use image::{Rgb, RgbImage, imageops};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector3;
use obstadiff_core::env::{Environment, Event, Setting, TrialId};
use obstadiff_core::metrics::{Summary, TrialOutcome, summarize};
use obstadiff_core::policy::Policy;
use obstadiff_core::{Pose, ReplayLibrary};
use obstadiff_sim::detector::SimDetector;
use obstadiff_sim::expert::Bottleneck;
use obstadiff_sim::scene::Variety;
use obstadiff_sim::{BenchmarkTrial, GreenhouseEnv, Trial, World, benchmark_trial};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::files::{save_png, write_text};
use crate::{charts, report, scene_view};
use obstadiff_runtime::{Ending, EpisodeLog, Runtime, RuntimeParams};

/// What to evaluate and where the results go.
pub struct EvalJob<'a> {
    pub config: &'a Config,
    /// Name in the table (`obstadiff`, `expert`, …).
    pub method: String,
    pub library: &'a ReplayLibrary,
    /// Trials to run, in order.
    pub trials: Vec<TrialId>,
    pub out: PathBuf,
    /// Identifies the controller and its settings; saved trials with another
    /// fingerprint are run again.
    pub fingerprint: String,
}

/// What a controller factory gives for one trial: the controller, or why the trial cannot
/// start (a reference controller with no bottleneck pose or no plan). A trial that cannot
/// start is recorded as failed with that reason and the arm at home.
pub enum TrialController<P> {
    Run(P),
    CannotStart(&'static str),
}

/// One saved trial.
#[derive(Serialize, Deserialize)]
struct SavedTrial {
    fingerprint: String,
    /// The scene it ran in: a saved trial is reused only for the same scene.
    #[serde(default)]
    trial: Option<Trial>,
    outcome: TrialOutcome,
    #[serde(skip_deserializing)]
    log: Option<EpisodeLog>,
}

/// All trials of the given settings, `limit` per setting at most.
pub fn trial_ids(settings: &[Setting], limit: Option<usize>) -> Vec<TrialId> {
    settings
        .iter()
        .flat_map(|&setting| {
            let n = obstadiff_sim::trials::setting_len(setting);
            (0..limit.map_or(n, |l| l.min(n))).map(move |index| TrialId { setting, index })
        })
        .collect()
}

/// The runtime's settings from a config.
pub fn runtime_params(cfg: &Config) -> RuntimeParams {
    RuntimeParams {
        tob: cfg.tob.clone(),
        target_state: cfg.target_state.clone(),
        switch: cfg.switch.clone(),
        n_action_steps: cfg.policy.n_action_steps,
        // The simulator ends the episode at its own timeout; this only bounds the loop.
        max_steps: (cfg.sim.episode_timeout_s * cfg.sim.control_rate_hz).ceil() as usize + 1,
        hole_fill_max_age: cfg.depth.hole_fill_max_age,
        switching: cfg.eval.switching,
        replay_mode: cfg.eval.replay_mode,
    }
}

/// Runs every trial (reusing saved ones) and writes all result files.
pub fn evaluate<P, F>(job: &EvalJob<'_>, make_policy: F) -> Result<(Summary, Vec<TrialOutcome>)>
where
    P: Policy,
    F: Fn(&BenchmarkTrial) -> Result<TrialController<P>> + Sync,
{
    let cfg = job.config;
    let logs = job.out.join("logs");
    let paths = job.out.join("paths");
    let runtime = Runtime::new(runtime_params(cfg), job.library);
    let bar = ProgressBar::new(job.trials.len() as u64).with_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} trials {elapsed_precise} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_prefix(format!("eval {}", job.method));
    let results: Vec<Result<(TrialOutcome, RgbImage)>> = job
        .trials
        .par_iter()
        .map(|&id| {
            let name = file_stem(id);
            let log_path = logs.join(format!("{name}.json"));
            let picture_path = paths.join(format!("{name}.png"));
            let bench = benchmark_trial(id, cfg.sim.greenhouse_seed)
                .with_context(|| format!("trial {id}"))?;
            if let (Some(outcome), Ok(img)) = (
                saved(&log_path, &job.fingerprint, &bench.trial),
                image::open(&picture_path),
            ) {
                bar.inc(1);
                return Ok((outcome, img.to_rgb8()));
            }
            let (outcome, log, world) = run_trial(cfg, &runtime, &bench, &make_policy)
                .with_context(|| format!("trial {id}"))?;
            let picture = path_picture(&world, cfg, &log);
            save_png(&picture, &picture_path)?;
            let saved = SavedTrial {
                fingerprint: job.fingerprint.clone(),
                trial: Some(bench.trial),
                outcome: outcome.clone(),
                log: Some(log),
            };
            write_text(&log_path, &serde_json::to_string(&saved)?)?;
            bar.inc(1);
            bar.set_message(format!(
                "{id}: {}",
                if outcome.success { "success" } else { "fail" }
            ));
            Ok((outcome, picture))
        })
        .collect();
    bar.finish_and_clear();
    let mut outcomes = Vec::new();
    let mut pictures = Vec::new();
    for r in results {
        let (o, p) = r?;
        outcomes.push(o);
        pictures.push(p);
    }
    let summary = summarize(&job.method, &outcomes);
    report::write_eval(&job.out, &summary, &outcomes)?;
    charts::rate_bars(&job.out.join("rates.png"), std::slice::from_ref(&summary))?;
    for setting in Setting::EVAL {
        let sheet: Vec<(&TrialOutcome, &RgbImage)> = outcomes
            .iter()
            .zip(&pictures)
            .filter(|(o, _)| o.setting == setting.name())
            .collect();
        if !sheet.is_empty() {
            save_png(
                &contact_sheet(&sheet),
                &job.out.join(format!("sheet_{setting}.png")),
            )?;
        }
    }
    Ok((summary, outcomes))
}

fn file_stem(id: TrialId) -> String {
    format!("{}_{:02}", id.setting, id.index)
}

fn saved(path: &Path, fingerprint: &str, trial: &Trial) -> Option<TrialOutcome> {
    let text = std::fs::read_to_string(path).ok()?;
    let s: SavedTrial = serde_json::from_str(&text).ok()?;
    (s.fingerprint == fingerprint && s.trial.as_ref() == Some(trial)).then_some(s.outcome)
}

fn run_trial<P, F>(
    cfg: &Config,
    runtime: &Runtime<'_>,
    bench: &BenchmarkTrial,
    make_policy: &F,
) -> Result<(TrialOutcome, EpisodeLog, World)>
where
    P: Policy,
    F: Fn(&BenchmarkTrial) -> Result<TrialController<P>>,
{
    let trial = bench.trial;
    let id = trial.id;
    let mut env = GreenhouseEnv::new(cfg.sim.clone())?;
    let novel = trial.spec.target.variety != Variety::Purple;
    let seed = cfg.eval.seed ^ (id.index as u64) ^ ((id.setting as u64) << 32);
    let mut detector = SimDetector::new(cfg.detector.clone(), novel, seed)?;
    let log = match make_policy(bench)? {
        TrialController::Run(mut policy) => {
            runtime.run_episode(&mut env, &trial, &mut detector, &mut policy)?
        }
        TrialController::CannotStart(reason) => {
            let home = env.reset(&trial)?.ee_pose;
            EpisodeLog {
                steps: Vec::new(),
                ending: Ending::NotStarted(reason.to_string()),
                duration_s: 0.0,
                switch_step: None,
                replay_entry: None,
                ee_path: vec![home],
            }
        }
    };
    let world = env
        .world()
        .cloned()
        .context("the simulator lost its episode")?;
    let mut outcome = log.outcome(id.setting.name(), id.index);
    outcome.redraws = bench.redraws;
    let switch_pose = log
        .switch_step
        .and_then(|k| log.steps.get(k))
        .map(|s| s.ee_pose);
    // Against the scene as built, where the demonstrator and the expert search it.
    let offset = switch_pose
        .zip(bench.bottleneck.as_ref())
        .map(|(at, b)| bottleneck_offset(b, &at));
    if let Some((mm, deg)) = offset {
        outcome.bottleneck_offset_mm = Some(mm);
        outcome.bottleneck_angle_deg = Some(deg);
    }
    Ok((outcome, log, world))
}

/// How far `at` is from the bottleneck pose `b` (the pose the scene's demonstrations end
/// at): millimetres, degrees.
fn bottleneck_offset(b: &Bottleneck, at: &Pose) -> (f64, f64) {
    (
        1000.0 * at.distance(&b.pose),
        at.angle_to(&b.pose).to_degrees(),
    )
}

/// Top and side views of the executed end-effector path, steps with an obstacle contact
/// in red.
pub fn path_picture(world: &World, cfg: &Config, log: &EpisodeLog) -> RgbImage {
    let path: Vec<Vector3<f64>> = log.ee_path.iter().map(|p| p.position).collect();
    let mut flagged = vec![false; path.len()];
    for (i, s) in log.steps.iter().enumerate() {
        if s.events
            .iter()
            .any(|e| matches!(e, Event::ObstacleCollision { .. }))
        {
            flagged[i + 1] = true;
        }
    }
    let margin = Vector3::new(0.05, 0.05, 0.05);
    let lo = Vector3::from(cfg.sim.workspace_min) - margin;
    let hi = Vector3::from(cfg.sim.workspace_max) + margin;
    scene_view::trajectory_views(world, lo, hi, &path, &flagged)
}

/// Thumbnails of a setting's trials, five a row, framed green (success) or red.
fn contact_sheet(items: &[(&TrialOutcome, &RgbImage)]) -> RgbImage {
    let cols = 5u32;
    let scale = 3;
    let (tw, th) = items.iter().fold((1, 1), |(w, h), (_, img)| {
        (w.max(img.width() / scale), h.max(img.height() / scale))
    });
    let rows = (items.len() as u32).div_ceil(cols);
    let pad = 6;
    let mut sheet = RgbImage::from_pixel(
        cols * (tw + pad) + pad,
        rows * (th + pad) + pad,
        Rgb([255, 255, 255]),
    );
    for (i, (outcome, img)) in items.iter().enumerate() {
        let (c, r) = (i as u32 % cols, i as u32 / cols);
        let (x, y) = (pad + c * (tw + pad), pad + r * (th + pad));
        let frame = if outcome.success {
            Rgb([40, 170, 60])
        } else {
            Rgb([220, 40, 40])
        };
        for yy in y - 3..y + th + 3 {
            for xx in x - 3..x + tw + 3 {
                if xx < sheet.width() && yy < sheet.height() {
                    sheet.put_pixel(xx, yy, frame);
                }
            }
        }
        let thumb = imageops::resize(*img, tw, th, imageops::FilterType::Triangle);
        imageops::replace(&mut sheet, &thumb, i64::from(x), i64::from(y));
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::policy::{ActionChunk, ObsHistory};

    /// Commands the current pose forever.
    struct Hold;

    impl Policy for Hold {
        type Error = std::convert::Infallible;
        fn n_obs_steps(&self) -> usize {
            2
        }
        fn horizon(&self) -> usize {
            16
        }
        fn predict_batch(&mut self, hs: &[&ObsHistory]) -> Result<Vec<ActionChunk>, Self::Error> {
            Ok(hs
                .iter()
                .map(|h| {
                    ActionChunk::of_poses(vec![
                        h.latest().map(|f| f.ee_pose).unwrap_or_default();
                        16
                    ])
                })
                .collect())
        }
    }

    #[test]
    fn switch_pose_is_measured_against_the_scene_bottleneck() {
        let b = benchmark_trial("tpg:0".parse().unwrap(), 2025)
            .unwrap()
            .bottleneck
            .unwrap();
        let (mm, deg) = bottleneck_offset(&b, &b.pose);
        assert!(mm < 1e-9 && deg < 1e-6, "{mm} mm, {deg}°");
        let mut off = b.pose;
        off.position.x += 0.03;
        off.rotation = nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1) * off.rotation;
        let (mm, deg) = bottleneck_offset(&b, &off);
        assert!((mm - 30.0).abs() < 1e-9, "{mm} mm");
        assert!((deg - 0.1_f64.to_degrees()).abs() < 1e-6, "{deg}°");
    }

    #[test]
    fn evaluation_writes_results_and_reuses_finished_trials() {
        let cfg = Config::load("quick", &["sim.episode_timeout_s=0.5".into()]).unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("eval");
        let library = ReplayLibrary::default();
        let job = EvalJob {
            config: &cfg,
            method: "hold".into(),
            library: &library,
            trials: vec![
                TrialId {
                    setting: Setting::Tpg,
                    index: 0,
                },
                TrialId {
                    setting: Setting::Olg,
                    index: 2,
                },
            ],
            out: out.clone(),
            fingerprint: "hold-v1".into(),
        };
        let (summary, outcomes) = evaluate(&job, |_| Ok(TrialController::Run(Hold))).unwrap();
        assert_eq!(summary.pooled.n, 2);
        assert_eq!(summary.pooled.success, 0);
        assert!(
            outcomes
                .iter()
                .all(|o| o.violation.as_deref() == Some("timeout") && !o.collision)
        );
        for f in [
            "trials.csv",
            "summary.json",
            "table.md",
            "rates.png",
            "sheet_tpg.png",
            "sheet_olg.png",
            "paths/tpg_00.png",
            "logs/olg_02.json",
        ] {
            assert!(out.join(f).exists(), "{f}");
        }
        // A rerun with the same fingerprint reuses the saved trials without running the policy.
        let (again, _) = evaluate(&job, |_| -> Result<TrialController<Hold>> {
            anyhow::bail!("must not be called")
        })
        .unwrap();
        assert_eq!(again, summary);
        // … but not for another scene under the same name.
        let log = out.join("logs/tpg_00.json");
        let tpg0 = benchmark_trial(job.trials[0], cfg.sim.greenhouse_seed)
            .unwrap()
            .trial;
        assert!(saved(&log, "hold-v1", &tpg0).is_some());
        let moved = obstadiff_sim::trials::redrawn_trial(tpg0, 1);
        assert!(saved(&log, "hold-v1", &moved).is_none());
        // Another fingerprint runs them again.
        let job = EvalJob {
            fingerprint: "hold-v2".into(),
            ..job
        };
        assert!(
            evaluate(&job, |_| -> Result<TrialController<Hold>> {
                anyhow::bail!("called")
            })
            .is_err()
        );
        // A controller that cannot start fails its trial with its reason; the arm stays home.
        let job = EvalJob {
            fingerprint: "hold-v3".into(),
            ..job
        };
        let (_, outcomes) = evaluate(&job, |t| {
            Ok(if t.trial.id.index == 2 {
                TrialController::CannotStart("no_plan")
            } else {
                TrialController::Run(Hold)
            })
        })
        .unwrap();
        let reasons: Vec<_> = outcomes.iter().map(|o| o.violation.as_deref()).collect();
        assert_eq!(reasons, [Some("timeout"), Some("no_plan")]);
        assert!(outcomes.iter().all(|o| !o.success && !o.collision));
        // No switch, no switch pose to measure.
        assert!(outcomes.iter().all(|o| o.bottleneck_offset_mm.is_none()));
        assert_eq!(trial_ids(&Setting::EVAL, None).len(), 61);
        assert_eq!(trial_ids(&[Setting::Tag], Some(3)).len(), 3);
    }
}
