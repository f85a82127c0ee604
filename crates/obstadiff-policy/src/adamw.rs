//! The training optimiser: burn-optim's AdamW (decoupled weight decay, bias-corrected
//! moments) with each parameter's step as one fused in-place pass on flex
//! ([`fused::adamw_step`]). burn's step is about seventeen element-wise tensor ops per
//! parameter, each a pass over the parameter's size; with the paper U-Net's 254 M weights
//! those passes were a large share of a training step. The state is burn's `AdamWState`, so
//! `resume.bin` files written with burn's AdamW load unchanged, and the arithmetic is
//! burn's, in the same order (tested bit for bit). Other devices take burn's step.

use burn::optim::{
    AdamW, AdamWConfig, AdamWState, AdaptiveMomentumState, LearningRate, ModuleOptimizer, Optimizer,
};
use burn::tensor::{Device, Tensor};

use crate::fused::{self, AdamWStep};

/// AdamW's constants (burn's `AdamWConfig`; AMSGrad and cautious decay off).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamWParams {
    pub beta_1: f32,
    pub beta_2: f32,
    pub epsilon: f32,
    pub weight_decay: f32,
}

impl AdamWParams {
    /// From a training config's `f64` settings.
    pub fn from_f64(beta_1: f64, beta_2: f64, epsilon: f64, weight_decay: f64) -> Self {
        Self {
            beta_1: beta_1 as f32,
            beta_2: beta_2 as f32,
            epsilon: epsilon as f32,
            weight_decay: weight_decay as f32,
        }
    }

    /// The optimiser over a whole module.
    pub fn init(self) -> ModuleOptimizer {
        ModuleOptimizer::from(FusedAdamW {
            params: self,
            burn: self.burn_config().build(),
        })
    }

    /// burn's AdamW with these constants: the fallback off flex, and the reference of the
    /// tests.
    pub fn burn_config(self) -> AdamWConfig {
        AdamWConfig::new()
            .with_beta_1(self.beta_1)
            .with_beta_2(self.beta_2)
            .with_epsilon(self.epsilon)
            .with_weight_decay(self.weight_decay)
    }
}

/// AdamW whose step runs as [`fused::adamw_step`] on flex `f32` tensors.
#[derive(Clone)]
struct FusedAdamW {
    params: AdamWParams,
    burn: AdamW,
}

impl Optimizer for FusedAdamW {
    type State<const D: usize> = AdamWState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        if !(fused::fusable(&tensor) && fused::fusable(&grad)) {
            return self.burn.step(lr, tensor, grad, state);
        }
        // Zero moments make the first step burn's initialisation (`m = (1 − β₁)·g`).
        let (time, m, v) = match state {
            Some(s) => (
                s.momentum.time + 1,
                s.momentum.moment_1,
                s.momentum.moment_2,
            ),
            None => (1, grad.zeros_like(), grad.zeros_like()),
        };
        let p = self.params;
        let step = AdamWStep {
            beta_1: p.beta_1,
            beta_2: p.beta_2,
            epsilon: p.epsilon,
            correction_1: 1.0 - p.beta_1.powi(time as i32),
            correction_2: 1.0 - p.beta_2.powi(time as i32),
            lr: lr as f32,
            decay: (1.0 - lr * f64::from(p.weight_decay)) as f32,
        };
        let (tensor, m, v) = fused::adamw_step(tensor, grad, m, v, step);
        let state = AdamWState::new(AdaptiveMomentumState::new(time, m, v));
        (tensor, Some(state))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        <AdamW as Optimizer>::to_device(state, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PolicyConfig;
    use crate::model::{Batch, DiffusionModel};
    use crate::resnet::Crop;
    use burn::module::{Module, ModuleVisitor, Param};
    use burn::optim::GradientsParams;
    use burn::tensor::TensorData;

    const PARAMS: AdamWParams = AdamWParams {
        beta_1: 0.95,
        beta_2: 0.999,
        epsilon: 1e-8,
        weight_decay: 1e-2,
    };

    /// Every parameter's values, in visiting order.
    struct Values(Vec<Vec<f32>>);

    impl ModuleVisitor for Values {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            self.0.push(p.val().into_data().try_to_vec().unwrap());
        }
    }

    fn values(m: &DiffusionModel) -> Vec<Vec<f32>> {
        let mut v = Values(Vec::new());
        m.visit(&mut v);
        v.0
    }

    /// The gradients of the model's loss on a random batch.
    fn grads(model: &DiffusionModel, config: &PolicyConfig, device: &Device) -> GradientsParams {
        let batch = Batch::random(config, 3, 9);
        let loss = model.loss(&batch, config, device, Crop::Center).unwrap();
        GradientsParams::from_grads(loss.backward(), model)
    }

    #[test]
    fn steps_equal_burns_adamw_bit_for_bit_and_resume_from_its_state() {
        let config = PolicyConfig::tiny();
        let device = Device::flex().autodiff();
        let start = DiffusionModel::new(&config, &device).unwrap();
        let (mut ours, mut theirs) = (start.clone(), start.clone());
        let mut fused = PARAMS.init();
        let mut burn = PARAMS.burn_config().init();
        for (i, lr) in [1e-3, 5e-4, 2e-3, 1e-4].into_iter().enumerate() {
            let g = grads(&ours, &config, &device);
            ours = fused.step(lr, ours, g);
            let g = grads(&theirs, &config, &device);
            theirs = burn.step(lr, theirs, g);
            assert_eq!(values(&ours), values(&theirs), "step {i}");
            if i == 1 {
                // Hand over mid-run in both directions through the saved state.
                let (ours_state, burn_state) =
                    (fused.into_bytes().unwrap(), burn.into_bytes().unwrap());
                fused = PARAMS.init().from_bytes(burn_state).unwrap();
                burn = PARAMS.burn_config().init().from_bytes(ours_state).unwrap();
            }
        }
        assert_ne!(values(&ours), values(&start), "the weights did not move");
    }

    fn vec(t: &Tensor<2>) -> Vec<f32> {
        t.to_data().try_to_vec().unwrap()
    }

    /// A parameter of several kernel chunks, stepped directly: burn's values, and an input
    /// that is still shared elsewhere is copied, not written in place.
    #[test]
    fn a_large_shared_parameter_steps_as_burns_and_stays_untouched() {
        let device = Device::flex();
        // Deterministic values (the device generator is shared with concurrent tests).
        let wave = |seed: u64| {
            let values: Vec<f32> = (0..300 * 229)
                .map(|i| (i as f32 * 0.37 + seed as f32).sin() * 1.5)
                .collect();
            Tensor::<2>::from_data(TensorData::new(values, [300, 229]), &device)
        };
        let (param, kept) = (wave(1), vec(&wave(1)));
        let fused = FusedAdamW {
            params: PARAMS,
            burn: PARAMS.burn_config().build(),
        };
        let (mut ours, mut theirs) = (param.clone(), param.clone());
        let (mut ours_state, mut burn_state) = (None, None);
        for (i, lr) in [1e-2, 3e-3].into_iter().enumerate() {
            let grad = wave(10 + i as u64);
            (ours, ours_state) = fused.step(lr, ours, grad.clone(), ours_state);
            (theirs, burn_state) = fused.burn.step(lr, theirs, grad, burn_state);
            assert_eq!(vec(&ours), vec(&theirs), "step {i}");
        }
        let (ours_m, burn_m) = (ours_state.unwrap().momentum, burn_state.unwrap().momentum);
        assert_eq!(ours_m.time, burn_m.time);
        assert_eq!(vec(&ours_m.moment_2), vec(&burn_m.moment_2));
        assert_eq!(vec(&param), kept);
    }
}
