//! `obstadiff train`: demonstrations → a trained alignment policy in a run directory.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use obstadiff_core::dataset::Dataset;
use obstadiff_policy::act::train_act;

use crate::charts::{Curve, line_chart};
use crate::config::Config;
use crate::run_dir::{Family, Method, RunDir, RunInfo};
use crate::training_data::training_set;

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Dataset folder made by `obstadiff collect`.
    #[arg(long)]
    pub data: PathBuf,
    #[arg(long, value_enum, default_value = "obstadiff")]
    pub method: Method,
    /// Preset: quick, paper or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Run directory to create (or to continue with --resume).
    #[arg(long)]
    pub out: PathBuf,
    /// Continue an interrupted run from its last finished epoch.
    #[arg(long)]
    pub resume: bool,
    /// Overrides, e.g. --set train.epochs=10.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &TrainArgs) -> Result<()> {
    let run = RunDir::new(&args.out);
    let saved = run.config_path();
    let cfg = if args.resume && saved.exists() {
        Config::load(&saved.to_string_lossy(), &args.overrides)?
    } else {
        Config::load(&args.preset, &args.overrides)?
    };
    train_run(&cfg, &args.data, args.method, &run, args.resume)
}

/// Trains `method` on the dataset at `data` into `run` (continuing it with `resume`).
pub fn train_run(
    cfg: &Config,
    data: &Path,
    method: Method,
    run: &RunDir,
    resume: bool,
) -> Result<()> {
    let data = std::fs::canonicalize(data)
        .with_context(|| format!("{}: no such dataset", data.display()))?;
    let dataset = Dataset::open(&data)?;
    std::fs::create_dir_all(&run.root)
        .with_context(|| format!("{}: cannot create", run.root.display()))?;
    let cfg = &method.configure(cfg);
    cfg.save(&run.config_path())?;
    run.save_info(&RunInfo {
        method,
        data: data.clone(),
    })?;

    eprintln!(
        "building the training set: {} demonstrations, {} frames at {}×{}",
        dataset.n_episodes(),
        dataset.n_steps(),
        cfg.tob.width,
        cfg.tob.height
    );
    let set = training_set(cfg, &dataset, cfg.train.seed, method.image_input())?;
    let out = run.checkpoints();
    let report = match method.family() {
        Family::Diffusion => obstadiff_policy::train(&set, &cfg.policy, &cfg.train, &out, resume)?,
        Family::Act => train_act(&set, &cfg.act, &cfg.act_train, &out, resume)?,
    };
    let last = report.log.last();
    println!(
        "trained {} for {} epochs{}: best validation loss {:.5}; checkpoint {}",
        method.name(),
        last.map_or(0, |l| l.epoch),
        if report.stopped_early {
            " (stopped early)"
        } else {
            ""
        },
        report.best_loss,
        report.best_checkpoint.display()
    );
    let chart = loss_chart(run, method)?;
    println!("curves: {}", chart.display());
    Ok(())
}

/// `checkpoints/loss.png`: training and validation loss per epoch, from `train_log.csv`.
fn loss_chart(run: &RunDir, method: Method) -> Result<PathBuf> {
    let log = run.train_log()?;
    let path = run.checkpoints().join("loss.png");
    let train = log.iter().map(|e| (e.epoch as f64, e.train_loss)).collect();
    let val = log
        .iter()
        .filter_map(|e| Some((e.epoch as f64, e.val_loss?)))
        .collect();
    line_chart(
        &path,
        &format!("{} training", method.name()),
        "epoch",
        &[
            Curve {
                label: "train".into(),
                points: train,
            },
            Curve {
                label: "validation (EMA)".into(),
                points: val,
            },
        ],
    )?;
    Ok(path)
}
