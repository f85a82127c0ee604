//! The resolved configuration of a run: a preset (`configs/*.toml`, built into the
//! binary, or any TOML file) with `--set key=value` overrides applied. A run directory
//! stores it as `config.toml`, so every result traces back to the settings that made it.

use std::path::Path;

use anyhow::{Context, Result};
use obstadiff_core::{SwitchParams, TargetStateParams, TobParams};
use serde::{Deserialize, Serialize};

const QUICK: &str = include_str!("../../../configs/quick.toml");
const PAPER: &str = include_str!("../../../configs/paper.toml");

/// Every section of a preset. Unknown keys are errors, so a typo never passes silently.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Name of the preset this config started from.
    pub preset: String,
    #[serde(default)]
    pub tob: TobParams,
    #[serde(default)]
    pub target_state: TargetStateParams,
    #[serde(default)]
    pub switch: SwitchParams,
    #[serde(default)]
    pub depth: DepthConfig,
}

/// Depth preprocessing before the TOB observation is built.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthConfig {
    /// Frames an invalid pixel may keep its last valid depth (temporal hole filling).
    pub hole_fill_max_age: u32,
}

impl Default for DepthConfig {
    fn default() -> Self {
        Self {
            hole_fill_max_age: 3,
        }
    }
}

impl Config {
    /// `quick`, `paper`, or the path of a TOML file; then the overrides.
    pub fn load(preset: &str, overrides: &[String]) -> Result<Self> {
        let (text, origin) = match preset {
            "quick" => (QUICK.to_string(), "preset quick".to_string()),
            "paper" => (PAPER.to_string(), "preset paper".to_string()),
            path => (
                std::fs::read_to_string(path).with_context(|| {
                    format!("{path}: cannot read preset (use quick, paper or a TOML file)")
                })?,
                path.to_string(),
            ),
        };
        Ok(obstadiff_core::config::resolve(&text, &origin, overrides)?)
    }

    /// Writes the resolved config, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string_pretty(self).context("serialising the config")?;
        obstadiff_core::config::write_atomic(path, text.as_bytes())?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_load_and_override() {
        let q = Config::load("quick", &[]).unwrap();
        assert_eq!(q.preset, "quick");
        let p = Config::load("paper", &["tob.width=160".into()]).unwrap();
        assert_eq!((p.tob.height, p.tob.width), (240, 160));
        assert_eq!(p.switch, SwitchParams::default());
        assert!(Config::load("quick", &["tob.widht=3".into()]).is_err());
        assert!(Config::load("/nonexistent.toml", &[]).is_err());
    }

    #[test]
    fn saved_config_loads_back() {
        let dir = std::env::temp_dir().join("obstadiff-cfg-test");
        let p = dir.join("config.toml");
        let c = Config::load("quick", &["switch.eps_uv=0.1".into()]).unwrap();
        c.save(&p).unwrap();
        let back = Config::load(p.to_str().unwrap(), &[]).unwrap();
        assert_eq!(back.switch.eps_uv, 0.1);
    }
}
