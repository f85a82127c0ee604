//! One DDIM denoising step (batch 1 and 4, and batch 1 with `f16` weights) and one full re-plan (encoder on 2 frames + N
//! steps) of the quick preset at batch 1, and one training step at batch 32.
//! `cargo bench -p obstadiff-policy`.

use criterion::{Criterion, criterion_group, criterion_main};
use obstadiff_policy::speed::{TrainStepBench, synthetic_frames, synthetic_policy};
use obstadiff_policy::{InferenceWeights, PolicyConfig, TrainConfig};

fn bench(c: &mut Criterion) {
    let config = PolicyConfig::quick();
    let mut policy = synthetic_policy(&config).unwrap();
    let (tobs, poses) = synthetic_frames(&config, config.n_obs_steps, 1);
    let poses: Vec<f32> = poses.iter().flatten().copied().collect();
    let cond = policy.condition(&tobs, &poses, 1).unwrap();
    let mut x = policy.initial_noise(1);
    c.bench_function("quick/ddim_step_b1", |b| {
        b.iter(|| policy.denoise_step(&cond, &mut x, 50).unwrap())
    });
    // The same step with the convolution weights stored as half floats.
    let half = PolicyConfig {
        inference_weights: InferenceWeights::F16,
        ..config.clone()
    };
    let mut half_policy = synthetic_policy(&half).unwrap();
    let half_cond = half_policy.condition(&tobs, &poses, 1).unwrap();
    c.bench_function("quick/ddim_step_b1_f16", |b| {
        b.iter(|| half_policy.denoise_step(&half_cond, &mut x, 50).unwrap())
    });
    // Batched trials: 4 sequences share one pass over the weights.
    let (tobs4, poses4) = synthetic_frames(&config, 4 * config.n_obs_steps, 2);
    let poses4: Vec<f32> = poses4.iter().flatten().copied().collect();
    let cond4 = policy.condition(&tobs4, &poses4, 4).unwrap();
    let mut x4 = policy.initial_noise(4);
    c.bench_function("quick/ddim_step_b4", |b| {
        b.iter(|| policy.denoise_step(&cond4, &mut x4, 50).unwrap())
    });
    c.bench_function("quick/encoder_b1", |b| {
        b.iter(|| policy.condition(&tobs, &poses, 1).unwrap())
    });
    let mut group = c.benchmark_group("quick/replan_b1");
    group.sample_size(10);
    for steps in [16usize, 100] {
        policy.set_inference_steps(steps).unwrap();
        group.bench_function(format!("{steps}_steps"), |b| {
            b.iter(|| policy.plan(&tobs, &poses, 1).unwrap())
        });
    }
    group.finish();

    let mut group = c.benchmark_group("quick/train_step_b32");
    group.sample_size(10);
    let mut step = TrainStepBench::new(&config, &TrainConfig::default()).unwrap();
    group.bench_function("96x128", |b| b.iter(|| step.step().unwrap()));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
