//! Probe of the two-demonstration overfit (tests/training.rs): trains on the test's two
//! synthetic demonstrations (already in normalised units) with its own loop — no EMA, no
//! normaliser, no checkpoints — and reports the ε-MSE per diffusion step k over every
//! training window (fixed noise; the x0-MSE with `PRED=sample`), and the DDIM samples'
//! largest position error (10 and 100 steps, 4 seeds).
//!
//! With `PRED=sample` the U-Net predicts the clean actions instead of the noise
//! (`policy.prediction_type = "sample"`).
//!
//! With `UNET_ONLY=1` the encoder is bypassed: the U-Net is conditioned on the two
//! normalised poses and a one-hot episode code, an ideal condition. At k = 99 the exact
//! answer ε = x_k/√(1 − ᾱ) ≈ x_k does not depend on the condition at all, so the ε-MSE
//! there measures how well the net has fitted that near-identity.
//!
//! `cargo run --release -p obstadiff-policy --example overfit_probe -- [steps] [lr] [batch] [dims]`
//! (defaults 1500, 1e-3, 8, 64,128).

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::Device;
use obstadiff_core::sampler::{SequenceSampler, SequenceSpec};
use obstadiff_policy::model::{Batch, DiffusionModel};
use obstadiff_policy::normalizer::{MinMax, Normalizer};
use obstadiff_policy::resnet::Crop;
use obstadiff_policy::scheduler::{NoiseSchedule, PredictionType};
use obstadiff_policy::train::cosine_lr;
use obstadiff_policy::{DiffusionPolicy, PolicyConfig};
use rand::seq::SliceRandom;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const H: usize = 16;
const W: usize = 16;
const LEN: usize = 24;

fn demo_tob(episode: usize) -> Vec<f32> {
    let mut t = vec![0.0f32; 4 * H * W];
    for y in 0..H {
        for x in 0..W {
            let target = if episode == 0 { x < 4 } else { x >= W - 4 } && (6..10).contains(&y);
            t[y * W + x] = if target { 0.0 } else { 1.0 };
            t[2 * H * W + y * W + x] = if target { 1.0 } else { 0.0 };
            t[3 * H * W + y * W + x] = 0.5;
        }
    }
    t
}

/// Normalised action: x ramp 0 → ±1, y −1 / +1, the rest 0 (what the min–max normaliser
/// makes of the test's demonstrations).
fn demo_action(episode: usize, i: usize) -> [f32; 7] {
    let s = i as f32 / (LEN - 1) as f32;
    let sign = if episode == 0 { 1.0 } else { -1.0 };
    [
        sign * s,
        if episode == 0 { -1.0 } else { 1.0 },
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ]
}

struct Data {
    sampler: SequenceSampler,
}

impl Data {
    fn window(&self, s: usize) -> (usize, Vec<usize>) {
        let frames = self.sampler.frames(s).unwrap();
        let ep = frames[0] / LEN;
        (ep, frames.iter().map(|f| f % LEN).collect())
    }

    fn batch(
        &self,
        samples: &[usize],
        noise: &[Vec<f32>],
        ks: &[usize],
        sch: &NoiseSchedule,
    ) -> Batch {
        let mut b = Batch {
            size: samples.len(),
            tobs: Vec::new(),
            poses: Vec::new(),
            actions: Vec::new(),
            noisy_actions: Vec::new(),
            noise: Vec::new(),
            timesteps: ks.to_vec(),
        };
        for (j, &s) in samples.iter().enumerate() {
            let (ep, idx) = self.window(s);
            for &i in &idx[..2] {
                b.tobs.extend(demo_tob(ep));
                b.poses.extend(demo_action(ep, i.saturating_sub(1)));
            }
            let mut a: Vec<f32> = idx.iter().flat_map(|&i| demo_action(ep, i)).collect();
            b.actions.extend_from_slice(&a);
            sch.add_noise(&mut a, &noise[j], ks[j]);
            b.noisy_actions.extend(a);
            b.noise.extend(noise[j].iter().copied());
        }
        b
    }
}

/// The training batches of both probes: windows in reshuffled epochs, fresh noise and
/// diffusion steps, all from one generator seeded with 0.
struct Draws {
    rng: ChaCha8Rng,
    order: Vec<usize>,
    n: usize,
}

impl Draws {
    fn new(n: usize) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(0),
            order: Vec::new(),
            n,
        }
    }

    fn next(&mut self, data: &Data, sch: &NoiseSchedule, bs: usize) -> Batch {
        if self.order.len() < bs {
            let mut o: Vec<usize> = (0..self.n).collect();
            o.shuffle(&mut self.rng);
            self.order.extend(o);
        }
        let samples: Vec<usize> = self.order.drain(..bs).collect();
        let noise: Vec<Vec<f32>> = (0..bs)
            .map(|_| {
                (0..16 * 7)
                    .map(|_| self.rng.sample(StandardNormal))
                    .collect()
            })
            .collect();
        let ks: Vec<usize> = (0..bs).map(|_| self.rng.random_range(0..100)).collect();
        data.batch(&samples, &noise, &ks, sch)
    }
}

fn scalar(t: burn::tensor::Tensor<1>) -> f64 {
    let v: Vec<f32> = t.into_data().try_to_vec().unwrap();
    v[0] as f64
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(1500);
    let lr: f64 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(1e-3);
    let bs: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(8);
    let dims: Vec<usize> = args
        .get(4)
        .map(|s| s.split(',').map(|d| d.parse().unwrap()).collect())
        .unwrap_or(vec![64, 128]);
    let config = PolicyConfig {
        obs_height: H,
        obs_width: W,
        mask_channels: 16,
        depth_channels: 16,
        down_dims: dims,
        step_embed_dim: 32,
        num_inference_steps: 10,
        prediction_type: prediction(),
        ..PolicyConfig::default()
    };
    let spec = SequenceSpec::diffusion_policy(16, 2, 8);
    let data = Data {
        sampler: SequenceSampler::new(&[LEN as u64, 2 * LEN as u64], &[0, 1], spec).unwrap(),
    };
    let sch = NoiseSchedule::squaredcos_cap_v2(100).unwrap();
    let ad = Device::flex().autodiff();
    let plain = Device::flex();
    if std::env::var("UNET_ONLY").is_ok() {
        unet_only(&config, &data, &sch, steps, lr, bs);
        return;
    }
    let mut model = DiffusionModel::new(&config, &ad).unwrap();
    let mut optim = AdamWConfig::new()
        .with_beta_1(0.95)
        .with_epsilon(1e-8)
        .with_weight_decay(1e-6)
        .init();
    let n = data.sampler.len();
    let mut draws = Draws::new(n);
    let started = Instant::now();
    let mut window_loss = 0.0;
    for step in 0..steps {
        let b = draws.next(&data, &sch, bs);
        let loss = model.loss(&b, &config, &ad, Crop::Center).unwrap();
        window_loss += scalar(loss.clone().inner());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cosine_lr(lr, step, 20, steps), model, grads);
        if (step + 1) % 100 == 0 {
            println!(
                "step {} loss {:.4} ({:.1} s)",
                step + 1,
                window_loss / 100.0,
                started.elapsed().as_secs_f64()
            );
            window_loss = 0.0;
        }
    }
    // ε-MSE per k over all windows with fixed noise.
    let eval = model.valid();
    let mut erng = ChaCha8Rng::seed_from_u64(99);
    let all: Vec<usize> = (0..n).collect();
    let noise: Vec<Vec<f32>> = (0..n)
        .map(|_| (0..16 * 7).map(|_| erng.sample(StandardNormal)).collect())
        .collect();
    for k in [0, 10, 30, 50, 70, 80, 90, 95, 99] {
        let b = data.batch(&all, &noise, &vec![k; n], &sch);
        let l = scalar(eval.loss(&b, &config, &plain, Crop::Center).unwrap());
        println!("k {k:3}: mse {l:.5}");
    }
    // DDIM samples of each episode's first window against the demonstration.
    let identity = MinMax {
        min: vec![-1.0; 7],
        max: vec![1.0; 7],
        scale: vec![1.0; 7],
        offset: vec![0.0; 7],
    };
    let normalizer = Normalizer {
        action: identity.clone(),
        ee_pose: identity,
        joints: None,
    };
    let mut policy = DiffusionPolicy::new(eval, config.clone(), normalizer, plain).unwrap();
    for steps in [10, 100] {
        policy.set_inference_steps(steps).unwrap();
        for ep in 0..2 {
            let mut worst = 0.0f32;
            for seed in 0..4 {
                policy.reseed(seed);
                let mut tobs = demo_tob(ep);
                tobs.extend(demo_tob(ep));
                let mut poses = demo_action(ep, 0).to_vec();
                poses.extend(demo_action(ep, 0));
                let x = policy.plan(&tobs, &poses, 1).unwrap();
                for (k, a) in x.chunks(7).enumerate() {
                    let want = demo_action(ep, k.saturating_sub(1));
                    for d in 0..3 {
                        worst = worst.max((a[d] - want[d]).abs());
                    }
                }
            }
            println!("DDIM {steps}: episode {ep}: largest position error {worst:.3} (4 seeds)");
        }
    }
}

/// The U-Net alone, conditioned on the two normalised poses and a one-hot episode code.
fn unet_only(
    config: &PolicyConfig,
    data: &Data,
    sch: &NoiseSchedule,
    steps: usize,
    lr: f64,
    bs: usize,
) {
    use burn::tensor::{Tensor, TensorData};
    use obstadiff_policy::unet::{ConditionalUnet1d, UnetConfig};
    let ad = Device::flex().autodiff();
    ad.seed(0);
    let uc = UnetConfig {
        input_dim: 7,
        global_cond_dim: 16,
        step_embed_dim: config.step_embed_dim,
        down_dims: config.down_dims.clone(),
        kernel_size: 5,
        n_groups: 8,
    };
    let mut net = ConditionalUnet1d::new(&uc, &ad);
    let mut optim = AdamWConfig::new()
        .with_beta_1(0.95)
        .with_epsilon(1e-8)
        .with_weight_decay(1e-6)
        .init();
    let cond_of = |b: &Batch, dev: &Device| {
        let mut c = Vec::new();
        for i in 0..b.size {
            c.extend_from_slice(&b.poses[i * 14..(i + 1) * 14]);
            // The episode from the pose's y (−1 in episode 0, +1 in episode 1).
            let y = b.poses[i * 14 + 1];
            c.extend_from_slice(if y < 0.0 { &[1.0, 0.0] } else { &[0.0, 1.0] });
        }
        Tensor::<2>::from_data(TensorData::new(c, [b.size, 16]), dev)
    };
    let n = data.sampler.len();
    let mut draws = Draws::new(n);
    let started = Instant::now();
    let mut wl = 0.0;
    for step in 0..steps {
        let b = draws.next(data, sch, bs);
        let x = Tensor::<3>::from_data(TensorData::new(b.noisy_actions.clone(), [bs, 16, 7]), &ad);
        let e = Tensor::<3>::from_data(TensorData::new(target(&b), [bs, 16, 7]), &ad);
        let loss = (net.forward(x, &b.timesteps, cond_of(&b, &ad)) - e)
            .square()
            .mean();
        wl += scalar(loss.clone().inner());
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(cosine_lr(lr, step, 20, steps), net, grads);
        if (step + 1) % 100 == 0 {
            println!(
                "step {} loss {:.4} ({:.1} s)",
                step + 1,
                wl / 100.0,
                started.elapsed().as_secs_f64()
            );
            wl = 0.0;
        }
    }
    let plain = Device::flex();
    let net = net.valid();
    let mut erng = ChaCha8Rng::seed_from_u64(99);
    let all: Vec<usize> = (0..n).collect();
    let noise: Vec<Vec<f32>> = (0..n)
        .map(|_| (0..112).map(|_| erng.sample(StandardNormal)).collect())
        .collect();
    for k in [0, 10, 30, 50, 70, 80, 90, 95, 99] {
        let b = data.batch(&all, &noise, &vec![k; n], sch);
        let x =
            Tensor::<3>::from_data(TensorData::new(b.noisy_actions.clone(), [n, 16, 7]), &plain);
        let e = Tensor::<3>::from_data(TensorData::new(target(&b), [n, 16, 7]), &plain);
        let l = scalar(
            (net.forward(x, &b.timesteps, cond_of(&b, &plain)) - e)
                .square()
                .mean(),
        );
        println!("k {k:3}: mse {l:.5}");
    }
    ddim_report(sch, |x: &[f32], t: usize, ep: usize| {
        let xt = Tensor::<3>::from_data(TensorData::new(x.to_vec(), [1, 16, 7]), &plain);
        let mut c: Vec<f32> = demo_action(ep, 0).to_vec();
        c.extend(demo_action(ep, 0));
        c.extend_from_slice(if ep == 0 { &[1.0, 0.0] } else { &[0.0, 1.0] });
        let c = Tensor::<2>::from_data(TensorData::new(c, [1, 16]), &plain);
        net.forward(xt, &[t], c)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    });
}

/// `PRED=sample`: the U-Net predicts the clean actions (`policy.prediction_type`).
fn sample_pred() -> bool {
    std::env::var("PRED").is_ok_and(|p| p == "sample")
}

fn prediction() -> PredictionType {
    if sample_pred() {
        PredictionType::Sample
    } else {
        PredictionType::Epsilon
    }
}

/// The training target: the noise, or with `PRED=sample` the clean actions.
fn target(b: &Batch) -> Vec<f32> {
    if sample_pred() {
        b.actions.clone()
    } else {
        b.noise.clone()
    }
}
/// DDIM (10 and 100 steps, 4 seeds) from each episode's first-window conditioning: the
/// largest position error against the demonstration.
fn ddim_report(sch: &NoiseSchedule, eps: impl Fn(&[f32], usize, usize) -> Vec<f32>) {
    use obstadiff_policy::scheduler::{Scheduler, SchedulerKind};
    for n in [10, 100] {
        let sched = Scheduler::new(sch.clone(), SchedulerKind::Ddim, prediction(), n).unwrap();
        for ep in 0..2 {
            let truth: Vec<f32> = (0..16usize)
                .flat_map(|k| demo_action(ep, k.saturating_sub(1)))
                .collect();
            let mut worst = 0.0f32;
            for seed in 0..4 {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let mut x: Vec<f32> = (0..112).map(|_| rng.sample(StandardNormal)).collect();
                for (i, &t) in sched.timesteps.iter().enumerate() {
                    let e = eps(&x, t, ep);
                    sched.step(&e, i, &mut x, &mut rng);
                }
                for (a, b) in x.chunks(7).zip(truth.chunks(7)) {
                    for d in 0..3 {
                        worst = worst.max((a[d] - b[d]).abs());
                    }
                }
            }
            println!("DDIM {n}: episode {ep}: largest position error {worst:.3} (4 seeds)");
        }
    }
}
