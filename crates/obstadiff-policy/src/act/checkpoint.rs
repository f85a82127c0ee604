//! ACT checkpoints: the same safetensors layout as the diffusion policies'
//! ([`crate::checkpoint`]); the header metadata holds the `[act]` (and `[act_train]`) config
//! as TOML and the normaliser as JSON, so the file alone rebuilds the policy.

use std::path::Path;

use burn::tensor::Device;

use super::config::{ActConfig, ActTrainConfig};
use super::data::ActNormalizer;
use super::model::ActModel;
use crate::Result;
use crate::checkpoint::{CheckpointKind, Meta};

/// What an ACT checkpoint's metadata holds.
pub type ActMeta = Meta<ActConfig>;

impl CheckpointKind for ActConfig {
    type Model = ActModel;
    type Train = ActTrainConfig;
    type Normalizer = ActNormalizer;
    const SECTION: &'static str = "act";
    const KEYS: [&'static str; 3] = [
        "obstadiff.act_config",
        "obstadiff.act_train_config",
        "obstadiff.act_normalizer",
    ];
    const MISSING_HINT: &'static str = " (not an ACT checkpoint)";

    fn validate_config(&self) -> Result<()> {
        self.validate()
    }

    fn validate_normalizer(normalizer: &ActNormalizer) -> Result<()> {
        normalizer.validate()
    }

    fn build(&self, _path: &Path, device: &Device) -> Result<ActModel> {
        ActModel::new(self, device)
    }
}
