//! Checkpoints: one safetensors file with the weights, whose header metadata holds the
//! resolved config (and training config) as TOML and the normaliser statistics as JSON, so
//! the file alone rebuilds the policy and stays loadable by any safetensors reader. Both
//! kinds — the diffusion policies' (`[policy]`, [`DiffusionModel`]) and ACT's (`[act]`,
//! [`ActModel`](crate::act::ActModel)) — are written and read by the same functions here,
//! keyed by their config type through [`CheckpointKind`]. Writes are atomic (temporary
//! file + rename).
//!
//! Tensor names are burn's module paths (`unet.down.0.res1.block1.conv.weight`), written
//! without enum variants (`encoder.masks…`, `encoder.backbone…`), so ObstaDiff checkpoints
//! from before the [`ObsEncoder`](crate::resnet::ObsEncoder) seam load; Linear weights are
//! stored `[in, out]` as burn holds them (PyTorch's `nn.Linear` is `[out, in]`). A loaded
//! network is in inference mode (`Module::valid`: dropout off).

use std::fmt::Debug;
use std::path::Path;

use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use obstadiff_core::config::write_atomic;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::config::{PolicyConfig, TrainConfig};
use crate::model::DiffusionModel;
use crate::normalizer::Normalizer;
use crate::{Error, Result};

/// One kind of checkpoint, named by the config type that describes its network.
pub trait CheckpointKind: Clone + Debug + PartialEq + Serialize + DeserializeOwned {
    /// The network the config builds.
    type Model: Module + Debug;
    /// The training config stored beside it.
    type Train: Clone + Debug + PartialEq + Serialize + DeserializeOwned;
    /// The normaliser of its inputs and outputs.
    type Normalizer: Clone + Debug + PartialEq + Serialize + DeserializeOwned;
    /// The config section that mismatch messages name (`policy.down_dims: …`).
    const SECTION: &'static str;
    /// Header keys of the config, the training config and the normaliser.
    const KEYS: [&'static str; 3];
    /// Added to "metadata lacks KEY" when a key is missing.
    const MISSING_HINT: &'static str;
    /// Config keys of sampling and execution that the network's shape and weights do not
    /// depend on: a checkpoint loads whatever they are, and the caller applies the expected
    /// values (an evaluation with more DDIM steps or a shorter executed slice).
    const INFERENCE_KEYS: &'static [&'static str] = &[];

    fn validate_config(&self) -> Result<()>;
    fn validate_normalizer(normalizer: &Self::Normalizer) -> Result<()>;
    /// A freshly initialised network for this config, for the checkpoint at `path`.
    fn build(&self, path: &Path, device: &Device) -> Result<Self::Model>;
}

impl CheckpointKind for PolicyConfig {
    type Model = DiffusionModel;
    type Train = TrainConfig;
    type Normalizer = Normalizer;
    const SECTION: &'static str = "policy";
    const KEYS: [&'static str; 3] = [
        "obstadiff.policy_config",
        "obstadiff.train_config",
        "obstadiff.normalizer",
    ];
    const MISSING_HINT: &'static str = "";
    const INFERENCE_KEYS: &'static [&'static str] = &[
        "num_inference_steps",
        "n_action_steps",
        "inference_weights",
        "samples_per_plan",
        "sample_choice",
    ];

    fn validate_config(&self) -> Result<()> {
        self.validate()
    }

    fn validate_normalizer(normalizer: &Normalizer) -> Result<()> {
        normalizer.validate()
    }

    fn build(&self, path: &Path, device: &Device) -> Result<DiffusionModel> {
        self.validate()
            .map_err(|e| Error::checkpoint(path, e.to_string()))?;
        DiffusionModel::new(self, device).map_err(|e| Error::checkpoint(path, e.to_string()))
    }
}

/// What a checkpoint's metadata holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Meta<C: CheckpointKind> {
    pub config: C,
    pub train: Option<C::Train>,
    pub normalizer: C::Normalizer,
}

/// The metadata of a diffusion-policy checkpoint.
pub type CheckpointMeta = Meta<PolicyConfig>;

/// A trained network ready for inference: the weights on their device with the config and
/// normaliser they were trained with (what both policies hold).
#[derive(Debug)]
pub struct Trained<C: CheckpointKind> {
    pub model: C::Model,
    pub config: C,
    pub normalizer: C::Normalizer,
    pub device: Device,
}

impl<C: CheckpointKind> Trained<C> {
    /// Checks `config` and `normalizer`; `model` must live on `device` without autodiff.
    pub fn new(
        model: C::Model,
        config: C,
        normalizer: C::Normalizer,
        device: Device,
    ) -> Result<Self> {
        config.validate_config()?;
        C::validate_normalizer(&normalizer)?;
        Ok(Self {
            model,
            config,
            normalizer,
            device,
        })
    }

    /// Loads a checkpoint on the flex CPU device; with `expected`, a config that differs
    /// from the checkpoint's is an error naming the differing keys.
    pub fn load(path: &Path, expected: Option<&C>) -> Result<Self> {
        let device = Device::flex();
        let (model, meta) = load_checkpoint(path, expected, &device)?;
        Self::new(model, meta.config, meta.normalizer, device)
    }
}

fn to_toml<T: Serialize>(value: &T) -> Result<String> {
    toml::to_string(value).map_err(|e| Error::Config(e.to_string()))
}

/// Safetensors bytes of `model` with the metadata in the header.
pub fn checkpoint_bytes<C: CheckpointKind>(model: &C::Model, meta: &Meta<C>) -> Result<Vec<u8>> {
    let [key_config, key_train, key_normalizer] = C::KEYS;
    let mut store = SafetensorsStore::from_bytes(None)
        .skip_enum_variants(true)
        .metadata(key_config, to_toml(&meta.config)?)
        .metadata(
            key_normalizer,
            serde_json::to_string(&meta.normalizer).map_err(|e| Error::Data(e.to_string()))?,
        );
    if let Some(train) = &meta.train {
        store = store.metadata(key_train, to_toml(train)?);
    }
    model
        .save_into(&mut store)
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| Error::Data(format!("serialising weights: {e}")))?;
    sorted_header(bytes)
}

/// `bytes` with every key of the safetensors header in sorted order. burn-store fills the
/// metadata from a hash map, so without this two saves of the same weights differ byte for
/// byte (and a run's checkpoints could not be compared by checksum).
fn sorted_header(mut bytes: Vec<u8>) -> Result<Vec<u8>> {
    let (mut header, data_start) = split_header(&bytes).map_err(Error::Data)?;
    header.sort_all_objects();
    let mut text = serde_json::to_vec(&header).map_err(|e| Error::Data(e.to_string()))?;
    // As safetensors writes it: padded with spaces so that the tensor data start 8-aligned.
    text.resize(text.len().next_multiple_of(8), b' ');
    let prefix: Vec<u8> = (text.len() as u64)
        .to_le_bytes()
        .into_iter()
        .chain(text)
        .collect();
    bytes.splice(..data_start, prefix);
    Ok(bytes)
}

/// The JSON header of safetensors `bytes`, parsed, and where the tensor data start.
fn split_header(bytes: &[u8]) -> std::result::Result<(serde_json::Value, usize), String> {
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .ok_or("shorter than a safetensors header")?;
    let end = 8usize.saturating_add(n);
    let header = bytes
        .get(8..end)
        .ok_or_else(|| format!("header of {n} bytes is truncated"))?;
    let header = serde_json::from_slice(header).map_err(|e| format!("header is not JSON: {e}"))?;
    Ok((header, end))
}

/// Writes a checkpoint atomically.
pub fn save_checkpoint<C: CheckpointKind>(
    path: &Path,
    model: &C::Model,
    meta: &Meta<C>,
) -> Result<()> {
    write_atomic(path, &checkpoint_bytes(model, meta)?)?;
    Ok(())
}

/// The JSON header's `__metadata__` of safetensors `bytes`.
fn safetensors_metadata(
    path: &Path,
    bytes: &[u8],
) -> Result<serde_json::Map<String, serde_json::Value>> {
    let bad = |m: String| Error::checkpoint(path, m);
    let (mut header, _) = split_header(bytes).map_err(bad)?;
    match header.get_mut("__metadata__").map(serde_json::Value::take) {
        Some(serde_json::Value::Object(meta)) => Ok(meta),
        _ => Err(bad("no __metadata__ (not an obstadiff checkpoint)".into())),
    }
}

/// Parses the metadata of safetensors `bytes` (the JSON header's `__metadata__`).
fn read_meta<C: CheckpointKind>(path: &Path, bytes: &[u8]) -> Result<Meta<C>> {
    let bad = |m: String| Error::checkpoint(path, m);
    let [key_config, key_train, key_normalizer] = C::KEYS;
    let meta = safetensors_metadata(path, bytes)?;
    let get = |key: &str| meta.get(key).and_then(|v| v.as_str());
    let require =
        |key: &str| get(key).ok_or_else(|| bad(format!("metadata lacks {key}{}", C::MISSING_HINT)));
    let config: C =
        toml::from_str(require(key_config)?).map_err(|e| bad(format!("{key_config}: {e}")))?;
    let train = match get(key_train) {
        Some(t) => Some(toml::from_str(t).map_err(|e| bad(format!("{key_train}: {e}")))?),
        None => None,
    };
    let normalizer: C::Normalizer = serde_json::from_str(require(key_normalizer)?)
        .map_err(|e| bad(format!("{key_normalizer}: {e}")))?;
    C::validate_normalizer(&normalizer).map_err(|e| bad(e.to_string()))?;
    Ok(Meta {
        config,
        train,
        normalizer,
    })
}

/// The keys of two configs that differ, as `section.key: checkpoint A, config B`, apart
/// from [`CheckpointKind::INFERENCE_KEYS`]; `None` when they agree.
pub fn config_mismatch<C: CheckpointKind>(stored: &C, expected: &C) -> Option<String> {
    let table = |c: &C| toml::Table::try_from(c).unwrap_or_default();
    let (a, b) = (table(stored), table(expected));
    let diffs: Vec<String> = b
        .iter()
        .filter(|(k, v)| !C::INFERENCE_KEYS.contains(&k.as_str()) && a.get(*k) != Some(*v))
        .map(|(k, v)| {
            let got = a.get(k).map_or("(missing)".to_string(), |x| x.to_string());
            format!("{}.{k}: checkpoint {got}, config {v}", C::SECTION)
        })
        .collect();
    (!diffs.is_empty()).then(|| diffs.join("; "))
}

/// Loads weights into a network built from `bytes`' own config, after checking that config
/// against `expected` when one is given.
pub fn model_from_bytes<C: CheckpointKind>(
    path: &Path,
    bytes: Vec<u8>,
    expected: Option<&C>,
    device: &Device,
) -> Result<(C::Model, Meta<C>)> {
    let meta = read_meta::<C>(path, &bytes)?;
    if let Some(expected) = expected
        && let Some(mismatch) = config_mismatch(&meta.config, expected)
    {
        return Err(Error::ConfigMismatch {
            path: path.to_path_buf(),
            mismatch,
        });
    }
    let mut model = meta.config.build(path, device)?;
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
    Ok((model.valid(), meta))
}

/// Reads a checkpoint file; see [`model_from_bytes`].
pub fn load_checkpoint<C: CheckpointKind>(
    path: &Path,
    expected: Option<&C>,
    device: &Device,
) -> Result<(C::Model, Meta<C>)> {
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
        let config = PolicyConfig::tiny();
        let device = Device::flex();
        // Not the fresh initialisation that loading starts from.
        let model = DiffusionModel::new(&config, &device)
            .unwrap()
            .map(&mut Shift);
        let rows = [[-1.0f32; 7], [1.0f32; 7]];
        let m = MinMax::fit(rows.iter().map(|r| &r[..]), 7).unwrap();
        let meta = CheckpointMeta {
            config: config.clone(),
            train: None,
            normalizer: Normalizer {
                action: m.clone(),
                ee_pose: m,
                joints: None,
            },
        };
        let bytes = checkpoint_bytes(&model, &meta).unwrap();
        // The same weights and metadata give the same file, byte for byte, however the
        // store orders its metadata map.
        for _ in 0..4 {
            assert!(checkpoint_bytes(&model, &meta).unwrap() == bytes);
        }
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
