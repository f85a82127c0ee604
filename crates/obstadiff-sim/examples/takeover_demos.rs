//! DAgger-style takeover demonstrations (Ross et al. 2011; measured in
//! `docs/closed-loop-studies.md`, "Expert takeover"). For every trial of an
//! `obstadiff eval --settings train` run it re-executes the first `FRACTION` of the
//! policy's alignment commands, lets the expert take over from where they left the arm
//! (`expert::takeover_demo`) and appends the demonstration to `DATASET_DIR`, a copy of
//! the run's training dataset, with the demonstrator settings (plans per attempt,
//! disturbance, clearance) its first episode was recorded with. `--any-arrival` keeps
//! executions that arrive with joints from which the interaction approach is not free:
//! from about a third of the policy's states (27–31 of 90) that is every execution.
//!
//! Run: `cargo run --release -p obstadiff-sim --example takeover_demos -- EVAL_DIR
//! DATASET_DIR FRACTION SEED [--any-arrival]`

use std::path::Path;

use obstadiff_core::Pose;
use obstadiff_core::dataset::{DatasetHeader, DatasetWriter, Manifest};
use obstadiff_sim::expert::{DemoParams, ExpertError, PlannerParams, bottleneck, takeover_demo};
use obstadiff_sim::trials::Trial;
use obstadiff_sim::{Sawyer, SimConfig, World};
use rayon::prelude::*;
use serde_json::{Value, json};

type Res<T> = Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// A demonstrator setting of the manifest's first episode.
fn setting(m: &Manifest, key: &str) -> Res<f64> {
    m.scenes
        .first()
        .and_then(|s| s[key].as_f64())
        .ok_or_else(|| format!("the dataset's first episode records no {key}").into())
}

/// The policy's alignment commands of one logged trial, with its scene.
fn logged_alignment(path: &Path) -> Res<(Trial, Vec<Pose>)> {
    let file: Value = serde_json::from_str(&std::fs::read_to_string(path)?)?;
    let trial: Trial = serde_json::from_value(file["trial"].clone())?;
    let steps = file["log"]["steps"].as_array().ok_or("no steps")?;
    let commands = steps
        .iter()
        .take_while(|s| s["stage"] == "align")
        .map(|s| -> Res<Pose> {
            let a: Vec<f64> = serde_json::from_value(s["commanded"].clone())?;
            Ok(Pose::from_vec7(&a)?)
        })
        .collect::<Res<_>>()?;
    Ok((trial, commands))
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        return Err(
            "usage: takeover_demos EVAL_DIR DATASET_DIR FRACTION SEED [--any-arrival]".into(),
        );
    }
    let (eval, data) = (Path::new(&args[1]), Path::new(&args[2]));
    let fraction: f64 = args[3].parse()?;
    let seed: u64 = args[4].parse()?;
    let m = Manifest::load(data)?;
    let sim = SimConfig {
        image_width: m.resolution.width,
        image_height: m.resolution.height,
        ..SimConfig::default()
    };
    let p = DemoParams {
        plans_per_attempt: setting(&m, "plans_per_demo")? as usize,
        disturbance_m: setting(&m, "disturbance_m")?,
        disturbance_rad: setting(&m, "disturbance_rad")?,
        planner: PlannerParams {
            wide_margin: setting(&m, "clearance_m")?,
            ..PlannerParams::default()
        },
        require_free_arrival: !args.iter().any(|a| a == "--any-arrival"),
        ..DemoParams::default()
    };
    let mut logs: Vec<_> = std::fs::read_dir(eval.join("logs"))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    logs.sort();
    let demos: Vec<_> = logs
        .par_iter()
        .enumerate()
        .map(|(i, path)| -> Res<Option<(Value, _)>> {
            let (t, align) = logged_alignment(path)?;
            let Some(b) = bottleneck(&World::new(t.scene()), &Sawyer::new()) else {
                return Ok(None);
            };
            let k = ((align.len() as f64) * fraction).round() as usize;
            if k == 0 {
                return Ok(None);
            }
            let s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ i as u64;
            match takeover_demo(&sim, &t, &b, s, &p, &align[..k]) {
                Ok(d) => {
                    let mut scene = json!(d.info);
                    for key in [
                        "plans_per_demo",
                        "disturbance_m",
                        "disturbance_rad",
                        "clearance_m",
                    ] {
                        scene[key] = m.scenes[0][key].clone();
                    }
                    scene["target_draw"] = json!(0);
                    scene["takeover_step"] = json!(k);
                    scene["takeover_from"] = json!(path.display().to_string());
                    eprintln!(
                        "{}: takeover at {k}/{}: {} steps",
                        t.id,
                        align.len(),
                        d.frames.len()
                    );
                    Ok(Some((scene, d)))
                }
                Err(ExpertError::GaveUp { .. }) => {
                    eprintln!("{}: takeover at {k}/{}: given up", t.id, align.len());
                    Ok(None)
                }
                Err(e) => Err(e.into()),
            }
        })
        .collect::<Res<_>>()?;
    let mut writer = DatasetWriter::create_or_resume(
        data,
        DatasetHeader {
            seed: m.seed,
            preset: m.preset.clone(),
            resolution: m.resolution,
            joint_dim: m.joint_dim,
        },
    )?;
    let mut n = 0;
    for (scene, d) in demos.into_iter().flatten() {
        writer.append_episode(&d.frames, scene, d.planner)?;
        n += 1;
    }
    println!(
        "appended {n} takeover demonstrations of {} trials",
        logs.len()
    );
    Ok(())
}
