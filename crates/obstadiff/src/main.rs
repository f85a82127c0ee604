//! The `obstadiff` command line: every pipeline of the project behind one binary.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod charts;
mod cmd;
mod collect;
mod config;
mod controllers;
mod eval;
mod files;
mod report;
mod run_dir;
mod run_policy;
mod scene_view;
mod training_data;
mod viz;

#[derive(Debug, Parser)]
#[command(
    name = "obstadiff",
    version,
    about = "Obstacle-aware diffusion policy for cluttered-scene manipulation: data, training, benchmark, evaluation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Collect demonstrations on the quick preset, train ObstaDiff, evaluate, print the table.
    Quickstart(cmd::quickstart::QuickstartArgs),
    /// Collect expert demonstrations and the replay library in the simulated greenhouse.
    Collect(cmd::collect::CollectArgs),
    /// Inspect or render a dataset.
    Dataset(cmd::dataset::DatasetArgs),
    /// Train a policy (obstadiff, dp-rgb, dp-rgbd, dp-tob, act-rgb, act-tob).
    Train(cmd::train::TrainArgs),
    /// Evaluate a trained run on the TPG/OLG/TAG trial sets.
    Eval(cmd::eval::EvalArgs),
    /// Compare a diffusion run's sampled chunks with the held-out demonstrations.
    OpenLoop(cmd::open_loop::OpenLoopArgs),
    /// Train and evaluate all six methods: the Table 1 analogue.
    Reproduce(cmd::reproduce::ReproduceArgs),
    /// Simulator: list trial scenes, render a trial.
    Sim(cmd::sim::SimArgs),
    /// Build the TOB observation of one RGB-D frame from its detections.
    Tob(cmd::tob::TobArgs),
    /// Measure policy speed on this machine.
    Bench(cmd::bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Tob(args) => cmd::tob::run(args),
        Command::Quickstart(args) => cmd::quickstart::run(args),
        Command::Collect(args) => cmd::collect::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::OpenLoop(args) => cmd::open_loop::run(args),
        Command::Dataset(args) => cmd::dataset::run(args),
        Command::Sim(args) => cmd::sim::run(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Reproduce(args) => cmd::reproduce::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
