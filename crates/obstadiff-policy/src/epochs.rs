//! What the epoch loops of both trainers ([`crate::train`], [`crate::act::train`]) share:
//! the epoch's shuffled batch order, the progress bar with the running loss, the
//! best/patience bookkeeping of early stopping, and the run directory's files.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::Tensor;
use indicatif::{ProgressBar, ProgressStyle};
use obstadiff_core::config::write_atomic;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::train::{EpochLog, TrainReport};
use crate::{Error, Result};

/// The generator of `epoch` (seeded by `(seed, epoch)`; the trainer goes on drawing from it
/// after the shuffle) and the epoch's order of training windows: window `i` enters the pool
/// `repeats[i]` times, the pool is shuffled and its first `repeats.len()` entries are the
/// epoch, so the steps per epoch do not change. With every repeat 1 this is a permutation.
pub(crate) fn epoch_order(seed: u64, epoch: usize, repeats: &[usize]) -> (ChaCha8Rng, Vec<usize>) {
    let mut rng =
        ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ epoch as u64);
    let mut order: Vec<usize> = repeats
        .iter()
        .enumerate()
        .flat_map(|(i, &r)| std::iter::repeat_n(i, r))
        .collect();
    order.shuffle(&mut rng);
    order.truncate(repeats.len());
    (rng, order)
}

/// The value of a one-element loss tensor.
pub(crate) fn scalar(t: Tensor<1>) -> Result<f64> {
    let v: Vec<f32> = t
        .into_data()
        .try_to_vec::<f32>()
        .map_err(|e| Error::Data(format!("reading the loss: {e:?}")))?;
    Ok(v.first().copied().map_or(f64::NAN, f64::from))
}

/// One epoch's progress bar and running mean training loss. `label` starts the bar's
/// prefix and the messages (`""` for the diffusion policies, `"act "` for ACT).
pub(crate) struct EpochMeter {
    label: &'static str,
    epoch: usize,
    bar: ProgressBar,
    started: Instant,
    loss_sum: f64,
    seen: usize,
}

impl EpochMeter {
    /// A bar of `steps` steps, drawn only with `show` (and hidden anyway when stderr is not
    /// a terminal).
    pub(crate) fn start(
        label: &'static str,
        epoch: usize,
        epochs: usize,
        steps: usize,
        show: bool,
    ) -> Self {
        let bar = if show {
            ProgressBar::new(steps as u64)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(format!("{label}epoch {epoch}/{epochs}"));
        Self {
            label,
            epoch,
            bar,
            started: Instant::now(),
            loss_sum: 0.0,
            seen: 0,
        }
    }

    fn rate(&self) -> f64 {
        self.seen as f64 / self.started.elapsed().as_secs_f64().max(1e-9)
    }

    /// After an optimiser step on `n` samples with mean loss `loss` at learning rate `lr`.
    pub(crate) fn add(&mut self, loss: f64, n: usize, lr: f64) {
        self.loss_sum += loss * n as f64;
        self.seen += n;
        self.bar.set_message(format!(
            "loss {:.4} lr {lr:.2e} {:.1} samples/s",
            self.loss_sum / self.seen as f64,
            self.rate()
        ));
        self.bar.inc(1);
    }

    /// The epoch's mean training loss (an error when it is not finite) and samples/s.
    pub(crate) fn finish(self) -> Result<(f64, f64)> {
        let samples_per_s = self.rate();
        self.bar.finish_and_clear();
        let train_loss = self.loss_sum / self.seen.max(1) as f64;
        if !train_loss.is_finite() {
            return Err(Error::Data(format!(
                "{}training loss became {train_loss} at epoch {}",
                self.label, self.epoch
            )));
        }
        Ok((train_loss, samples_per_s))
    }
}

/// The lowest score so far and the epochs since it (validation loss, or training loss
/// without a validation split).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Best {
    pub loss: f64,
    pub epochs_since: usize,
}

impl Best {
    pub(crate) fn new() -> Self {
        Self {
            loss: f64::INFINITY,
            epochs_since: 0,
        }
    }

    /// Records an epoch's score; true when it is the new lowest.
    pub(crate) fn record(&mut self, score: f64) -> bool {
        if score < self.loss {
            *self = Self {
                loss: score,
                epochs_since: 0,
            };
            true
        } else {
            self.epochs_since += 1;
            false
        }
    }

    /// Early stopping: `patience` epochs without a new lowest (0 never stops).
    pub(crate) fn stops(&self, patience: usize) -> bool {
        patience > 0 && self.epochs_since >= patience
    }
}

/// The counters a run carries from epoch to epoch; both trainers flatten them into their
/// `resume.bin` header.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(crate) struct Counters {
    pub step: usize,
    pub best_loss: f64,
    pub epochs_since_best: usize,
    pub log: Vec<EpochLog>,
}

/// A run directory's bookkeeping: the counters, and the files every epoch ends with —
/// `best.safetensors` when the epoch scored lowest, then the trainer's `resume.bin`, then
/// `last.safetensors` and `train_log.csv`, so a kill at any moment loses at most the
/// current epoch.
pub(crate) struct RunProgress {
    pub step: usize,
    pub best: Best,
    pub log: Vec<EpochLog>,
    resumed_after: Option<usize>,
    out_dir: PathBuf,
}

impl RunProgress {
    /// A fresh run in `out_dir`.
    pub(crate) fn new(out_dir: &Path) -> Self {
        Self {
            step: 0,
            best: Best::new(),
            log: Vec::new(),
            resumed_after: None,
            out_dir: out_dir.to_path_buf(),
        }
    }

    /// Takes over the counters of a resume file.
    pub(crate) fn resume(&mut self, counters: Counters) {
        self.step = counters.step;
        self.best = Best {
            loss: counters.best_loss,
            epochs_since: counters.epochs_since_best,
        };
        self.resumed_after = counters.log.last().map(|r| r.epoch);
        self.log = counters.log;
    }

    /// The counters to save in `resume.bin`.
    pub(crate) fn counters(&self) -> Counters {
        Counters {
            step: self.step,
            best_loss: self.best.loss,
            epochs_since_best: self.best.epochs_since,
            log: self.log.clone(),
        }
    }

    /// The epoch to train next.
    pub(crate) fn first_epoch(&self) -> usize {
        self.log.last().map_or(1, |r| r.epoch + 1)
    }

    /// A file of the run directory.
    pub(crate) fn path(&self, name: &str) -> PathBuf {
        self.out_dir.join(name)
    }

    /// Writes `config.toml` (the run's resolved configs) and `normalizer.json`.
    pub(crate) fn write_settings(
        &self,
        configs: &impl Serialize,
        normalizer: &impl Serialize,
    ) -> Result<()> {
        let toml = toml::to_string(configs).map_err(|e| Error::Config(e.to_string()))?;
        write_atomic(&self.path("config.toml"), toml.as_bytes())?;
        let json =
            serde_json::to_string_pretty(normalizer).map_err(|e| Error::Data(e.to_string()))?;
        write_atomic(&self.path("normalizer.json"), json.as_bytes())?;
        Ok(())
    }

    /// Records a finished epoch: `save_best` writes `best.safetensors` when its score (the
    /// validation loss, else the training loss) is the lowest yet; the row joins the log,
    /// and with `show` a summary line goes to stderr, starting with `label`.
    pub(crate) fn record(
        &mut self,
        row: EpochLog,
        label: &str,
        epochs: usize,
        show: bool,
        save_best: impl FnOnce(&Path) -> Result<()>,
    ) -> Result<()> {
        if self.best.record(row.val_loss.unwrap_or(row.train_loss)) {
            save_best(&self.path("best.safetensors"))?;
        }
        if show {
            let val = row
                .val_loss
                .map_or(String::new(), |v| format!(", val {v:.4}"));
            eprintln!(
                "{label}epoch {}/{epochs}: train {:.4}{val}, {:.1} samples/s",
                row.epoch, row.train_loss, row.samples_per_s
            );
        }
        self.log.push(row);
        Ok(())
    }

    /// After the trainer wrote `resume.bin`: `save_last` writes `last.safetensors`, then
    /// `train_log.csv` is rewritten.
    pub(crate) fn close_epoch(&self, save_last: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        save_last(&self.path("last.safetensors"))?;
        write_log(&self.path("train_log.csv"), &self.log)
    }

    /// The outcome, given the run's patience.
    pub(crate) fn report(self, patience: usize) -> TrainReport {
        TrainReport {
            stopped_early: self.best.stops(patience),
            best_loss: self.best.loss,
            best_checkpoint: self.path("best.safetensors"),
            last_checkpoint: self.path("last.safetensors"),
            resumed_after: self.resumed_after,
            log: self.log,
        }
    }
}

/// `train_log.csv`, one row per epoch.
fn write_log(path: &Path, log: &[EpochLog]) -> Result<()> {
    let mut s = String::from("epoch,step,train_loss,val_loss,lr,samples_per_s\n");
    for r in log {
        let val = r.val_loss.map_or(String::new(), |v| format!("{v:.6e}"));
        s.push_str(&format!(
            "{},{},{:.6e},{},{:.6e},{:.2}\n",
            r.epoch, r.step, r.train_loss, val, r.lr, r.samples_per_s
        ));
    }
    write_atomic(path, s.as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_counts_epochs_since_the_lowest_score() {
        let mut best = Best::new();
        assert!(best.record(2.0));
        assert!(!best.record(2.0));
        assert!(!best.record(3.0));
        assert_eq!(best.epochs_since, 2);
        assert!(best.stops(2) && !best.stops(3) && !best.stops(0));
        assert!(best.record(1.0));
        assert_eq!((best.loss, best.epochs_since), (1.0, 0));
    }

    #[test]
    fn epoch_order_is_a_seeded_permutation() {
        let ones = [1; 50];
        let (_, a) = epoch_order(7, 3, &ones);
        let (_, b) = epoch_order(7, 3, &ones);
        let (_, c) = epoch_order(7, 4, &ones);
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mut sorted = a.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn repeated_windows_are_drawn_more_often_at_the_same_epoch_length() {
        // Windows 0..10 enter the pool 4 times, 10..100 once: 130 entries, 100 drawn.
        let repeats: Vec<usize> = (0..100).map(|i| if i < 10 { 4 } else { 1 }).collect();
        let mut favoured = 0;
        for epoch in 1..=20 {
            let (_, order) = epoch_order(1, epoch, &repeats);
            assert_eq!(order.len(), 100);
            assert!(order.iter().all(|&i| i < 100));
            favoured += order.iter().filter(|&&i| i < 10).count();
        }
        // Expected 20 · 100 · 40 / 130 ≈ 615 against 200 without repeats.
        assert!((500..730).contains(&favoured), "{favoured}");
    }
}
