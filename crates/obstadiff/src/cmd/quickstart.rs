//! `obstadiff quickstart`: the whole loop on the quick preset — collect the
//! demonstrations, train ObstaDiff, evaluate it on the 61 trials, print Table 1's row.
//! Every stage resumes where an interrupted run stopped.

use std::path::PathBuf;

use anyhow::Result;
use obstadiff_core::env::Setting;

use crate::cmd::eval::{Controller, eval_run, print_results};
use crate::cmd::train::train_run;
use crate::collect::collect;
use crate::config::Config;
use crate::eval::trial_ids;
use crate::run_dir::{Method, RunDir};

#[derive(Debug, clap::Args)]
pub struct QuickstartArgs {
    /// Folder for the dataset (data/), the run (run/) and the evaluation (eval/).
    #[arg(long, default_value = "runs/quickstart")]
    pub out: PathBuf,
    /// Preset: quick, paper or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Run only the first N trials of each setting.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Overrides, e.g. --set train.epochs=10.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &QuickstartArgs) -> Result<()> {
    let cfg = Config::load(&args.preset, &args.overrides)?;
    let data = args.out.join("data");
    let run = RunDir::new(&args.out.join("run"));
    let eval_dir = args.out.join("eval");

    eprintln!("[1/3] collecting demonstrations into {}", data.display());
    collect(&cfg, &data, true, None)?;
    eprintln!("[2/3] training ObstaDiff into {}", run.root.display());
    train_run(&cfg, &data, Method::Obstadiff, &run, true)?;
    eprintln!(
        "[3/3] evaluating on TPG, OLG and TAG into {}",
        eval_dir.display()
    );
    let summary = eval_run(
        &run,
        &[],
        trial_ids(&Setting::EVAL, args.limit),
        Controller::Policy,
        &eval_dir,
    )?;
    print_results(&eval_dir, &summary)
}
