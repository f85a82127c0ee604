//! `obstadiff tob`: one RGB-D frame and its detections → the TOB observation, the target
//! state and the Fig. 6 panel.

use std::path::PathBuf;

use anyhow::{Result, ensure};
use obstadiff_core::detection::Detections;
use obstadiff_core::frame::{check_same_size, read_depth, read_rgb};
use obstadiff_core::{build_tob, labelled_target_state};
use serde_json::json;

use crate::config::Config;
use crate::files::{save_png, write_npy_f32, write_text};
use crate::viz;

#[derive(Debug, clap::Args)]
pub struct TobArgs {
    /// Colour image (PNG).
    #[arg(long)]
    pub rgb: PathBuf,
    /// Depth aligned to the colour image: 16-bit PNG, millimetres, 0 = invalid.
    #[arg(long)]
    pub depth: PathBuf,
    /// Detections JSON: {"target": {"box": [x1,y1,x2,y2]}, "obstacles": [{"box": [...], "mask": "m.png"}]}.
    #[arg(long)]
    pub detections: PathBuf,
    /// Output folder for tob.npy, target_state.json, tob.png and seg.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Preset (quick, paper or a TOML file) giving the TOB resolution and depth scale.
    #[arg(long, default_value = "paper")]
    pub preset: String,
    /// Overrides, e.g. --set tob.height=120.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &TobArgs) -> Result<()> {
    let cfg = Config::load(&args.preset, &args.overrides)?;
    let rgb = read_rgb(&args.rgb)?;
    let depth = read_depth(&args.depth)?;
    ensure!(
        rgb.width() > 0 && rgb.height() > 0,
        "{}: image is empty",
        args.rgb.display()
    );
    check_same_size(
        &format!(
            "depth {} (must be aligned to the colour image)",
            args.depth.display()
        ),
        depth.dimensions(),
        rgb.dimensions(),
    )?;
    let dets = Detections::load_json(&args.detections, rgb.width(), rgb.height())?;
    let seg = dets.index_map(rgb.width(), rgb.height())?;
    let tob = build_tob(&seg, &depth, &cfg.tob)?;
    let target_box = dets.target.as_ref().map(|t| t.bbox);
    let g = labelled_target_state(&depth, target_box.as_ref(), Some(&seg), &cfg.target_state)?;

    let out = &args.out;
    write_npy_f32(&out.join("tob.npy"), &tob.shape(), &tob.data)?;
    let state = json!({
        "target_box": target_box.map(|b| b.to_array()),
        "target_state": g,
        "crop_fraction": cfg.target_state.crop_fraction,
        "percentile": cfg.target_state.percentile,
    });
    write_text(
        &out.join("target_state.json"),
        &serde_json::to_string_pretty(&state)?,
    )?;
    save_png(
        &viz::tob_panel(&rgb, &seg, &tob, target_box.as_ref()),
        &out.join("tob.png"),
    )?;
    save_png(&seg, &out.join("seg.png"))?;

    println!(
        "TOB {}×{}×{} → {}",
        tob.shape()[0],
        tob.shape()[1],
        tob.shape()[2],
        out.join("tob.npy").display()
    );
    match g {
        Some(g) => println!(
            "target state: u = {:.1} px, v = {:.1} px, d = {:.1} mm",
            g.u, g.v, g.d
        ),
        None if target_box.is_none() => println!("target state: none (no target detected)"),
        None => println!("target state: none (no valid depth inside the target crop)"),
    }
    println!(
        "panel: {} (RGB + box | index map | background / obstacle | target | depth)",
        out.join("tob.png").display()
    );
    Ok(())
}
