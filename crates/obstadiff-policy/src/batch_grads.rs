//! Gradients of one training batch, computed as [`BATCH_PARTS`] parts, in parallel on flex.
//!
//! burn-flex 0.22.1 runs element-wise ops (GroupNorm's arithmetic, Mish, the loss) on the
//! calling thread and only convolutions and matrix products on its rayon pool, which left
//! about half of a training step on one core (profile in docs/performance.md). Each part runs
//! its forward and backward pass on a fork of the model (`Module::fork`: its own autodiff
//! graph, as burn serialises the backward passes of one graph). A part's loss is
//! weighted by its share of the batch, so the summed gradients are those of the whole
//! batch's mean loss (the model has no batch statistics: GroupNorm normalises per sample).
//!
//! The parts are tasks of the same rayon pool as burn's kernels, not threads of their own:
//! two part threads beside a pool of one thread per core kept twice as many threads busy
//! as there are cores, and on 2 cores the pool tasks train 16–18 % more samples per second
//! (docs/performance.md). A part's backward pass holds only its own graph's lock while its kernels
//! wait on the pool, so the other part, if stolen onto that thread, never waits for it.

use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::config::PolicyConfig;
use crate::epochs::scalar;
use crate::model::{Batch, DiffusionModel};
use crate::resnet::Crop;
use crate::{Error, Result};

/// Parts of a batch computed in parallel (fewer when the batch is smaller). Fixed rather
/// than the thread count, so a seeded run trains on the same crops on every machine.
pub const BATCH_PARTS: usize = 2;

/// The gradients of `batch`'s mean loss for `model` (on the autodiff `device`) and the loss.
/// With `crop_rng` the images are randomly cropped (the ResNet encoders), each part from a
/// generator seeded by one draw of it.
pub fn batch_gradients(
    model: &DiffusionModel,
    batch: &Batch,
    policy: &PolicyConfig,
    device: &Device,
    crop_rng: Option<&mut ChaCha8Rng>,
) -> Result<(GradientsParams, f64)> {
    let parts = BATCH_PARTS.min(batch.size).max(1);
    let mut crop_rngs: Vec<Option<ChaCha8Rng>> = match crop_rng {
        Some(rng) => (0..parts)
            .map(|_| Some(ChaCha8Rng::seed_from_u64(rng.random())))
            .collect(),
        None => vec![None; parts],
    };
    let bounds: Vec<_> = (0..=parts).map(|i| i * batch.size / parts).collect();
    let part = |i: usize, mut rng: Option<ChaCha8Rng>| -> Result<(GradientsParams, f64)> {
        let sub = batch.samples(bounds[i]..bounds[i + 1]);
        let weight = sub.size as f64 / batch.size as f64;
        let fork = model.clone().fork(device);
        let crop = match rng.as_mut() {
            Some(r) => Crop::Random(r),
            None => Crop::Center,
        };
        let loss = fork.loss(&sub, policy, device, crop)?;
        let value = scalar(loss.clone().inner())?;
        let grads = GradientsParams::from_grads(loss.mul_scalar(weight).backward(), &fork);
        Ok((grads, value * weight))
    };
    if parts == 1 {
        return part(0, crop_rngs.pop().flatten());
    }
    let run = |(i, rng): (usize, Option<ChaCha8Rng>)| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| part(i, rng)))
            .unwrap_or_else(|_| Err(Error::Data("a training batch part panicked".into())))
    };
    // In parallel on flex's cores; one after the other on a GPU, which runs each part's
    // kernels across its own cores anyway.
    let results: Vec<Result<(GradientsParams, f64)>> = if *device == Device::flex() {
        crop_rngs.into_par_iter().enumerate().map(run).collect()
    } else {
        crop_rngs.into_iter().enumerate().map(run).collect()
    };
    let mut results = results.into_iter();
    let (mut sum, mut loss) = results
        .next()
        .ok_or_else(|| Error::Data("an empty batch".into()))??;
    for r in results {
        let (grads, part_loss) = r?;
        model.visit(&mut AddGrads {
            into: &mut sum,
            from: grads,
        });
        loss += part_loss;
    }
    Ok((sum, loss))
}

/// Adds the gradients of `from` to those of `into`, parameter by parameter.
struct AddGrads<'a> {
    into: &'a mut GradientsParams,
    from: GradientsParams,
}

impl ModuleVisitor for AddGrads<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let Some(g) = self.from.remove::<D>(param.id) else {
            return;
        };
        let sum = match self.into.remove::<D>(param.id) {
            Some(acc) => acc + g,
            None => g,
        };
        self.into.register(param.id, sum);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Largest difference between two gradient sets, relative to the largest gradient.
    struct Compare<'a> {
        a: &'a GradientsParams,
        b: &'a GradientsParams,
        params: usize,
        max_diff: f32,
        max_abs: f32,
    }

    impl ModuleVisitor for Compare<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let (Some(a), Some(b)) = (self.a.get::<D>(param.id), self.b.get::<D>(param.id)) else {
                panic!("parameter {} lacks a gradient", param.id);
            };
            let values = |t: Tensor<D>| t.into_data().try_to_vec::<f32>().unwrap();
            let (a, b) = (values(a), values(b));
            for (x, y) in a.iter().zip(&b) {
                self.max_diff = self.max_diff.max((x - y).abs());
                self.max_abs = self.max_abs.max(x.abs());
            }
            self.params += 1;
        }
    }

    /// The parts' summed gradients and loss equal those of one pass over the whole batch
    /// (an odd batch, so the parts differ in size and their weights matter).
    #[test]
    fn parallel_parts_give_the_whole_batch_gradients() {
        let policy = PolicyConfig::tiny();
        let device = Device::flex().autodiff();
        let model = DiffusionModel::new(&policy, &device).unwrap();
        let batch = Batch::random(&policy, 5, 5);
        let whole = model.loss(&batch, &policy, &device, Crop::Center).unwrap();
        let whole_loss = scalar(whole.clone().inner()).unwrap();
        let expected = GradientsParams::from_grads(whole.backward(), &model);
        let (grads, loss) = batch_gradients(&model, &batch, &policy, &device, None).unwrap();
        assert!(
            (loss - whole_loss).abs() <= 1e-5 * whole_loss,
            "{loss} vs {whole_loss}"
        );
        let mut cmp = Compare {
            a: &expected,
            b: &grads,
            params: 0,
            max_diff: 0.0,
            max_abs: 0.0,
        };
        model.visit(&mut cmp);
        assert_eq!((cmp.params, grads.len()), (expected.len(), expected.len()));
        assert!(cmp.max_abs > 0.0);
        assert!(
            cmp.max_diff <= 1e-4 * cmp.max_abs,
            "{} vs {}",
            cmp.max_diff,
            cmp.max_abs
        );
    }
}
