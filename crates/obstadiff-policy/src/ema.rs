//! Exponential moving average of the weights (Diffusion Policy's `EMAModel`): after the
//! `n`-th optimiser step (counting from 0) the decay is `1 − (1 + s/inv_gamma)^(−power)`
//! with `s = max(0, n − 1)`, 0 when `s = 0`, clamped to `[0, max_decay]`. Evaluation and the
//! saved checkpoints use these weights.

use std::collections::HashMap;

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::Tensor;

use crate::model::DiffusionModel;

/// EMA schedule constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmaConfig {
    pub power: f64,
    pub inv_gamma: f64,
    pub max_decay: f64,
}

impl EmaConfig {
    /// Decay used at optimiser step `n` (0-based).
    pub fn decay(&self, n: usize) -> f64 {
        let s = n.saturating_sub(1) as f64;
        if s <= 0.0 {
            return 0.0;
        }
        (1.0 - (1.0 + s / self.inv_gamma).powf(-self.power)).clamp(0.0, self.max_decay)
    }
}

/// The averaged copy of a model, on the plain (non-autodiff) device.
#[derive(Clone, Debug)]
pub struct Ema {
    pub model: DiffusionModel,
    pub config: EmaConfig,
    /// Updates applied so far.
    pub updates: usize,
}

struct Collect(HashMap<ParamId, Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val().inner().detach();
        let n = t.shape().num_elements();
        self.0.insert(param.id, t.reshape([n]));
    }
}

struct Blend {
    current: HashMap<ParamId, Tensor<1>>,
    decay: f64,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = param.id;
        let Some(p) = self.current.remove(&id) else {
            return param;
        };
        let decay = self.decay;
        param.map(|e| {
            let dims = e.dims();
            crate::fused::ema_blend(e, p.reshape(dims), decay)
        })
    }
}

impl Ema {
    /// Starts from a copy of `model` (its parameter ids are shared, so updates match by id).
    pub fn new(model: &DiffusionModel, config: EmaConfig) -> Self {
        Self {
            model: model.valid(),
            config,
            updates: 0,
        }
    }

    /// Blends the current training weights into the average.
    pub fn update(&mut self, model: &DiffusionModel) {
        let mut collect = Collect(HashMap::new());
        model.visit(&mut collect);
        let mut blend = Blend {
            current: collect.0,
            decay: self.config.decay(self.updates),
        };
        // The average is taken out (a cheap copy of the training weights holds its place) so
        // that the blend owns its tensors and writes them in place.
        let average = std::mem::replace(&mut self.model, model.valid());
        self.model = average.map(&mut blend);
        self.updates += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_updates_copy_the_trained_weights() {
        use crate::config::PolicyConfig;
        use burn::module::ModuleVisitor;
        struct Sum(f64);
        impl ModuleVisitor for Sum {
            fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
                let v: Vec<f32> = p.val().inner().into_data().try_to_vec().unwrap();
                self.0 += v.iter().map(|x| f64::from(x.abs())).sum::<f64>();
            }
        }
        let sum = |m: &DiffusionModel| {
            let mut s = Sum(0.0);
            m.visit(&mut s);
            s.0
        };
        let config = PolicyConfig::tiny();
        let device = burn::tensor::Device::flex();
        let model = DiffusionModel::new(&config, &device).unwrap();
        let mut ema = Ema::new(
            &model,
            EmaConfig {
                power: 0.75,
                inv_gamma: 1.0,
                max_decay: 0.9999,
            },
        );
        // A different model with the same parameter ids: every weight doubled.
        let doubled = model.clone().map(&mut Blend {
            current: HashMap::new(),
            decay: 1.0,
        });
        struct Double;
        impl ModuleMapper for Double {
            fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
                p.map(|t| t.mul_scalar(2.0))
            }
        }
        let doubled = doubled.map(&mut Double);
        ema.update(&doubled);
        let (a, b) = (sum(&ema.model), sum(&doubled));
        assert!((a - b).abs() < 1e-3 * b, "EMA {a} vs model {b}");
        assert!((sum(&model) * 2.0 - b).abs() < 1e-3 * b);
    }

    #[test]
    fn average_follows_optimiser_steps() {
        use crate::config::PolicyConfig;
        use crate::model::Batch;
        use burn::optim::GradientsParams;
        let config = PolicyConfig::tiny();
        let ad = burn::tensor::Device::flex().autodiff();
        let mut model = DiffusionModel::new(&config, &ad).unwrap();
        let start = model.valid();
        // max_decay 0: the average is the latest weights.
        let mut ema = Ema::new(
            &model,
            EmaConfig {
                power: 0.75,
                inv_gamma: 1.0,
                max_decay: 0.0,
            },
        );
        let batch = Batch::random(&config, 1, 2);
        let mut optim = crate::config::TrainConfig::default().adamw().init();
        for _ in 0..3 {
            let loss = model
                .loss(&batch, &config, &ad, crate::resnet::Crop::Center)
                .unwrap();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = optim.step(1e-2, model, grads);
            ema.update(&model);
        }
        let diff = |a: &DiffusionModel, b: &DiffusionModel| {
            let mut ca = Collect(HashMap::new());
            a.visit(&mut ca);
            let mut cb = Collect(HashMap::new());
            b.visit(&mut cb);
            assert_eq!(ca.0.len(), cb.0.len());
            ca.0.iter()
                .map(|(id, t)| {
                    let u: Vec<f32> = t.clone().into_data().try_to_vec().unwrap();
                    let v: Vec<f32> = cb.0[id].clone().into_data().try_to_vec().unwrap();
                    u.iter()
                        .zip(&v)
                        .map(|(p, q)| (p - q).abs())
                        .fold(0.0, f32::max)
                })
                .fold(0.0, f32::max)
        };
        assert!(diff(&ema.model, &model.valid()) < 1e-6);
        assert!(diff(&ema.model, &start) > 1e-3, "the weights did not move");
    }

    #[test]
    fn decay_follows_diffusion_policy() {
        let c = EmaConfig {
            power: 0.75,
            inv_gamma: 1.0,
            max_decay: 0.9999,
        };
        assert_eq!(c.decay(0), 0.0);
        assert_eq!(c.decay(1), 0.0);
        assert!((c.decay(2) - (1.0 - 2f64.powf(-0.75))).abs() < 1e-12);
        assert_eq!(c.decay(10_000_000), 0.9999);
    }
}
