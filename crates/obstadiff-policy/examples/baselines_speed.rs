//! Parameter counts and batch-1 forward times of the baselines' networks at the quick
//! preset's 96×128 (and the paper's 240×320): ResNet-18, DP's ResNet condition (2 frames),
//! ACT inference; plus ACT training samples/s at batch 8.
//!
//! `cargo run --release -p obstadiff-policy --example baselines_speed`

use std::time::Instant;

use burn::module::Module;
use burn::optim::{AdamWConfig, GradientsParams};
use burn::tensor::{Device, Tensor};
use obstadiff_policy::act::{ActConfig, ActModel};
use obstadiff_policy::resnet::{
    Crop, DpResnetEncoder, ImageInput, ObsEncoder, Resnet18, ResnetConfig,
};

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f(); // warm-up
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let device = Device::flex();
    let rgb = Resnet18::new(ResnetConfig::resnet18(3), &device)?;
    let tob = Resnet18::new(ResnetConfig::resnet18(4), &device)?;
    println!(
        "resnet18 params: 3 ch {}, 4 ch {}",
        rgb.num_params(),
        tob.num_params()
    );
    let act_rgb = ActModel::new(&ActConfig::quick(), &device)?;
    let act_tob_config = ActConfig {
        image_input: ImageInput::Tob,
        ..ActConfig::quick()
    };
    let act_tob = ActModel::new(&act_tob_config, &device)?;
    println!(
        "act params: rgb {}, tob {}",
        act_rgb.num_params(),
        act_tob.num_params()
    );
    for (h, w, runs) in [(96usize, 128usize, 20usize), (240, 320, 5)] {
        let x = Tensor::<4>::ones([1, 3, h, w], &device);
        let ms = median_ms(runs, || {
            let _ = rgb.pooled(x.clone()).into_data();
        });
        println!("{h}x{w}: resnet18 pooled, batch 1: {ms:.1} ms");
        let enc = ObsEncoder::Resnet(DpResnetEncoder::new(ResnetConfig::resnet18(3), &device)?);
        let frames = Tensor::<4>::ones([2, 3, h, w], &device);
        let poses = Tensor::<2>::zeros([2, 7], &device);
        let ms = median_ms(runs, || {
            let _ = enc
                .global_cond(frames.clone(), poses.clone(), 1, Crop::Center)
                .map(|c| c.into_data());
        });
        println!("{h}x{w}: DP ResNet condition (T_o = 2 frames, centre crop), batch 1: {ms:.1} ms");
        let config = ActConfig {
            obs_height: h,
            obs_width: w,
            ..ActConfig::default()
        };
        let act = ActModel::new(&config, &device)?;
        let state = Tensor::<2>::zeros([1, 7], &device);
        let ms = median_ms(runs, || {
            let _ = act
                .forward(x.clone(), state.clone(), None, None)
                .actions
                .into_data();
        });
        println!("{h}x{w}: ACT inference (z = 0), batch 1: {ms:.1} ms");
    }
    // ACT training throughput, batch 8 at 96×128.
    let ad = device.clone().autodiff();
    let config = ActConfig::quick();
    let mut model = ActModel::new(&config, &ad)?;
    let mut optim = AdamWConfig::new()
        .with_epsilon(1e-8)
        .with_weight_decay(1e-4)
        .init();
    let b = 8;
    let mut step = || {
        let images = Tensor::<4>::ones([b, 3, 96, 128], &ad);
        let state = Tensor::<2>::zeros([b, 7], &ad);
        let actions = Tensor::<3>::zeros([b, 16, 7], &ad);
        let noise = Tensor::<2>::zeros([b, 32], &ad);
        let loss = model.loss(images, state, actions, Some(noise), 10.0);
        let grads = GradientsParams::from_grads(loss.total.backward(), &model);
        model = optim.step(1e-5, model.clone(), grads);
    };
    let ms = median_ms(3, &mut step);
    println!(
        "96x128: ACT training step, batch 8: {ms:.0} ms ({:.1} samples/s)",
        b as f64 * 1e3 / ms
    );
    Ok(())
}
