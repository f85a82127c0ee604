//! `obstadiff sim`: list the trial scenes of a setting, render a trial from the home pose;
//! both as evaluated (`obstadiff_sim::benchmark`: a target pose without a bottleneck pose
//! redrawn).

use std::path::{Path, PathBuf};

use anyhow::Result;
use image::{Rgb, RgbImage};
use obstadiff_core::config::write_atomic;
use obstadiff_core::detection::{DetectionEntry, DetectionsFile};
use obstadiff_core::env::{Detector, Observation, Setting, TrialId};
use obstadiff_core::{TobParams, build_tob};
use obstadiff_sim::camera::{DepthSensor, Intrinsics};
use obstadiff_sim::detector::{DetectorConfig, SimDetector};
use obstadiff_sim::scene::{ObjectKind, Scene, TARGET_REGION};
use obstadiff_sim::trials::setting_len;
use obstadiff_sim::{Sawyer, SimConfig, World, benchmark_trial, render};

use crate::files::save_png;
use crate::viz;

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    #[command(subcommand)]
    pub command: SimCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum SimCommand {
    /// Print one line per trial of a setting: its id, then a short description.
    Scenes {
        /// tpg, olg, tag or train.
        #[arg(long)]
        setting: Setting,
        /// Greenhouse seed (the preset's sim.greenhouse_seed).
        #[arg(long, default_value_t = SimConfig::default().greenhouse_seed)]
        seed: u64,
    },
    /// Render a trial as seen from the home pose: rgb.png, depth.png (16-bit mm, 0 =
    /// invalid), depth_color.png, seg.png (0/1/2), tob.png, layout.png and scene.json.
    Render {
        /// Trial id, e.g. olg:4.
        #[arg(long)]
        trial: TrialId,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 640)]
        width: u32,
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Greenhouse seed (the preset's sim.greenhouse_seed).
        #[arg(long, default_value_t = SimConfig::default().greenhouse_seed)]
        seed: u64,
    },
}

pub fn run(args: &SimArgs) -> Result<()> {
    match &args.command {
        SimCommand::Scenes { setting, seed } => {
            for index in 0..setting_len(*setting) {
                let b = benchmark_trial(
                    TrialId {
                        setting: *setting,
                        index,
                    },
                    *seed,
                )?;
                let note = match (b.redraws, b.bottleneck) {
                    (_, None) => " | no bottleneck pose".to_string(),
                    (0, _) => String::new(),
                    (n, _) => format!(" | redrawn {n}×"),
                };
                println!("{}  {}{note}", b.trial.id, b.trial.description());
            }
            Ok(())
        }
        SimCommand::Render {
            trial: id,
            out,
            width,
            height,
            seed,
        } => render_trial(*id, out, *width, *height, *seed),
    }
}

fn render_trial(id: TrialId, out: &Path, width: u32, height: u32, seed: u64) -> Result<()> {
    anyhow::ensure!(
        (8..=4096).contains(&width) && (8..=4096).contains(&height),
        "--width/--height must lie in 8..=4096, got {width}×{height}"
    );
    let t = benchmark_trial(id, seed)?.trial;
    let scene = t.scene();
    let cfg = SimConfig::default();
    let arm = Sawyer::new();
    let world = World::new(scene.clone());
    let intr = Intrinsics::d455_at(width, height);
    let sensor = DepthSensor::from_config(&cfg);
    let frame = render::render(
        &world,
        &arm.camera_pose(&arm.home()),
        &intr,
        &sensor,
        t.spec.scene_seed,
    );

    let tob = build_tob(&frame.seg, &frame.depth, &TobParams::default())?;
    let panel = viz::tob_panel(&frame.rgb, &frame.seg, &tob, frame.target_box.as_ref());
    save_png(&frame.rgb, &out.join("rgb.png"))?;
    save_png(&frame.depth, &out.join("depth.png"))?;
    save_png(
        &viz::depth_color(&frame.depth, 2000.0),
        &out.join("depth_color.png"),
    )?;
    save_png(&frame.seg, &out.join("seg.png"))?;
    save_png(&panel, &out.join("tob.png"))?;
    save_png(&layout_image(&scene, &arm), &out.join("layout.png"))?;
    write_atomic(&out.join("scene.json"), scene.to_json()?.as_bytes())?;
    write_detections(out, &frame.rgb, &frame.depth, &frame.seg)?;
    println!(
        "{id}: wrote rgb, depth, depth_color, seg, tob, layout (.png), scene.json and the ground-truth det.json to {} ({})",
        out.display(),
        t.description()
    );
    Ok(())
}

/// Ground-truth detections in `obstadiff tob`'s format: `det.json` with the target box and
/// one obstacle region whose mask is `obstacles.png`, so every render is a `tob` input.
fn write_detections(
    out: &Path,
    rgb: &RgbImage,
    depth: &obstadiff_core::DepthImage,
    seg: &obstadiff_core::IndexMap,
) -> Result<()> {
    let obs = Observation {
        rgb: rgb.clone(),
        depth: depth.clone(),
        seg: Some(seg.clone()),
        target_box: None,
        ee_pose: obstadiff_core::Pose::IDENTITY,
        joints: Vec::new(),
        time: 0.0,
    };
    let dets = SimDetector::new(DetectorConfig::perfect(), false, 0)?.detect(&obs)?;
    let mut file = DetectionsFile {
        target: dets.target.map(|t| DetectionEntry {
            bbox: t.bbox,
            mask: None,
            score: None,
        }),
        obstacles: Vec::new(),
    };
    if let Some(o) = dets.obstacles.first()
        && let Some(mask) = &o.mask
    {
        save_png(mask, &out.join("obstacles.png"))?;
        file.obstacles.push(DetectionEntry {
            bbox: o.bbox,
            mask: Some("obstacles.png".into()),
            score: None,
        });
    }
    write_atomic(
        &out.join("det.json"),
        serde_json::to_string_pretty(&file)?.as_bytes(),
    )?;
    Ok(())
}

/// Top view: bench, plant footprints by kind, the target region, the fruit and the arm at
/// home (base → joints → tip). Image up = world +x (away from the robot), right = −y.
fn layout_image(scene: &Scene, arm: &Sawyer) -> RgbImage {
    const PX_PER_M: f64 = 250.0;
    let (w, h) = (500u32, 480u32);
    let to_px = |x: f64, y: f64| {
        (
            (f64::from(w) / 2.0 - y * PX_PER_M),
            (f64::from(h) - 40.0 - x * PX_PER_M),
        )
    };
    let mut img = RgbImage::from_pixel(w, h, Rgb([250, 250, 247]));
    let rect = |img: &mut RgbImage, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb<u8>, fill: bool| {
        let (u0, v0) = to_px(x1, y1);
        let (u1, v1) = to_px(x0, y0);
        for v in v0.max(0.0) as u32..(v1.min(f64::from(h))) as u32 {
            for u in u0.max(0.0) as u32..(u1.min(f64::from(w))) as u32 {
                let edge = v as f64 - v0 < 1.5
                    || v1 - (v as f64) < 1.5
                    || u as f64 - u0 < 1.5
                    || u1 - (u as f64) < 1.5;
                if fill || edge {
                    img.put_pixel(u, v, c);
                }
            }
        }
    };
    let disc = |img: &mut RgbImage, x: f64, y: f64, r: f64, c: Rgb<u8>| {
        let (cu, cv) = to_px(x, y);
        let rp = r * PX_PER_M;
        for v in (cv - rp).max(0.0) as u32..((cv + rp + 1.0).min(f64::from(h))) as u32 {
            for u in (cu - rp).max(0.0) as u32..((cu + rp + 1.0).min(f64::from(w))) as u32 {
                let (du, dv) = (u as f64 + 0.5 - cu, v as f64 + 0.5 - cv);
                if du * du + dv * dv <= rp * rp {
                    img.put_pixel(u, v, c);
                }
            }
        }
    };
    let line = |img: &mut RgbImage, a: (f64, f64), b: (f64, f64), c: Rgb<u8>| {
        let (ua, va) = to_px(a.0, a.1);
        let (ub, vb) = to_px(b.0, b.1);
        let n = ((ub - ua).abs().max((vb - va).abs()) as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (u, v) = (ua + (ub - ua) * t, va + (vb - va) * t);
            for (du, dv) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                let (pu, pv) = (u + du - 0.5, v + dv - 0.5);
                if pu >= 0.0 && pv >= 0.0 && (pu as u32) < w && (pv as u32) < h {
                    img.put_pixel(pu as u32, pv as u32, c);
                }
            }
        }
    };
    rect(&mut img, 0.5, -0.9, 1.5, 0.9, Rgb([205, 205, 210]), true);
    for o in &scene.objects {
        let [x, y] = o.position;
        let c = match o.kind {
            ObjectKind::TargetPlant => Rgb([150, 60, 40]),
            ObjectKind::Obstacle(_) => Rgb([40, 170, 60]),
            ObjectKind::BackgroundPlant(_) => Rgb([150, 185, 150]),
            ObjectKind::Support => Rgb([90, 90, 100]),
            ObjectKind::Bench | ObjectKind::Wire | ObjectKind::Wall => continue,
        };
        disc(&mut img, x, y, o.radius.max(0.02), c);
    }
    let (lo, hi) = TARGET_REGION;
    rect(
        &mut img,
        lo[0],
        lo[1],
        hi[0],
        hi[1],
        Rgb([230, 40, 190]),
        false,
    );
    let f = scene.fruit.pose.position;
    disc(
        &mut img,
        f.x,
        f.y,
        scene.fruit.radii[0],
        Rgb([235, 40, 190]),
    );
    // The robot: base and the arm's joint chain at home, seen from above.
    disc(&mut img, 0.0, 0.0, 0.1, Rgb([200, 40, 40]));
    let frames = arm.fk(&arm.home());
    let mut prev = (0.0, 0.0);
    for p in frames
        .joint_origin
        .iter()
        .chain([frames.tip.translation.vector].iter())
    {
        line(&mut img, prev, (p.x, p.y), Rgb([180, 20, 20]));
        prev = (p.x, p.y);
    }
    disc(&mut img, prev.0, prev.1, 0.012, Rgb([20, 20, 20]));
    img
}
