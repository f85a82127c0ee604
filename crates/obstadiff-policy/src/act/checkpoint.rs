//! ACT checkpoints: one safetensors file with the weights; its header metadata holds the
//! `[act]` (and `[act_train]`) config as TOML and the normaliser as JSON, so the file alone
//! rebuilds the policy. Writes are atomic.

use std::path::Path;

use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use obstadiff_core::config::write_atomic;

use super::config::{ActConfig, ActTrainConfig};
use super::data::ActNormalizer;
use super::model::ActModel;
use crate::checkpoint::{safetensors_metadata, section_mismatch};
use crate::{Error, Result};

const KEY_CONFIG: &str = "obstadiff.act_config";
const KEY_TRAIN: &str = "obstadiff.act_train_config";
const KEY_NORMALIZER: &str = "obstadiff.act_normalizer";

/// What an ACT checkpoint's metadata holds.
#[derive(Clone, Debug, PartialEq)]
pub struct ActMeta {
    pub config: ActConfig,
    pub train: Option<ActTrainConfig>,
    pub normalizer: ActNormalizer,
}

fn text<T: serde::Serialize>(value: &T) -> Result<String> {
    toml::to_string(value).map_err(|e| Error::Config(e.to_string()))
}

/// Safetensors bytes of `model` with `meta` in the header.
pub fn act_checkpoint_bytes(model: &ActModel, meta: &ActMeta) -> Result<Vec<u8>> {
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata(KEY_CONFIG, text(&meta.config)?)
        .metadata(
            KEY_NORMALIZER,
            serde_json::to_string(&meta.normalizer).map_err(|e| Error::Data(e.to_string()))?,
        );
    if let Some(train) = &meta.train {
        store = store.metadata(KEY_TRAIN, text(train)?);
    }
    model
        .save_into(&mut store)
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))
}

/// Writes a checkpoint atomically.
pub fn save_act_checkpoint(path: &Path, model: &ActModel, meta: &ActMeta) -> Result<()> {
    write_atomic(path, &act_checkpoint_bytes(model, meta)?)?;
    Ok(())
}

/// The `__metadata__` of safetensors `bytes`.
fn read_meta(path: &Path, bytes: &[u8]) -> Result<ActMeta> {
    let bad = |m: String| Error::checkpoint(path, m);
    let meta = safetensors_metadata(path, bytes)?;
    let get = |key: &str| {
        meta.get(key)
            .and_then(|v| v.as_str())
            .ok_or_else(|| bad(format!("metadata lacks {key} (not an ACT checkpoint)")))
    };
    let config: ActConfig =
        toml::from_str(get(KEY_CONFIG)?).map_err(|e| bad(format!("{KEY_CONFIG}: {e}")))?;
    let train = match get(KEY_TRAIN) {
        Ok(t) => Some(toml::from_str(t).map_err(|e| bad(format!("{KEY_TRAIN}: {e}")))?),
        Err(_) => None,
    };
    let normalizer: ActNormalizer = serde_json::from_str(get(KEY_NORMALIZER)?)
        .map_err(|e| bad(format!("{KEY_NORMALIZER}: {e}")))?;
    normalizer.validate().map_err(|e| bad(e.to_string()))?;
    Ok(ActMeta {
        config,
        train,
        normalizer,
    })
}

/// The keys of two ACT configs that differ, as `key: checkpoint A, config B`.
pub fn act_config_mismatch(stored: &ActConfig, expected: &ActConfig) -> Option<String> {
    section_mismatch("act", stored, expected)
}

/// A model built from the checkpoint's own config, after checking it against `expected`.
pub fn act_model_from_bytes(
    path: &Path,
    bytes: Vec<u8>,
    expected: Option<&ActConfig>,
    device: &Device,
) -> Result<(ActModel, ActMeta)> {
    let meta = read_meta(path, &bytes)?;
    if let Some(expected) = expected
        && let Some(mismatch) = act_config_mismatch(&meta.config, expected)
    {
        return Err(Error::ConfigMismatch {
            path: path.to_path_buf(),
            mismatch,
        });
    }
    let mut model = ActModel::new(&meta.config, device)?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = model
        .load_from(&mut store)
        .map_err(|e| Error::checkpoint(path, format!("weights do not fit the model: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() {
        return Err(Error::checkpoint(
            path,
            format!(
                "weights do not fit the model: {} errors, missing {:?}",
                result.errors.len(),
                result.missing.iter().map(|m| &m.0).collect::<Vec<_>>()
            ),
        ));
    }
    Ok((model.valid(), meta))
}

/// Reads an ACT checkpoint file; see [`act_model_from_bytes`].
pub fn load_act_checkpoint(
    path: &Path,
    expected: Option<&ActConfig>,
    device: &Device,
) -> Result<(ActModel, ActMeta)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    act_model_from_bytes(path, bytes, expected, device)
}
