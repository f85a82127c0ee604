//! Training on a burn device other than flex (`train.device`, `train_on`): the path a GPU
//! takes — burn's composed ops instead of the fused flex kernels, the batch parts one after
//! the other, weights moved from the CPU — here on burn's ndarray CPU backend, so that it
//! runs on every machine. With `--features wgpu` and a Vulkan driver (Mesa's lavapipe is
//! one on a CPU) the same checks run on wgpu as well.

mod common;

use common::{TwoDemos, device_turn, ndarray};

use burn::tensor::Device;
use obstadiff_core::policy::Policy;
use obstadiff_policy::{DiffusionPolicy, TrainConfig, TrainReport, train, train_on};

const DEMOS: TwoDemos = common::DEMOS_16;

fn schedule(epochs: usize) -> TrainConfig {
    TrainConfig {
        batch_size: 8,
        epochs,
        lr: 1e-3,
        warmup_steps: 5,
        val_ratio: 0.5,
        progress: false,
        ..TrainConfig::default()
    }
}

/// Per-epoch training and validation losses agree within 1e-5 (relative; the backends round
/// differently: ndarray and wgpu on lavapipe were 1e-7 apart, 24 Dec).
fn assert_same_losses(a: &TrainReport, b: &TrainReport) {
    let tol = 1e-5;
    assert_eq!(a.log.len(), b.log.len());
    let mut largest = 0.0f64;
    for (x, y) in a.log.iter().zip(&b.log) {
        assert_eq!((x.epoch, x.step), (y.epoch, y.step));
        let pairs = [
            (x.train_loss, y.train_loss),
            (x.val_loss.unwrap(), y.val_loss.unwrap()),
        ];
        for (u, v) in pairs {
            assert!(
                (u - v).abs() <= tol * u.abs(),
                "epoch {}: {u} vs {v}",
                x.epoch
            );
            largest = largest.max((u - v).abs() / u.abs());
        }
    }
    eprintln!("losses at most {largest:.1e} apart (relative)");
}

/// The same seed, data and schedule train the same policy on `device` as on flex: equal
/// starting weights, the same losses over 6 epochs, and checkpoints whose sampled chunks
/// lie within 1e-4 of each other (ndarray and wgpu: 4e-6; the positions span [−1, 1]).
fn trains_like_flex(device: Device) {
    let _turn = device_turn();
    let (policy, cfg) = (DEMOS.tiny_policy(), schedule(6));
    let data = DEMOS.tob_set();
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let on_flex = train(&data, &policy, &cfg, a.path(), false).unwrap();
    let on_device = train_on(&data, &policy, &cfg, b.path(), false, device).unwrap();
    assert_same_losses(&on_flex, &on_device);
    let history = DEMOS.history(0, policy.n_obs_steps);
    let [x, y] = [&on_flex, &on_device].map(|r| {
        let mut p = DiffusionPolicy::load(&r.last_checkpoint, Some(&policy)).unwrap();
        p.predict(&history).unwrap()
    });
    let gap = x
        .poses
        .iter()
        .zip(&y.poses)
        .map(|(p, q)| (p.position - q.position).norm())
        .fold(0.0, f64::max);
    eprintln!("sampled positions at most {gap:.1e} apart");
    assert!(gap < 1e-4, "sampled positions {gap} apart");
}

/// A run started on flex resumes on `device` (the device is not part of what must match):
/// its first epochs are the flex run's, and the rest follow an uninterrupted flex run.
fn resumes_from_flex(device: Device) {
    let _turn = device_turn();
    let (policy, data) = (DEMOS.tiny_policy(), DEMOS.tob_set());
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let whole = train(&data, &policy, &schedule(4), a.path(), false).unwrap();
    let first = train(&data, &policy, &schedule(2), b.path(), false).unwrap();
    let resumed = train_on(&data, &policy, &schedule(4), b.path(), true, device).unwrap();
    assert_eq!(resumed.resumed_after, Some(2));
    assert_eq!(resumed.log[..2], first.log[..]);
    assert_same_losses(&whole, &resumed);
}

#[test]
fn training_on_ndarray_follows_flex() {
    trains_like_flex(ndarray());
}

#[test]
fn a_flex_run_resumes_on_ndarray() {
    resumes_from_flex(ndarray());
}

/// wgpu's adapter of kind `Cpu` (e.g. lavapipe, Debian's `mesa-vulkan-drivers`): `cargo test
/// -p obstadiff-policy --features wgpu --test devices`; the build takes 19 min on 2 cores,
/// so CI leaves it out.
#[cfg(feature = "wgpu")]
#[test]
fn training_on_wgpu_follows_flex() {
    let wgpu = Device::wgpu(burn::tensor::DeviceKind::Cpu);
    trains_like_flex(wgpu.clone());
    resumes_from_flex(wgpu);
}
