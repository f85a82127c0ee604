//! `obstadiff reproduce`: the paper's Table 1 in simulation — one dataset, every method
//! trained on it and evaluated on the same 61 trials with the same switching rule and
//! replay library. Finished stages are reused on a rerun: the dataset resumes, training
//! continues from `resume.bin` (or returns at once when done), and evaluated trials whose
//! fingerprint matches are read back.
//!
//! ```text
//! DIR/data/                 the demonstrations and the replay library
//! DIR/runs/METHOD/          one run directory per method (as `obstadiff train`)
//! DIR/eval/METHOD/          one evaluation per method (as `obstadiff eval`)
//! DIR/table.md, table.csv   Table 1: one row per method, best per column in bold
//! DIR/rates.png             TSR / OCR per setting, one colour per method
//! DIR/val_loss.png          Fig. 5: validation loss per epoch of every method
//! ```

use std::path::PathBuf;

use anyhow::Result;
use obstadiff_core::env::Setting;

use crate::charts::{Curve, line_chart, rate_bars};
use crate::cmd::eval::{Controller, eval_run};
use crate::cmd::train::train_run;
use crate::collect::collect;
use crate::config::Config;
use crate::eval::trial_ids;
use crate::files::write_text;
use crate::report::{table_csv, table_md};
use crate::run_dir::{Method, RunDir};

#[derive(Debug, clap::Args)]
pub struct ReproduceArgs {
    /// Preset: quick, paper or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Output folder (see the module docs for its layout).
    #[arg(long, default_value = "runs/reproduce")]
    pub out: PathBuf,
    /// Methods to train and evaluate, comma-separated (default: all six of Table 1).
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "obstadiff,dp-rgb,dp-rgbd,dp-tob,act-rgb,act-tob"
    )]
    pub methods: Vec<Method>,
    /// Run only the first N trials of each setting.
    #[arg(long)]
    pub limit: Option<usize>,
    /// Overrides, e.g. --set train.epochs=10.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &ReproduceArgs) -> Result<()> {
    let cfg = Config::load(&args.preset, &args.overrides)?;
    let data = args.out.join("data");
    let stages = args.methods.len() * 2 + 1;
    eprintln!(
        "[1/{stages}] collecting demonstrations into {}",
        data.display()
    );
    collect(&cfg, &data, true, None)?;

    let trials = trial_ids(&Setting::EVAL, args.limit);
    let mut summaries = Vec::new();
    let mut curves = Vec::new();
    for (i, &method) in args.methods.iter().enumerate() {
        let run = RunDir::new(&args.out.join("runs").join(method.name()));
        eprintln!(
            "[{}/{stages}] training {} into {}",
            2 * i + 2,
            method.name(),
            run.root.display()
        );
        train_run(&cfg, &data, method, &run, true)?;
        let eval_dir = args.out.join("eval").join(method.name());
        eprintln!(
            "[{}/{stages}] evaluating {} into {}",
            2 * i + 3,
            method.name(),
            eval_dir.display()
        );
        summaries.push(eval_run(
            &run,
            &[],
            trials.clone(),
            Controller::Policy,
            &eval_dir,
        )?);
        curves.push(Curve {
            label: method.name().to_string(),
            points: run
                .train_log()?
                .iter()
                .filter_map(|e| Some((e.epoch as f64, e.val_loss?)))
                .collect(),
        });
    }

    let table = table_md(&summaries);
    write_text(&args.out.join("table.md"), &table)?;
    write_text(&args.out.join("table.csv"), &table_csv(&summaries)?)?;
    rate_bars(&args.out.join("rates.png"), &summaries)?;
    line_chart(
        &args.out.join("val_loss.png"),
        "Validation loss (Fig. 5 analogue)",
        "epoch",
        &curves,
    )?;
    println!("{table}");
    println!(
        "results: {} (table.md, table.csv, rates.png, val_loss.png; runs/ and eval/ per method)",
        args.out.display()
    );
    Ok(())
}
