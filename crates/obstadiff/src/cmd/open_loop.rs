//! `obstadiff open-loop --run DIR`: how close a trained diffusion policy's DDIM samples come
//! to the demonstrated actions on the run's held-out episodes (no simulator in the loop).
//!
//! The training set is rebuilt exactly as `train` built it (the run's saved config, the
//! same detector seeds), the validation episodes are the run's split, and each sampled
//! chunk is compared with the demonstration (see [`obstadiff_policy::open_loop`]). Prints a
//! table and writes `open_loop.json` into the run directory.

use std::path::PathBuf;

use anyhow::{Context, Result, ensure};
use obstadiff_core::dataset::Dataset;
use obstadiff_core::sampler::split_episodes;
use obstadiff_policy::DiffusionPolicy;
use obstadiff_policy::open_loop::{ErrorStats, open_loop_errors};

use crate::config::Config;
use crate::run_dir::{Family, RunDir};
use crate::training_data::training_set;

#[derive(Debug, clap::Args)]
pub struct OpenLoopArgs {
    /// Run directory made by `obstadiff train` (a diffusion method).
    #[arg(long)]
    pub run: PathBuf,
    /// Checkpoint file name in `checkpoints/`: best or last.
    #[arg(long, default_value = "best")]
    pub checkpoint: String,
    /// DDIM steps per chunk (default: the run's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Chunks sampled per window, of which the medoid is compared (default: the run's
    /// `policy.samples_per_plan`).
    #[arg(long)]
    pub samples: Option<usize>,
    /// Compare every N-th window of the held-out episodes.
    #[arg(long, default_value_t = 4)]
    pub stride: usize,
}

pub fn run(args: &OpenLoopArgs) -> Result<()> {
    let run = RunDir::new(&args.run);
    let info = run.info()?;
    ensure!(
        matches!(info.method.family(), Family::Diffusion),
        "{}: open-loop evaluation needs a diffusion-policy run, not {}",
        run.root.display(),
        info.method.name()
    );
    let mut cfg = Config::load(&run.config_path().to_string_lossy(), &[])?;
    if let Some(samples) = args.samples {
        cfg.policy.samples_per_plan = samples;
        cfg.policy.validate()?;
    }
    let dataset = Dataset::open(&info.data)
        .with_context(|| format!("{}: the run's dataset", info.data.display()))?;
    let set = training_set(&cfg, &dataset, cfg.train.seed, info.method.image_input())?;
    let (_, val) = split_episodes(set.n_episodes(), cfg.train.val_ratio, cfg.train.split_seed);
    ensure!(
        !val.is_empty(),
        "the run holds out no episode (train.val_ratio = {})",
        cfg.train.val_ratio
    );
    let ckpt = run
        .checkpoints()
        .join(format!("{}.safetensors", args.checkpoint));
    let mut policy = DiffusionPolicy::load(&ckpt, Some(&cfg.policy))
        .with_context(|| format!("{}: cannot load", ckpt.display()))?;
    if let Some(steps) = args.steps {
        policy.set_inference_steps(steps)?;
    }
    let report = open_loop_errors(&mut policy, &set, &val, args.stride, 32)?;
    let row = |name: &str, s: &ErrorStats| {
        println!(
            "  {name:<22} mean {:>8.2}  median {:>8.2}  p95 {:>8.2}  max {:>8.2}",
            s.mean, s.median, s.p95, s.max
        )
    };
    println!(
        "open-loop, {}: {} held-out episodes, {} windows, {} DDIM steps, {} sample(s) per chunk",
        ckpt.display(),
        report.episodes,
        report.windows,
        report.ddim_steps,
        report.samples_per_plan
    );
    row("executed: position mm", &report.executed_position_mm);
    row("executed: angle deg", &report.executed_angle_deg);
    row("horizon: position mm", &report.horizon_position_mm);
    row("horizon: angle deg", &report.horizon_angle_deg);
    row("hold pose: position mm", &report.hold_position_mm);
    row("hold pose: angle deg", &report.hold_angle_deg);
    println!(
        "  arrival: the chunk's last pose against the demonstration's, {} windows that reach an episode's end",
        report.arrival_windows
    );
    row("arrival: position mm", &report.arrival_position_mm);
    row("arrival: angle deg", &report.arrival_angle_deg);
    let samples = match report.samples_per_plan {
        1 => String::new(),
        n => format!("_{n}samples"),
    };
    let out = run.root.join(format!(
        "open_loop_{}_{}steps{samples}.json",
        args.checkpoint, report.ddim_steps
    ));
    std::fs::write(&out, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("{}: cannot write", out.display()))?;
    println!("written: {}", out.display());
    Ok(())
}
