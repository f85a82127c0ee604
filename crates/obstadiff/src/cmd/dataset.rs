//! `obstadiff dataset info DIR`: counts, layout and per-key statistics of a dataset.

use std::path::PathBuf;

use anyhow::{Context, Result};
use obstadiff_core::dataset::{Dataset, DimStats, Key, KeyStats, Stats};
use serde_json::json;

#[derive(Debug, clap::Args)]
pub struct DatasetArgs {
    #[command(subcommand)]
    pub command: DatasetCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum DatasetCommand {
    /// Counts, shapes, dtypes, chunking, per-key statistics and the manifest summary.
    Info {
        /// Dataset folder (written by `obstadiff collect`).
        dir: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: &DatasetArgs) -> Result<()> {
    match &args.command {
        DatasetCommand::Info { dir, json } => info(dir, *json),
    }
}

fn info(dir: &std::path::Path, as_json: bool) -> Result<()> {
    let ds = Dataset::open(dir)?;
    let data = Stats::of_dataset(&ds, false)
        .with_context(|| format!("statistics of {}", dir.display()))?;
    let replay = Stats::of_dataset(&ds, true)
        .with_context(|| format!("statistics of the replay group of {}", dir.display()))?;
    if as_json {
        let stats = |s: &Stats| {
            Key::ALL
                .iter()
                .map(|&k| (k.name().to_string(), json!(s.key(k))))
                .collect::<serde_json::Map<_, _>>()
        };
        let m = ds.manifest();
        let out = json!({
            "dir": dir,
            "format_version": m.format_version,
            "seed": m.seed,
            "preset": m.preset,
            "resolution": m.resolution,
            "counts": m.counts,
            "episode_lengths": lengths(ds.episode_ends()),
            "replay_lengths": lengths(ds.replay_episode_ends()),
            "arrays": ds.arrays(),
            "stats": {"data": stats(&data), "replay": stats(&replay)},
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    print_text(&ds, &data, &replay);
    Ok(())
}

fn lengths(ends: &[u64]) -> Vec<u64> {
    let mut prev = 0;
    ends.iter()
        .map(|&e| {
            let l = e - prev;
            prev = e;
            l
        })
        .collect()
}

fn length_summary(ends: &[u64]) -> String {
    let l = lengths(ends);
    match (l.iter().min(), l.iter().max()) {
        (Some(min), Some(max)) => format!(
            "length min {min}, mean {:.1}, max {max}",
            l.iter().sum::<u64>() as f64 / l.len() as f64
        ),
        _ => "no episodes".into(),
    }
}

fn print_text(ds: &Dataset, data: &Stats, replay: &Stats) {
    let m = ds.manifest();
    let c = m.counts;
    println!(
        "dataset {} (format {}, preset {}, seed {}, {}×{})",
        ds.root().display(),
        m.format_version,
        m.preset,
        m.seed,
        m.resolution.width,
        m.resolution.height
    );
    println!(
        "episodes {}, steps {} ({}); replay entries {}, steps {} ({}); planner failures {}, retries {}",
        c.episodes,
        c.steps,
        length_summary(ds.episode_ends()),
        c.replay_entries,
        c.replay_steps,
        length_summary(ds.replay_episode_ends()),
        c.planner_failures,
        c.planner_retries
    );
    println!("arrays:");
    for a in ds.arrays() {
        println!(
            "  {:<26} {:<8} shape {:<20} chunks {:?}",
            a.path,
            a.dtype,
            format!("{:?}", a.shape),
            a.chunks
        );
    }
    for (title, stats) in [
        ("alignment episodes", data),
        ("replay trajectories", replay),
    ] {
        println!("statistics of the {title} ({} steps):", stats.steps());
        for key in Key::ALL {
            println!("  {:<11} {}", key.name(), describe(key, &stats.key(key)));
        }
    }
}

/// `digits` decimals: 0 for pixel values, 4 for metres and quaternions.
fn dims_text(names: &[&str], dims: &[Option<DimStats>], digits: usize) -> String {
    names
        .iter()
        .zip(dims)
        .map(|(n, d)| match d {
            Some(d) => format!(
                "{n} [{:.digits$}, {:.digits$}] mean {:.mean$}",
                d.min,
                d.max,
                d.mean,
                mean = digits.max(1)
            ),
            None => format!("{n} (no values)"),
        })
        .collect::<Vec<_>>()
        .join("; ")
}

fn describe(key: Key, stats: &KeyStats) -> String {
    const POSE: [&str; 7] = ["x", "y", "z", "qx", "qy", "qz", "qw"];
    match stats {
        KeyStats::Rgb { channels } => dims_text(&["r", "g", "b"], channels, 0),
        KeyStats::Depth {
            valid,
            invalid_fraction,
        } => format!(
            "{}; invalid (0) {:.1} %",
            dims_text(&["valid mm"], std::slice::from_ref(valid), 0),
            100.0 * invalid_fraction
        ),
        KeyStats::Seg { label_fractions } => label_fractions
            .iter()
            .map(|(l, f)| format!("label {l}: {:.1} %", 100.0 * f))
            .collect::<Vec<_>>()
            .join(", "),
        KeyStats::LowDim { dims, nan_rows } => {
            let names: &[&str] = if key == Key::TargetBox {
                &["x1", "y1", "x2", "y2"]
            } else {
                &POSE
            };
            format!("{}; rows with NaN {nan_rows}", dims_text(names, dims, 4))
        }
    }
}
