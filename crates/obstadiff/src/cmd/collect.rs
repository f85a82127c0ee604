//! `obstadiff collect --preset quick|paper --out DIR [--set k=v]`: record the expert
//! demonstrations and the replay library (see [`crate::collect`]). Rerunning the same
//! command on an interrupted collection continues it.

use std::path::PathBuf;

use anyhow::Result;

use crate::collect::collect;
use crate::config::Config;

#[derive(Debug, clap::Args)]
pub struct CollectArgs {
    /// Preset: quick, paper or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Dataset folder to create, or to continue.
    #[arg(long)]
    pub out: PathBuf,
    /// Overrides, e.g. --set collect.n_replay=4.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn run(args: &CollectArgs) -> Result<()> {
    let cfg = Config::load(&args.preset, &args.overrides)?;
    let s = collect(&cfg, &args.out, !args.quiet, None)?;
    println!(
        "{}: {} alignment demonstrations ({} new), {} replay trajectories ({} new); \
         {} training scenes with their target pose redrawn ({} redraws), {} without a \
         bottleneck pose left out, {} demonstrations given up",
        args.out.display(),
        s.resumed_episodes + s.new_episodes,
        s.new_episodes,
        s.resumed_replay + s.new_replay,
        s.new_replay,
        s.redrawn_scenes,
        s.redraws,
        s.skipped_scenes,
        s.given_up
    );
    cfg.save(&args.out.join("collect_config.toml"))?;
    Ok(())
}
