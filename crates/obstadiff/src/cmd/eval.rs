//! `obstadiff eval`: a trained run (or a reference controller) on the TPG/OLG/TAG trials.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use obstadiff_core::dataset::Dataset;
use obstadiff_core::env::{Setting, TrialId};
use obstadiff_core::metrics::Summary;
use obstadiff_sim::arm::home_pose;
use obstadiff_sim::expert::{DemoParams, ExpertError, expert_commands};

use crate::config::Config;
use crate::controllers::{Expert, Straight};
use crate::eval::{EvalJob, TrialController, evaluate, trial_ids};
use crate::run_dir::RunDir;
use crate::run_policy::RunPolicy;

/// Speed of the straight-line controller: 1.5 cm per 10 Hz step (0.15 m/s).
const STRAIGHT_STEP_M: f64 = 0.015;

/// The failure reason of a reference-controller trial whose scene has no free bottleneck
/// pose (see `obstadiff_sim::expert::bottleneck`).
const NO_BOTTLENECK: &str = "no_bottleneck";

/// What drives the alignment stage.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Controller {
    /// The run's trained policy, with bottleneck switching.
    Policy,
    /// The trained policy alone, without switching (ablation of the decomposition).
    NoSwitch,
    /// A straight line from home to the bottleneck pose (shows that the obstacles matter).
    Straight,
    /// The expert planner from home to the bottleneck pose, run at test time (upper bound).
    Expert,
}

impl Controller {
    fn name(&self) -> &'static str {
        match self {
            Controller::Policy => "policy",
            Controller::NoSwitch => "no-switch",
            Controller::Straight => "straight",
            Controller::Expert => "expert",
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Run directory made by `obstadiff train`.
    #[arg(long)]
    pub run: PathBuf,
    /// Settings to run, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "tpg,olg,tag")]
    pub settings: Vec<Setting>,
    /// Run only the first N trials of each setting.
    #[arg(long)]
    pub limit: Option<usize>,
    #[arg(long, value_enum, default_value = "policy")]
    pub controller: Controller,
    /// Output folder (default: RUN/eval, or RUN/eval-CONTROLLER).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Overrides of the run's config, e.g. --set policy.num_inference_steps=16.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let run = RunDir::new(&args.run);
    let trials = trial_ids(&args.settings, args.limit);
    let out = args.out.clone().unwrap_or_else(|| match args.controller {
        Controller::Policy => run.root.join("eval"),
        c => run.root.join(format!("eval-{}", c.name())),
    });
    let summary = eval_run(&run, &args.overrides, trials, args.controller, &out)?;
    print_results(&out, &summary)
}

/// Evaluates the run's best checkpoint on `trials` into `out`.
pub fn eval_run(
    run: &RunDir,
    overrides: &[String],
    trials: Vec<TrialId>,
    controller: Controller,
    out: &Path,
) -> Result<Summary> {
    let info = run.info()?;
    let mut cfg = Config::load(&run.config_path().to_string_lossy(), overrides)?;
    if controller == Controller::NoSwitch {
        cfg.eval.switching = false;
    }
    let dataset = Dataset::open(&info.data)?;
    // g0 is in pixels of the recorded frames; the switching rule sees the camera's.
    let recorded = dataset.manifest().resolution;
    let library = dataset.replay_library()?.rescaled(
        f64::from(cfg.sim.image_width) / f64::from(recorded.width),
        f64::from(cfg.sim.image_height) / f64::from(recorded.height),
    );
    let checkpoint = run.best_checkpoint();
    let method = match controller {
        Controller::Policy => info.method.name().to_string(),
        Controller::NoSwitch => format!("{} (no-switch)", info.method.name()),
        Controller::Straight => "straight".to_string(),
        Controller::Expert => "expert".to_string(),
    };
    let job = |fingerprint| EvalJob {
        config: &cfg,
        method: method.clone(),
        library: &library,
        trials: trials.clone(),
        out: out.to_path_buf(),
        fingerprint,
    };
    let summary = match controller {
        Controller::Straight => {
            let fp = format!(
                "straight|{}",
                toml::to_string(&cfg).context("serialising the config")?
            );
            let horizon = cfg.policy.horizon;
            evaluate(&job(fp), |bench| {
                // Without a bottleneck pose there is nowhere to go.
                Ok(match bench.bottleneck {
                    Some(b) => TrialController::Run(Straight {
                        goal: b.pose,
                        step_m: STRAIGHT_STEP_M,
                        horizon,
                    }),
                    None => TrialController::CannotStart(NO_BOTTLENECK),
                })
            })?
            .0
        }
        Controller::Expert => {
            let fp = format!(
                "expert|{}",
                toml::to_string(&cfg).context("serialising the config")?
            );
            let horizon = cfg.policy.horizon;
            let params = DemoParams {
                max_attempts: cfg.collect.max_attempts,
                planner: crate::collect::planner_params(&cfg.collect),
                ..DemoParams::default()
            };
            evaluate(&job(fp), |bench| {
                let (trial, Some(b)) = (&bench.trial, bench.bottleneck) else {
                    return Ok(TrialController::CannotStart(NO_BOTTLENECK));
                };
                let seed =
                    cfg.eval.seed ^ ((trial.id.setting as u64) << 32) ^ trial.id.index as u64;
                Ok(match expert_commands(&cfg.sim, trial, &b, seed, &params) {
                    Ok(commands) => {
                        TrialController::Run(Expert::new(home_pose(), commands, horizon))
                    }
                    Err(ExpertError::GaveUp { .. }) => TrialController::CannotStart("no_plan"),
                    Err(e) => return Err(e.into()),
                })
            })?
            .0
        }
        Controller::Policy | Controller::NoSwitch => {
            // Fails early, with the reason, before any trial starts.
            RunPolicy::load(info.method, &checkpoint, &cfg)?;
            let fp = fingerprint(&cfg, controller, &checkpoint)?;
            evaluate(&job(fp), |_| {
                RunPolicy::load(info.method, &checkpoint, &cfg).map(TrialController::Run)
            })?
            .0
        }
    };
    Ok(summary)
}

/// Controller, resolved config and checkpoint identity: results made by anything else are
/// not reused.
fn fingerprint(cfg: &Config, controller: Controller, checkpoint: &Path) -> Result<String> {
    let meta = std::fs::metadata(checkpoint)
        .with_context(|| format!("{}: cannot read", checkpoint.display()))?;
    let modified = meta
        .modified()
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    Ok(format!(
        "{}|{}|{}|{}",
        controller.name(),
        meta.len(),
        modified,
        toml::to_string(cfg).context("serialising the config")?
    ))
}

/// Prints the table and where the pictures are.
pub fn print_results(out: &Path, summary: &Summary) -> Result<()> {
    println!("{}", crate::report::table_md(std::slice::from_ref(summary)));
    println!(
        "results: {} (trials.csv, summary.json, table.md, rates.png, sheet_*.png, paths/)",
        out.display()
    );
    Ok(())
}
