//! Checkpoints: one safetensors file with the EMA weights, whose header metadata holds the
//! resolved `[policy]` (and `[train]`) config as TOML and the normaliser statistics as JSON,
//! so the file alone rebuilds the policy and stays loadable by any safetensors reader.
//! Writes are atomic (temporary file + rename).
//!
//! Tensor names are burn's module paths (`unet.down.0.res1.block1.conv.weight`), written
//! without the encoder enum's variant (`encoder.masks…`, `encoder.backbone…`), so ObstaDiff
//! checkpoints from before the [`ObsEncoder`](crate::resnet::ObsEncoder) seam load; Linear
//! weights are stored `[in, out]` as burn holds them (PyTorch's `nn.Linear` is `[out, in]`).

use std::path::Path;

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use obstadiff_core::config::write_atomic;

use crate::config::{PolicyConfig, TrainConfig};
use crate::model::DiffusionModel;
use crate::normalizer::Normalizer;
use crate::{Error, Result};

const KEY_POLICY: &str = "obstadiff.policy_config";
const KEY_TRAIN: &str = "obstadiff.train_config";
const KEY_NORMALIZER: &str = "obstadiff.normalizer";

/// What a checkpoint's metadata holds.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointMeta {
    pub policy: PolicyConfig,
    pub train: Option<TrainConfig>,
    pub normalizer: Normalizer,
}

/// Safetensors bytes of `model` with the metadata in the header.
pub fn checkpoint_bytes(model: &DiffusionModel, meta: &CheckpointMeta) -> Result<Vec<u8>> {
    let mut store = SafetensorsStore::from_bytes(None)
        .skip_enum_variants(true)
        .metadata(KEY_POLICY, to_toml(&meta.policy)?)
        .metadata(
            KEY_NORMALIZER,
            serde_json::to_string(&meta.normalizer).map_err(|e| Error::Data(e.to_string()))?,
        );
    if let Some(train) = &meta.train {
        store = store.metadata(KEY_TRAIN, to_toml(train)?);
    }
    model
        .save_into(&mut store)
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))?;
    store
        .get_bytes()
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))
}

fn to_toml<T: serde::Serialize>(value: &T) -> Result<String> {
    toml::to_string(value).map_err(|e| Error::Config(e.to_string()))
}

/// Writes a checkpoint atomically.
pub fn save_checkpoint(path: &Path, model: &DiffusionModel, meta: &CheckpointMeta) -> Result<()> {
    let bytes = checkpoint_bytes(model, meta)?;
    write_atomic(path, &bytes)?;
    Ok(())
}

/// The JSON header's `__metadata__` of safetensors `bytes` (both kinds of checkpoint).
pub(crate) fn safetensors_metadata(
    path: &Path,
    bytes: &[u8],
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let bad = |m: String| Error::checkpoint(path, m);
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or_else(|| bad("shorter than a safetensors header".into()))?;
    let header = bytes
        .get(8..8usize.saturating_add(n))
        .ok_or_else(|| bad(format!("header of {n} bytes is truncated")))?;
    let mut header: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| bad(format!("header is not JSON: {e}")))?;
    match header.get_mut("__metadata__").map(serde_json::Value::take) {
        Some(serde_json::Value::Object(meta)) => Ok(meta),
        _ => Err(bad("no __metadata__ (not an obstadiff checkpoint)".into())),
    }
}

/// Parses the metadata of safetensors `bytes` (the JSON header's `__metadata__`).
pub fn read_meta(path: &Path, bytes: &[u8]) -> Result<CheckpointMeta> {
    let bad = |m: String| Error::checkpoint(path, m);
    let meta = safetensors_metadata(path, bytes)?;
    let get = |key: &str| meta.get(key).and_then(|v| v.as_str());
    let policy_text = get(KEY_POLICY).ok_or_else(|| bad(format!("metadata lacks {KEY_POLICY}")))?;
    let policy: PolicyConfig =
        toml::from_str(policy_text).map_err(|e| bad(format!("{KEY_POLICY}: {e}")))?;
    let train = match get(KEY_TRAIN) {
        Some(t) => Some(toml::from_str(t).map_err(|e| bad(format!("{KEY_TRAIN}: {e}")))?),
        None => None,
    };
    let norm_text =
        get(KEY_NORMALIZER).ok_or_else(|| bad(format!("metadata lacks {KEY_NORMALIZER}")))?;
    let normalizer: Normalizer =
        serde_json::from_str(norm_text).map_err(|e| bad(format!("{KEY_NORMALIZER}: {e}")))?;
    normalizer.validate().map_err(|e| bad(e.to_string()))?;
    Ok(CheckpointMeta {
        policy,
        train,
        normalizer,
    })
}

/// The fields of two policy configs that differ, as `key: checkpoint A, config B`.
pub fn config_mismatch(stored: &PolicyConfig, expected: &PolicyConfig) -> Option<String> {
    section_mismatch("policy", stored, expected)
}

/// The keys of two configs of section `section` that differ, as
/// `section.key: checkpoint A, config B`; `None` when they agree.
pub(crate) fn section_mismatch<T: serde::Serialize>(
    section: &str,
    stored: &T,
    expected: &T,
) -> Option<String> {
    let table = |c: &T| toml::Table::try_from(c).unwrap_or_default();
    let (a, b) = (table(stored), table(expected));
    let diffs: Vec<String> = b
        .iter()
        .filter(|(k, v)| a.get(*k) != Some(*v))
        .map(|(k, v)| {
            let got = a.get(k).map_or("(missing)".to_string(), |x| x.to_string());
            format!("{section}.{k}: checkpoint {got}, config {v}")
        })
        .collect();
    (!diffs.is_empty()).then(|| diffs.join("; "))
}

/// Loads weights into a model built from `bytes`' own config, after checking that config
/// against `expected` when one is given.
pub fn model_from_bytes(
    path: &Path,
    bytes: Vec<u8>,
    expected: Option<&PolicyConfig>,
    device: &Device,
) -> Result<(DiffusionModel, CheckpointMeta)> {
    let meta = read_meta(path, &bytes)?;
    if let Some(expected) = expected
        && let Some(mismatch) = config_mismatch(&meta.policy, expected)
    {
        return Err(Error::ConfigMismatch {
            path: path.to_path_buf(),
            mismatch,
        });
    }
    meta.policy
        .validate()
        .map_err(|e| Error::checkpoint(path, e.to_string()))?;
    let mut model = DiffusionModel::new(&meta.policy, device)
        .map_err(|e| Error::checkpoint(path, e.to_string()))?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes)).skip_enum_variants(true);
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
    Ok((model, meta))
}

/// Reads a checkpoint file; see [`model_from_bytes`].
pub fn load_checkpoint(
    path: &Path,
    expected: Option<&PolicyConfig>,
    device: &Device,
) -> Result<(DiffusionModel, CheckpointMeta)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    model_from_bytes(path, bytes, expected, device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::normalizer::MinMax;
    use burn::module::{Module, ModuleMapper, Param};
    use burn::tensor::Tensor;

    struct Shift;
    impl ModuleMapper for Shift {
        fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
            p.map(|t| t.add_scalar(0.25))
        }
    }

    #[test]
    fn saved_weights_are_the_loaded_weights() {
        let config = PolicyConfig {
            obs_height: 8,
            obs_width: 8,
            mask_channels: 16,
            depth_channels: 16,
            down_dims: vec![16, 32],
            step_embed_dim: 16,
            ..PolicyConfig::default()
        };
        let device = Device::flex();
        // Not the fresh initialisation that loading starts from.
        let model = DiffusionModel::new(&config, &device)
            .unwrap()
            .map(&mut Shift);
        let rows = [[-1.0f32; 7], [1.0f32; 7]];
        let m = MinMax::fit(rows.iter().map(|r| &r[..]), 7).unwrap();
        let meta = CheckpointMeta {
            policy: config.clone(),
            train: None,
            normalizer: Normalizer {
                action: m.clone(),
                ee_pose: m,
            },
        };
        let bytes = checkpoint_bytes(&model, &meta).unwrap();
        let (loaded, meta2) =
            model_from_bytes(Path::new("x"), bytes, Some(&config), &device).unwrap();
        assert_eq!(meta2, meta);
        let w = |m: &DiffusionModel| -> Vec<f32> {
            let x = Tensor::<3>::ones([1, 16, 7], &device);
            let g = Tensor::<2>::ones([1, config.global_cond_dim()], &device);
            m.unet.forward(x, &[3], g).into_data().try_to_vec().unwrap()
        };
        assert_eq!(w(&model), w(&loaded));
        assert_ne!(
            w(&DiffusionModel::new(&config, &device).unwrap()),
            w(&loaded)
        );
    }
}
