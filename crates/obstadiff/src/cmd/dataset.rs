//! `obstadiff dataset info DIR`: counts, layout and per-key statistics of a dataset;
//! `obstadiff dataset render DIR --episode N --out FILE`: one demonstration as pictures.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, ensure};
use image::{Rgb, RgbImage};
use nalgebra::Vector3;
use obstadiff_core::{TobParams, build_tob};
use obstadiff_sim::{Scene, SceneSpec, SimConfig, World};

use crate::viz::tob_panel;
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
    /// One demonstration as a picture: top and side views of its end-effector path among
    /// the obstacles, above the TOB panel of evenly spaced frames (time runs down).
    Render {
        /// Dataset folder.
        dir: PathBuf,
        /// Episode index (alignment demonstrations, or replay entries with --replay).
        #[arg(long)]
        episode: usize,
        /// Render a replay-library trajectory instead of an alignment demonstration.
        #[arg(long)]
        replay: bool,
        /// Frames in the TOB strip.
        #[arg(long, default_value_t = 6)]
        frames: usize,
        /// PNG file to write.
        #[arg(long)]
        out: PathBuf,
    },
}

pub fn run(args: &DatasetArgs) -> Result<()> {
    match &args.command {
        DatasetCommand::Info { dir, json } => info(dir, *json),
        DatasetCommand::Render {
            dir,
            episode,
            replay,
            frames,
            out,
        } => render(dir, *episode, *replay, *frames, out),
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
        "dataset {} (format {}, preset {}, seed {}, {}×{}, {} joint positions per step)",
        ds.root().display(),
        m.format_version,
        m.preset,
        m.seed,
        m.resolution.width,
        m.resolution.height,
        m.joint_dim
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

fn render(dir: &Path, episode: usize, replay: bool, n_frames: usize, out: &Path) -> Result<()> {
    let ds = Dataset::open(dir)?;
    let (n, scenes) = if replay {
        (ds.n_replay_entries(), &ds.manifest().replay_scenes)
    } else {
        (ds.n_episodes(), &ds.manifest().scenes)
    };
    ensure!(
        episode < n,
        "{}: episode {episode} does not exist ({n} {})",
        dir.display(),
        if replay { "replay entries" } else { "episodes" }
    );
    let frames = if replay {
        ds.read_replay_episodes(episode..episode + 1)?
    } else {
        ds.read_episodes(episode..episode + 1)?
    };
    ensure!(
        !frames.is_empty(),
        "{}: episode {episode} is empty",
        dir.display()
    );
    let spec: SceneSpec =
        serde_json::from_value(scenes[episode]["spec"].clone()).with_context(|| {
            format!(
                "{}: manifest scene {episode} has no scene spec",
                dir.display()
            )
        })?;
    let world = World::new(Scene::build(&spec));
    let path: Vec<Vector3<f64>> = (0..frames.len())
        .map(|i| frames.ee_pose(i).map(|p| p.position))
        .collect::<obstadiff_core::Result<_>>()?;
    let sim = SimConfig::default();
    let margin = Vector3::new(0.05, 0.05, 0.05);
    let views = crate::scene_view::trajectory_views(
        &world,
        Vector3::from(sim.workspace_min) - margin,
        Vector3::from(sim.workspace_max) + margin,
        &path,
        &vec![false; path.len()],
    );
    // TOB panels of evenly spaced frames, first and last included.
    let k = n_frames.clamp(1, frames.len());
    let params = TobParams {
        width: frames.width,
        height: frames.height,
        ..TobParams::default()
    };
    let mut panels = Vec::new();
    for j in 0..k {
        let i = if k == 1 {
            0
        } else {
            j * (frames.len() - 1) / (k - 1)
        };
        let seg = frames.seg_map(i)?;
        let tob = build_tob(&seg, &frames.depth_image(i)?, &params)?;
        panels.push(tob_panel(
            &frames.rgb_image(i)?,
            &seg,
            &tob,
            frames.target_bbox(i)?.as_ref(),
        ));
    }
    let gap = 6;
    let strip_w = panels.iter().map(|p| p.width()).max().unwrap_or(0);
    let strip_h: u32 = panels.iter().map(|p| p.height() + gap).sum();
    let mut img = RgbImage::from_pixel(
        views.width().max(strip_w),
        views.height() + gap + strip_h,
        Rgb([255, 255, 255]),
    );
    image::imageops::replace(&mut img, &views, 0, 0);
    let mut y = views.height() + gap;
    for p in &panels {
        image::imageops::replace(&mut img, p, 0, i64::from(y));
        y += p.height() + gap;
    }
    img.save(out)
        .with_context(|| format!("{}: cannot write the picture", out.display()))?;
    println!(
        "{}: {} ({} steps, {k} frames shown)",
        out.display(),
        scenes[episode]["description"].as_str().unwrap_or("?"),
        frames.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::dataset::{
        DatasetHeader, DatasetWriter, Frames, PlannerCounts, Resolution, Step,
    };
    use obstadiff_core::target_state::TargetState;
    use obstadiff_core::{BBox, DepthImage, IndexMap, Pose, RgbImage};

    fn episode(n: usize) -> Frames {
        let mut f = Frames::new(4, 3);
        for i in 0..n {
            let rgb = RgbImage::from_pixel(4, 3, image::Rgb([i as u8, 0, 9]));
            let depth = DepthImage::from_pixel(4, 3, image::Luma([500]));
            let seg = IndexMap::from_fn(4, 3, |x, _| image::Luma([(x % 3) as u8]));
            f.push(&Step {
                rgb: &rgb,
                depth: &depth,
                seg: &seg,
                target_box: (i > 0).then(|| BBox::new(0.0, 0.0, 2.0, 2.0)),
                ee_pose: Pose::from_position(0.1 * i as f64, 0.0, 0.0),
                joints: &[],
                action: Pose::from_position(0.1 * (i + 1) as f64, 0.0, 0.0),
            })
            .unwrap();
        }
        f
    }

    #[test]
    fn info_reads_a_dataset_and_names_a_missing_one() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("data");
        let header = DatasetHeader {
            seed: 1,
            preset: "quick".into(),
            resolution: Resolution {
                width: 4,
                height: 3,
            },
            joint_dim: 0,
        };
        let mut w = DatasetWriter::create_or_resume(&dir, header).unwrap();
        w.append_episode(&episode(5), json!({}), PlannerCounts::default())
            .unwrap();
        let g0 = TargetState {
            u: 2.0,
            v: 1.5,
            d: 500.0,
        };
        w.append_replay(&episode(3), g0, json!({}), PlannerCounts::default())
            .unwrap();
        assert_eq!(lengths(&[5, 9, 10]), vec![5, 4, 1]);
        assert!(length_summary(&[5, 9]).contains("mean 4.5"));
        for json in [false, true] {
            let args = DatasetArgs {
                command: DatasetCommand::Info {
                    dir: dir.clone(),
                    json,
                },
            };
            run(&args).unwrap();
        }
        std::fs::remove_dir_all(&dir).unwrap();
        let args = DatasetArgs {
            command: DatasetCommand::Info {
                dir: dir.clone(),
                json: false,
            },
        };
        let e = format!("{:#}", run(&args).unwrap_err());
        assert!(e.contains("no dataset"), "{e}");
    }
}
