//! `obstadiff bench policy`: how fast the diffusion policy runs on this machine — one DDIM
//! step and one full re-plan at batch 1, training samples per second, parameter counts.

use anyhow::{Context, Result};
use obstadiff_policy::speed::measure;

/// What to benchmark.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum BenchTarget {
    /// The ObstaDiff diffusion policy (encoder + U-Net + DDIM).
    Policy,
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// What to benchmark.
    #[arg(value_enum)]
    pub target: BenchTarget,
    /// Preset whose `[policy]` and `[train]` settings are timed: quick, paper or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// DDIM steps per re-plan (default: the preset's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Override a preset key, e.g. `--set policy.down_dims=[32,64,128]`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let BenchTarget::Policy = args.target;
    let config = crate::config::Config::load(&args.preset, &args.overrides)?;
    let (mut policy, train) = (config.policy, config.train);
    if let Some(steps) = args.steps {
        policy.num_inference_steps = steps;
    }
    // The paper preset's re-plans take seconds: time fewer of them.
    let (step_reps, replans, train_steps) = if args.preset == "paper" {
        (5, 1, 1)
    } else {
        (30, 5, 3)
    };
    let r = measure(&policy, &train, step_reps, replans, train_steps)
        .with_context(|| format!("benchmarking the {} preset", args.preset))?;
    if args.json {
        let mut v = serde_json::to_value(&r)?;
        if let Some(obj) = v.as_object_mut() {
            obj.insert("preset".into(), args.preset.clone().into());
        }
        println!("{}", serde_json::to_string(&v)?);
    } else {
        println!(
            "policy bench, preset {} ({} threads)",
            args.preset, r.threads
        );
        println!(
            "  U-Net down_dims {:?}, obs {}×{}, {} / {} parameters (U-Net / encoder)",
            r.down_dims, r.obs_hw[0], r.obs_hw[1], r.unet_params, r.encoder_params
        );
        let weights = format!("{:?}", r.inference_weights).to_lowercase();
        println!("  U-Net conv weights:               {weights:>9}");
        println!("  one DDIM step (batch 1):          {:>9.2} ms", r.step_ms);
        println!(
            "  one re-plan, {:>3} steps (batch 1): {:>9.1} ms",
            r.ddim_steps, r.replan_ms
        );
        println!(
            "  training (batch {}, {}): {:>12.1} samples/s",
            train.batch_size, r.train_device, r.train_samples_per_s
        );
    }
    Ok(())
}
