//! Finite-difference check of every parameter's gradient in the full model (structured
//! encoder + U-Net) on the ε-prediction loss: for each parameter tensor, the directional
//! derivative along a random ±1 direction from autodiff vs a central difference.
//!
//! Measured (12 Dec): every U-Net tensor agrees to ≤ 1.4e-1 relative, almost all to ≤ 1e-2
//! (FiLM `cond_encoder`, step MLP, transposed conv included; the 1.4e-1 is a GroupNorm β
//! whose derivative is 1e-4); the encoder's mostly to 5–10 % (ReLU kinks under the ±1e-3
//! step; one near-zero GroupNorm γ derivative, 7e-4, to 46 %). Gradients reach every
//! parameter with the right sign and size.
//!
//! `cargo run --release -p obstadiff-policy --example grad_check`

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Distribution, Tensor};
use obstadiff_policy::PolicyConfig;
use obstadiff_policy::model::{Batch, DiffusionModel};
use obstadiff_policy::resnet::Crop;

struct Names {
    path: Vec<String>,
    out: Vec<(String, ParamId, usize, usize)>,
}

impl ModuleVisitor for Names {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
        let n = p.val().shape().num_elements();
        self.out.push((self.path.join("."), p.id, n, D));
    }
}

/// Adds `h · dir` to the parameter `id`.
struct Shift<'a> {
    id: ParamId,
    dir: &'a Tensor<1>,
    h: f32,
}

impl ModuleMapper for Shift<'_> {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if p.id != self.id {
            return p;
        }
        let (dir, h) = (self.dir.clone(), self.h);
        p.map(|t| {
            let dims = t.dims();
            t + dir.reshape(dims).mul_scalar(h)
        })
    }
}

fn batch(config: &PolicyConfig, b: usize) -> Batch {
    let frame = 4 * config.obs_height * config.obs_width;
    let n = b * config.horizon * 7;
    let wave = |i: usize, f: f32| (i as f32 * f).sin();
    Batch {
        size: b,
        tobs: (0..b * 2 * frame)
            .map(|i| 0.5 + 0.5 * wave(i, 0.731))
            .collect(),
        poses: (0..b * 2 * 7).map(|i| wave(i, 1.37)).collect(),
        actions: (0..n).map(|i| wave(i, 0.251)).collect(),
        noisy_actions: (0..n).map(|i| wave(i, 0.377)).collect(),
        noise: (0..n).map(|i| wave(i, 0.113) * 1.3).collect(),
        timesteps: (0..b).map(|i| (i * 37) % 100).collect(),
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
    v[0] as f64
}

fn main() {
    let config = PolicyConfig {
        obs_height: 16,
        obs_width: 16,
        mask_channels: 16,
        depth_channels: 16,
        down_dims: vec![16, 32],
        step_embed_dim: 16,
        ..PolicyConfig::default()
    };
    let plain = Device::flex();
    let ad = plain.clone().autodiff();
    let model = DiffusionModel::new(&config, &ad).unwrap();
    let b = batch(&config, 4);
    let loss = model.loss(&b, &config, &ad, Crop::Center).unwrap();
    let grads = GradientsParams::from_grads(loss.backward(), &model);
    let base = model.valid();
    let mut names = Names {
        path: Vec::new(),
        out: Vec::new(),
    };
    base.visit(&mut names);
    let grad_of = |id: ParamId, n: usize, rank: usize| -> Option<Tensor<1>> {
        match rank {
            1 => grads.get::<1>(id),
            2 => grads.get::<2>(id).map(|g| g.reshape([n])),
            3 => grads.get::<3>(id).map(|g| g.reshape([n])),
            _ => grads.get::<4>(id).map(|g| g.reshape([n])),
        }
    };
    for (name, id, n, rank) in &names.out {
        let dir = Tensor::<1>::random([*n], Distribution::Uniform(-1.0, 1.0), &plain).sign();
        let analytic = grad_of(*id, *n, *rank).map_or(0.0, |g| scalar((g * dir.clone()).sum()));
        let h = 1e-3;
        let at = |h: f32| {
            let m = base.clone().map(&mut Shift {
                id: *id,
                dir: &dir,
                h,
            });
            scalar(m.loss(&b, &config, &plain, Crop::Center).unwrap())
        };
        let numeric = (at(h) - at(-h)) / (2.0 * h as f64);
        let rel = (analytic - numeric).abs() / analytic.abs().max(numeric.abs()).max(1e-4);
        println!("{name:60} n={n:6} autodiff {analytic:+.5e} fd {numeric:+.5e} rel {rel:.3}");
    }
}
