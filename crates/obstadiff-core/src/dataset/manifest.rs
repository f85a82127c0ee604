//! `manifest.json`: what the dataset is, how it was made, and how much of it is committed.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// File name of the manifest in the dataset root.
pub const MANIFEST_FILE: &str = "manifest.json";
/// Version of the on-disk layout this crate writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// Image size of every frame in the dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Resolution {
    pub width: u32,
    pub height: u32,
}

/// Committed amounts; readers trust these, not the array lengths.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Counts {
    pub episodes: u64,
    pub steps: u64,
    pub replay_entries: u64,
    pub replay_steps: u64,
    /// Planner attempts that found no valid demonstration, over all episodes.
    pub planner_failures: u64,
    /// Retries with a new seed, over all episodes.
    pub planner_retries: u64,
}

/// Planner bookkeeping of one appended episode, added to the totals.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlannerCounts {
    pub failures: u64,
    pub retries: u64,
}

/// The dataset's manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format_version: u32,
    pub seed: u64,
    pub preset: String,
    pub resolution: Resolution,
    /// Joint positions recorded per step in `data/joints` (0, and the key absent from the
    /// file: none recorded, as in every dataset written before 24 Dec 2026).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub joint_dim: u32,
    pub counts: Counts,
    /// Scene configuration of each alignment episode, as the collector describes it.
    pub scenes: Vec<serde_json::Value>,
    /// Scene configuration of each replay trajectory.
    pub replay_scenes: Vec<serde_json::Value>,
}

fn is_zero(n: &u32) -> bool {
    *n == 0
}

impl Manifest {
    /// Reads and checks `dir/manifest.json`.
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let m: Manifest = serde_json::from_str(&text).map_err(|e| Error::parse(&path, e))?;
        if m.format_version != FORMAT_VERSION {
            return Err(Error::parse(
                &path,
                format!(
                    "format_version {} is not supported (this build reads {FORMAT_VERSION})",
                    m.format_version
                ),
            ));
        }
        if m.scenes.len() as u64 != m.counts.episodes
            || m.replay_scenes.len() as u64 != m.counts.replay_entries
        {
            return Err(Error::parse(
                &path,
                format!(
                    "{} scenes for {} episodes and {} replay scenes for {} replay entries",
                    m.scenes.len(),
                    m.counts.episodes,
                    m.replay_scenes.len(),
                    m.counts.replay_entries
                ),
            ));
        }
        Ok(m)
    }

    /// Writes `dir/manifest.json` atomically.
    pub fn save(&self, dir: &Path) -> Result<()> {
        let path = dir.join(MANIFEST_FILE);
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::parse(&path, e))?;
        crate::config::write_atomic(&path, text.as_bytes())
    }
}
