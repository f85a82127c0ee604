//! ACT's training loop, with the behaviour of [`crate::train::train`]: held-out validation
//! episodes (same split), `best` (lowest validation loss) and `last` checkpoints, early
//! stopping with patience, resume after a kill, `train_log.csv`.
//!
//! Differences that ACT itself prescribes: a constant learning rate, no EMA (the saved
//! weights are the trained ones), the CVAE's reparameterisation noise drawn from the
//! epoch's ChaCha8 generator. Dropout masks come from the device generator seeded with
//! `config.seed` at the start (the weights are drawn on the CPU, then moved to
//! `act_train.device`); a resumed run continues with a fresh device generator, so it
//! is not bit-identical to an uninterrupted one.
//!
//! Files in `out_dir`: `best.safetensors`, `last.safetensors`, `resume.bin`,
//! `train_log.csv`, `config.toml`, `normalizer.json`; each written atomically,
//! `best` before `resume.bin` before `last`.

use std::path::Path;

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use obstadiff_core::sampler::{SequenceSampler, SequenceSpec, split_episodes};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::checkpoint::ActMeta;
use super::config::{ActConfig, ActTrainConfig};
use super::data::{ActBatch, ActNormalizer, Demonstrations, make_batch};
use super::model::ActModel;
use crate::checkpoint::{config_mismatch, save_checkpoint};
use crate::config::POSE_DIM;
use crate::device::TrainDevice;
use crate::epochs::{Counters, EpochMeter, RunProgress, epoch_order, scalar};
use crate::model::moved_from_flex;
use crate::resume::{load_record, read_resume, record_bytes, write_resume};
use crate::train::{EpochLog, TrainReport};
use crate::{Error, Result};

const RESUME_MAGIC: &[u8; 16] = b"OBSTADIFF-ACTRES";

/// Counters saved in `resume.bin`, followed by the model and optimiser records.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct ResumeState {
    config: ActConfig,
    train: ActTrainConfig,
    normalizer: ActNormalizer,
    #[serde(flatten)]
    counters: Counters,
    blob_sizes: [usize; 2],
}

/// `config.toml` of a run directory.
#[derive(Serialize)]
struct ConfigFile<'a> {
    act: &'a ActConfig,
    act_train: &'a ActTrainConfig,
}

/// Tensors of a batch on `device`; `noise` is the reparameterisation noise, if any.
fn tensors(
    batch: &ActBatch,
    config: &ActConfig,
    channels: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<2>, Tensor<3>) {
    let b = batch.size;
    let images = Tensor::<4>::from_data(
        TensorData::new(
            batch.images.clone(),
            [b, channels, config.obs_height, config.obs_width],
        ),
        device,
    );
    let states =
        Tensor::<2>::from_data(TensorData::new(batch.states.clone(), [b, POSE_DIM]), device);
    let actions = Tensor::<3>::from_data(
        TensorData::new(batch.actions.clone(), [b, config.chunk_size, POSE_DIM]),
        device,
    );
    (images, states, actions)
}

/// Mean validation loss over every window of `sampler`: the L1 error of what the policy
/// deploys (dropout off, `z = 0`).
fn evaluate<D: Demonstrations + ?Sized>(
    model: &ActModel,
    data: &D,
    normalizer: &ActNormalizer,
    sampler: &SequenceSampler,
    config: &ActConfig,
    batch_size: usize,
    device: &Device,
) -> Result<f64> {
    let idx: Vec<usize> = (0..sampler.len()).collect();
    let (mut sum, mut n) = (0.0, 0usize);
    for chunk in idx.chunks(batch_size) {
        let batch = make_batch(data, normalizer, sampler, chunk);
        let (images, states, actions) = tensors(&batch, config, data.image_shape()[0], device);
        sum += scalar(model.deployed_l1(images, states, actions))? * batch.size as f64;
        n += batch.size;
    }
    Ok(sum / n.max(1) as f64)
}

/// The stored training config must agree with the current one except for when to stop and
/// the device.
fn train_mismatch(stored: &ActTrainConfig, now: &ActTrainConfig) -> Option<String> {
    let strip = |c: &ActTrainConfig| ActTrainConfig {
        epochs: 0,
        patience: 0,
        progress: false,
        device: TrainDevice::Cpu,
        ..c.clone()
    };
    (strip(stored) != strip(now))
        .then(|| format!("act train config differs: resume.bin has {stored:?}, config is {now:?}"))
}

/// Trains ACT on `data` and writes checkpoints and the log to `out_dir`.
/// With `resume`, continues from `out_dir/resume.bin` when it exists. Runs on
/// `train.device`.
pub fn train_act<D: Demonstrations + ?Sized>(
    data: &D,
    config: &ActConfig,
    train: &ActTrainConfig,
    out_dir: &Path,
    resume: bool,
) -> Result<TrainReport> {
    train_act_on(data, config, train, out_dir, resume, train.device.open()?)
}

/// [`train_act`] on a burn device the caller built (without autodiff); `train.device` is
/// then only recorded.
pub fn train_act_on<D: Demonstrations + ?Sized>(
    data: &D,
    config: &ActConfig,
    train: &ActTrainConfig,
    out_dir: &Path,
    resume: bool,
    plain: Device,
) -> Result<TrainReport> {
    config.validate()?;
    train.validate()?;
    let [c, h, w] = data.image_shape();
    if [c, h, w]
        != [
            config.image_input.channels(),
            config.obs_height,
            config.obs_width,
        ]
    {
        return Err(Error::Data(format!(
            "training images are {c}×{h}×{w}, act expects {}×{}×{}",
            config.image_input.channels(),
            config.obs_height,
            config.obs_width
        )));
    }
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let (train_eps, val_eps) = split_episodes(data.n_episodes(), train.val_ratio, train.split_seed);
    let spec = SequenceSpec::diffusion_policy(config.chunk_size, 1, config.n_action_steps);
    let train_sampler = SequenceSampler::new(data.episode_ends(), &train_eps, spec)?;
    let val_sampler = SequenceSampler::new(data.episode_ends(), &val_eps, spec)?;
    if train_sampler.is_empty() {
        return Err(Error::Data(
            "no training window (episodes too short?)".into(),
        ));
    }
    let ad = plain.clone().autodiff();
    let mut model = moved_from_flex(ActModel::new(config, &Device::flex().autodiff())?, &ad);
    // Dropout draws from the training device's generator: on flex it goes on from the
    // weights' draws, as before devices could be chosen; elsewhere it starts at the seed.
    if plain != Device::flex() {
        ad.seed(config.seed);
    }
    let mut optim = train.adamw().init();
    let mut normalizer = ActNormalizer::fit(data, &train_eps)?;
    let mut run = RunProgress::new(out_dir);

    let resume_path = run.path("resume.bin");
    if resume && resume_path.exists() {
        let (state, blobs) =
            read_resume::<ResumeState>(&resume_path, RESUME_MAGIC, "an ACT resume file", |s| {
                s.blob_sizes.to_vec()
            })?;
        let [model_blob, optim_blob]: [Vec<u8>; 2] = blobs
            .try_into()
            .map_err(|_| Error::checkpoint(&resume_path, "expected two blobs"))?;
        let mismatch =
            config_mismatch(&state.config, config).or_else(|| train_mismatch(&state.train, train));
        if let Some(mismatch) = mismatch {
            return Err(Error::ConfigMismatch {
                path: resume_path,
                mismatch,
            });
        }
        model = load_record(&resume_path, model, &model_blob)?;
        optim = optim
            .from_bytes(Bytes::from_bytes_vec(optim_blob))
            .map_err(|e| Error::checkpoint(&resume_path, format!("optimiser state: {e:?}")))?;
        normalizer = state.normalizer;
        run.resume(state.counters);
    }
    run.write_settings(
        &ConfigFile {
            act: config,
            act_train: train,
        },
        &normalizer,
    )?;

    let meta = ActMeta {
        config: config.clone(),
        train: Some(train.clone()),
        normalizer: normalizer.clone(),
    };
    let steps_per_epoch = train_sampler.len().div_ceil(train.batch_size);
    for epoch in run.first_epoch()..=train.epochs {
        if run.best.stops(train.patience) {
            break;
        }
        let (mut rng, order) = epoch_order(train.seed, epoch, &vec![1; train_sampler.len()]);
        let mut meter =
            EpochMeter::start("act ", epoch, train.epochs, steps_per_epoch, train.progress);
        for chunk in order.chunks(train.batch_size) {
            let batch = make_batch(data, &normalizer, &train_sampler, chunk);
            let (images, states, actions) = tensors(&batch, config, c, &ad);
            let noise: Vec<f32> = (0..batch.size * config.latent_dim)
                .map(|_| StandardNormal.sample(&mut rng))
                .collect();
            let noise = Tensor::<2>::from_data(
                TensorData::new(noise, [batch.size, config.latent_dim]),
                &ad,
            );
            let loss = model.loss(images, states, actions, Some(noise), config.kl_weight);
            let grads = GradientsParams::from_grads(loss.total.backward(), &model);
            model = optim.step(train.lr, model, grads);
            run.step += 1;
            meter.add(scalar(loss.total.inner())?, batch.size, train.lr);
        }
        let (train_loss, samples_per_s) = meter.finish()?;
        let eval_model = model.valid();
        let val_loss = if val_sampler.is_empty() {
            None
        } else {
            Some(evaluate(
                &eval_model,
                data,
                &normalizer,
                &val_sampler,
                config,
                train.batch_size,
                &plain,
            )?)
        };
        let row = EpochLog {
            epoch,
            step: run.step,
            train_loss,
            val_loss,
            lr: train.lr,
            samples_per_s,
        };
        run.record(row, "act ", train.epochs, train.progress, |path| {
            save_checkpoint(path, &eval_model, &meta)
        })?;
        let blobs = [
            record_bytes(model.clone())?,
            optim
                .into_bytes()
                .map_err(|e| Error::Data(format!("serialising optimiser state: {e:?}")))?
                .to_vec(),
        ];
        let state = ResumeState {
            config: config.clone(),
            train: train.clone(),
            normalizer: normalizer.clone(),
            counters: run.counters(),
            blob_sizes: blobs.each_ref().map(|b| b.len()),
        };
        write_resume(&resume_path, RESUME_MAGIC, &state, &blobs)?;
        run.close_epoch(|path| save_checkpoint(path, &eval_model, &meta))?;
    }
    Ok(run.report(train.patience))
}
