//! A run directory: what `train` leaves and `eval` reads.
//!
//! ```text
//! runs/NAME/config.toml          the resolved config (every section)
//! runs/NAME/run.json             method and dataset of the run
//! runs/NAME/checkpoints/         best/last .safetensors, train_log.csv, loss.png, resume.bin
//! ```

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use obstadiff_policy::EncoderKind;
use obstadiff_policy::resnet::ImageInput;
use obstadiff_policy::train::EpochLog;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::files::write_text;

/// The learned alignment policies of Table 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    Obstadiff,
    DpRgb,
    DpRgbd,
    DpTob,
    ActRgb,
    ActTob,
}

/// How a method is trained and run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// An observation encoder conditioning the 1-D U-Net, DDIM sampling.
    Diffusion,
    /// ACT's CVAE transformer.
    Act,
}

impl Method {
    pub fn family(&self) -> Family {
        match self {
            Method::ActRgb | Method::ActTob => Family::Act,
            _ => Family::Diffusion,
        }
    }

    /// The image the method sees per frame (§4.1 "Baselines").
    pub fn image_input(&self) -> ImageInput {
        match self {
            Method::DpRgb | Method::ActRgb => ImageInput::Rgb,
            Method::DpRgbd => ImageInput::Rgbd,
            Method::Obstadiff | Method::DpTob | Method::ActTob => ImageInput::Tob,
        }
    }

    /// The diffusion policy's observation encoder: ObstaDiff's structured encoder, or DP's
    /// ResNet-18 for the DP baselines.
    pub fn encoder(&self) -> EncoderKind {
        match self {
            Method::DpRgb | Method::DpRgbd | Method::DpTob => EncoderKind::Resnet18,
            _ => EncoderKind::Structured,
        }
    }

    /// The run's config: the preset with this method's input and encoder written into it, so
    /// that the saved `config.toml` says what the run saw (ACT runs leave `[policy]` as the
    /// preset has it: they do not read it). The DP baselines train with the
    /// paper's batch sizes (§4.1: 16 for DP(RGB) and DP(RGB-D), 32 for DP(TOB)), which
    /// replace `train.batch_size`; ObstaDiff keeps the preset's.
    pub fn configure(&self, cfg: &Config) -> Config {
        let mut cfg = cfg.clone();
        cfg.act.image_input = self.image_input();
        if self.family() == Family::Diffusion {
            cfg.policy.encoder = self.encoder();
            cfg.policy.image_input = self.image_input();
        }
        match self {
            Method::DpRgb | Method::DpRgbd => cfg.train.batch_size = 16,
            Method::DpTob => cfg.train.batch_size = 32,
            _ => {}
        }
        cfg
    }

    pub fn name(&self) -> &'static str {
        match self {
            Method::Obstadiff => "obstadiff",
            Method::DpRgb => "dp-rgb",
            Method::DpRgbd => "dp-rgbd",
            Method::DpTob => "dp-tob",
            Method::ActRgb => "act-rgb",
            Method::ActTob => "act-tob",
        }
    }
}

/// `run.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunInfo {
    pub method: Method,
    /// The demonstrations the run was trained on (absolute path).
    pub data: PathBuf,
}

pub struct RunDir {
    pub root: PathBuf,
}

impl RunDir {
    pub fn new(root: &Path) -> Self {
        Self {
            root: root.to_path_buf(),
        }
    }

    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The lowest-validation-loss checkpoint (EMA weights).
    pub fn best_checkpoint(&self) -> PathBuf {
        self.checkpoints().join("best.safetensors")
    }

    /// The per-epoch losses in `checkpoints/train_log.csv`, by the columns of its header.
    pub fn train_log(&self) -> Result<Vec<EpochLog>> {
        let path = self.checkpoints().join("train_log.csv");
        let mut reader = csv::Reader::from_path(&path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let header = reader
            .headers()
            .with_context(|| format!("{}: no header", path.display()))?
            .clone();
        let col = |name: &str| {
            header
                .iter()
                .position(|h| h == name)
                .with_context(|| format!("{}: no column {name}", path.display()))
        };
        let (epoch, step, train) = (col("epoch")?, col("step")?, col("train_loss")?);
        let (val, lr, rate) = (col("val_loss")?, col("lr")?, col("samples_per_s")?);
        reader
            .records()
            .enumerate()
            .map(|(i, record)| {
                let bad = || format!("{}: line {}", path.display(), i + 2);
                let cells = record.with_context(bad)?;
                let num = |c: usize| -> Result<f64> {
                    cells.get(c).and_then(|v| v.parse().ok()).with_context(bad)
                };
                Ok(EpochLog {
                    epoch: num(epoch)? as usize,
                    step: num(step)? as usize,
                    train_loss: num(train)?,
                    val_loss: cells
                        .get(val)
                        .filter(|v| !v.is_empty())
                        .map(|v| v.parse().with_context(bad))
                        .transpose()?,
                    lr: num(lr)?,
                    samples_per_s: num(rate)?,
                })
            })
            .collect()
    }

    pub fn info(&self) -> Result<RunInfo> {
        let path = self.root.join("run.json");
        let text = std::fs::read_to_string(&path).with_context(|| {
            format!(
                "{}: not a run directory (made by `obstadiff train`)",
                path.display()
            )
        })?;
        serde_json::from_str(&text).with_context(|| format!("{}: not a run.json", path.display()))
    }

    pub fn save_info(&self, info: &RunInfo) -> Result<()> {
        write_text(
            &self.root.join("run.json"),
            &serde_json::to_string_pretty(info)?,
        )
    }
}
