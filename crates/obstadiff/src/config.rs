//! The resolved configuration of a run: a preset (`configs/*.toml`, built into the
//! binary, or any TOML file) with `--set key=value` overrides applied. A run directory
//! stores it as `config.toml`, so every result traces back to the settings that made it.

use std::path::Path;

use anyhow::ensure;
use anyhow::{Context, Result};
use obstadiff_core::switching::ReplayMode;
use obstadiff_core::{SwitchParams, TargetStateParams, TobParams};
use obstadiff_policy::act::{ActConfig, ActTrainConfig};
use obstadiff_policy::{PolicyConfig, TrainConfig};
use obstadiff_sim::SimConfig;
use obstadiff_sim::detector::DetectorConfig;
use serde::{Deserialize, Serialize};

const QUICK: &str = include_str!("../../../configs/quick.toml");
const PAPER: &str = include_str!("../../../configs/paper.toml");

/// Every section of a preset. Unknown keys are errors, so a typo never passes silently.
/// `Default` is each section's defaults (what a preset leaves unset).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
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
    #[serde(default)]
    pub sim: SimConfig,
    #[serde(default)]
    pub detector: DetectorConfig,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub train: TrainConfig,
    /// The ACT baselines' network; `obs_height/obs_width` follow `[tob]` like `[policy]`'s.
    #[serde(default)]
    pub act: ActConfig,
    #[serde(default)]
    pub act_train: ActTrainConfig,
    #[serde(default)]
    pub eval: EvalConfig,
    #[serde(default)]
    pub collect: CollectConfig,
}

/// What `obstadiff collect` records (§4.1: 3 configurations × 30 poses, 26 replays).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CollectConfig {
    /// Obstacle configurations (at most the simulator's 3).
    pub n_configs: usize,
    /// Target poses per configuration (at most 30).
    pub poses_per_config: usize,
    /// Demonstrations per training scene: the first on the scene's own target pose, each
    /// further one on a redrawn target pose in the same obstacle layout (new fruit position,
    /// target-plant leaves and light). 1 = the paper's 90 demonstrations.
    pub draws_per_scene: usize,
    /// Interaction trajectories of the replay library.
    pub n_replay: usize,
    /// Seed of the demonstrator (paths, speed profiles, tremor, perturbations).
    pub seed: u64,
    /// Record at 640×480 instead of the preset's `sim` image size.
    pub full_resolution: bool,
    /// Planning + execution attempts per demonstration before the collection fails.
    pub max_attempts: usize,
    /// Plans per attempt, the shortest executed: two demonstrations of one scene then take
    /// closer routes (the planner is randomised). 1 = the first plan found.
    pub plans_per_demo: usize,
    /// Noise injection (DART): the largest offset per axis, metres, and rotation about
    /// each axis, radians, of a slow disturbance of the executed alignment commands; the
    /// recorded actions stay the planned ones, so the demonstrations show how to get back
    /// onto the path. 0 = clean demonstrations.
    pub disturbance_m: f64,
    pub disturbance_rad: f64,
    /// Clearance, metres, the alignment paths keep from every obstacle while the tool is
    /// more than 10 cm from the bottleneck pose (`PlannerParams::wide_margin`; the plan
    /// falls back to the planner's 12 mm where no path keeps it). 0.012 = 12 mm throughout.
    pub clearance_m: f64,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            n_configs: 3,
            poses_per_config: 30,
            draws_per_scene: 1,
            n_replay: 26,
            seed: 0,
            full_resolution: false,
            max_attempts: 6,
            plans_per_demo: 1,
            disturbance_m: 0.0,
            disturbance_rad: 0.0,
            clearance_m: 0.012,
        }
    }
}

/// The closed loop at evaluation.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// `false` = the no-switch ablation: the alignment policy runs alone.
    pub switching: bool,
    /// Replay the interaction relative to the pose at the switch, or as recorded.
    pub replay_mode: ReplayMode,
    /// Seed of the simulated detector's errors (mixed with each trial's id).
    pub seed: u64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            switching: true,
            replay_mode: ReplayMode::Relative,
            seed: 0,
        }
    }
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
        let mut doc = obstadiff_core::config::resolve_table(&text, &origin, overrides)?;
        derive_keys(&mut doc).with_context(|| origin.clone())?;
        let cfg: Config = obstadiff_core::config::deserialize(doc, &origin)?;
        cfg.validate().with_context(|| origin.clone())?;
        Ok(cfg)
    }

    /// Cross-section checks that no single section can make.
    fn validate(&self) -> Result<()> {
        self.sim.validate()?;
        self.detector.validate()?;
        self.policy.validate()?;
        self.train.validate()?;
        self.act.validate()?;
        self.act_train.validate()?;
        // Before anything runs, so a bad padding does not surface after a collection.
        obstadiff_policy::train::training_windows(&self.policy, &self.train)?;
        let c = &self.collect;
        ensure!(
            (1..=obstadiff_sim::trials::TRAIN_CONFIGS).contains(&c.n_configs)
                && (1..=obstadiff_sim::trials::TRAIN_POSES_PER_CONFIG)
                    .contains(&c.poses_per_config)
                && c.max_attempts >= 1
                && (1..=10).contains(&c.draws_per_scene)
                && (1..=32).contains(&c.plans_per_demo)
                && (0.0..=0.1).contains(&c.disturbance_m)
                && (0.0..=0.5).contains(&c.disturbance_rad)
                && (0.012..=0.1).contains(&c.clearance_m),
            "collect.n_configs must be 1..={}, collect.poses_per_config 1..={}, collect.max_attempts ≥ 1, collect.draws_per_scene 1..=10, collect.plans_per_demo 1..=32, \
             collect.disturbance_m 0..=0.1, collect.disturbance_rad 0..=0.5, collect.clearance_m 0.012..=0.1",
            obstadiff_sim::trials::TRAIN_CONFIGS,
            obstadiff_sim::trials::TRAIN_POSES_PER_CONFIG
        );
        Ok(())
    }

    /// Writes the resolved config, atomically.
    pub fn save(&self, path: &Path) -> Result<()> {
        let text = toml::to_string_pretty(self).context("serialising the config")?;
        obstadiff_core::config::write_atomic(path, text.as_bytes())?;
        Ok(())
    }
}

/// Keys that follow another key, `(section, key, from section, from key)`: the policy and
/// ACT read the TOB tensor, and the switching rule normalises pixel errors by the camera
/// image size. Presets do not write them.
const DERIVED: [(&str, &str, &str, &str); 6] = [
    ("policy", "obs_height", "tob", "height"),
    ("policy", "obs_width", "tob", "width"),
    ("act", "obs_height", "tob", "height"),
    ("act", "obs_width", "tob", "width"),
    ("switch", "image_width", "sim", "image_width"),
    ("switch", "image_height", "sim", "image_height"),
];

/// Fills every [`DERIVED`] key from its source (the source's default where it is unset).
/// A derived key may be written (a saved run config holds them all) only with the value it
/// follows.
fn derive_keys(doc: &mut toml::Table) -> Result<()> {
    let defaults = toml::Table::try_from(Config::default()).context("serialising the defaults")?;
    for (section, key, from_section, from_key) in DERIVED {
        let lookup = |t: &toml::Table| t.get(from_section)?.get(from_key).cloned();
        let source = lookup(doc)
            .or_else(|| lookup(&defaults))
            .and_then(|v| number(&v))
            .with_context(|| format!("{from_section}.{from_key} must be a number"))?;
        let table = doc
            .entry(section)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .with_context(|| format!("[{section}] must be a table"))?;
        if let Some(given) = table.get(key) {
            ensure!(
                number(given) == Some(source),
                "{section}.{key} follows {from_section}.{from_key} ({source}): set {from_section}.{from_key} instead"
            );
        }
        let value = match defaults.get(section).and_then(|t| t.get(key)) {
            Some(toml::Value::Float(_)) => toml::Value::Float(source),
            _ => toml::Value::Integer(source as i64),
        };
        table.insert(key.to_string(), value);
    }
    Ok(())
}

fn number(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(f) => Some(*f),
        _ => None,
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
        assert_eq!((p.policy.obs_height, p.policy.obs_width), (240, 160));
        assert!(Config::load("quick", &["tob.widht=3".into()]).is_err());
        let e = Config::load("quick", &["policy.obs_width=80".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("set tob.width instead"), "{e:#}");
        assert_eq!(q.act.obs_width, q.tob.width as usize);
        assert!(Config::load("/nonexistent.toml", &[]).is_err());
        // Quick: horizon 16, two observed frames, so at most 14 frames of end padding.
        assert!(Config::load("quick", &["train.pad_after=14".into()]).is_ok());
        let e = Config::load("quick", &["train.pad_after=15".into()]).unwrap_err();
        assert!(format!("{e:#}").contains("train.pad_after"), "{e:#}");
        // The switch normalises by the camera image, whatever size it is given.
        let c = Config::load("quick", &["sim.image_width=320".into()]).unwrap();
        assert_eq!(c.switch.image_width, 320.0);
        assert_eq!(q.switch.image_height, f64::from(q.sim.image_height));
        let e = Config::load("quick", &["switch.image_width=320".into()]).unwrap_err();
        assert!(
            format!("{e:#}").contains("set sim.image_width instead"),
            "{e:#}"
        );
    }

    #[test]
    fn saved_config_loads_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("config.toml");
        // A saved config holds the derived keys too; they load back as they were.
        let c = Config::load("quick", &["switch.eps_uv=0.1".into()]).unwrap();
        c.save(&p).unwrap();
        let back = Config::load(p.to_str().unwrap(), &[]).unwrap();
        assert_eq!(back.switch.eps_uv, 0.1);
        assert_eq!(back.switch.image_width, c.switch.image_width);
        assert_eq!(back.policy.obs_height, c.policy.obs_height);
    }
}
