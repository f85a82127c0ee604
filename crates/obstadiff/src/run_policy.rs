//! The trained alignment policy of a run, whatever its method, as one type the runtime
//! drives: the diffusion policies (ObstaDiff, DP(RGB), DP(RGB-D), DP(TOB)) and ACT.

use std::path::Path;

use anyhow::Result;
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy};
use obstadiff_policy::DiffusionPolicy;
use obstadiff_policy::act::ActPolicy;

use crate::config::Config;
use crate::run_dir::{Family, Method};

// One per trial, built once: the size difference of the variants does not matter.
#[allow(clippy::large_enum_variant)]
pub enum RunPolicy {
    Diffusion(DiffusionPolicy),
    Act(ActPolicy),
}

impl RunPolicy {
    /// Loads `checkpoint` of a `method` run; a checkpoint that does not match the run's
    /// config is an error naming the differing keys.
    pub fn load(method: Method, checkpoint: &Path, cfg: &Config) -> Result<Self> {
        Ok(match method.family() {
            Family::Diffusion => {
                RunPolicy::Diffusion(DiffusionPolicy::load(checkpoint, Some(&cfg.policy))?)
            }
            Family::Act => RunPolicy::Act(ActPolicy::load(checkpoint, Some(&cfg.act))?),
        })
    }
}

impl Policy for RunPolicy {
    type Error = obstadiff_policy::Error;

    fn n_obs_steps(&self) -> usize {
        match self {
            RunPolicy::Diffusion(p) => p.n_obs_steps(),
            RunPolicy::Act(p) => p.n_obs_steps(),
        }
    }

    fn horizon(&self) -> usize {
        match self {
            RunPolicy::Diffusion(p) => p.horizon(),
            RunPolicy::Act(p) => p.horizon(),
        }
    }

    fn predict_batch(
        &mut self,
        histories: &[&ObsHistory],
    ) -> Result<Vec<ActionChunk>, Self::Error> {
        match self {
            RunPolicy::Diffusion(p) => p.predict_batch(histories),
            RunPolicy::Act(p) => p.predict_batch(histories),
        }
    }

    fn reset(&mut self) {
        match self {
            RunPolicy::Diffusion(p) => p.reset(),
            RunPolicy::Act(p) => p.reset(),
        }
    }
}
