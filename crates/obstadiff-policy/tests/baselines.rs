//! The DP baselines of Table 1 (issue 7: "each baseline overfits a 2-demo dataset"):
//! DP(RGB) and DP(TOB) — the diffusion U-Net conditioned by the GroupNorm ResNet-18
//! (`encoder = "resnet18"`, base width 16 here) — learn both demonstrations of the shared
//! fixture. ACT's overfit test is in `act.rs`.

mod common;

use common::{TwoDemos, device_turn, diffusion_overfit_schedule};
use obstadiff_core::policy::Policy;
use obstadiff_policy::config::EncoderKind;
use obstadiff_policy::resnet::ImageInput;
use obstadiff_policy::scheduler::PredictionType;
use obstadiff_policy::{DiffusionPolicy, PolicyConfig, TrainingSet, train};

const DEMOS: TwoDemos = common::DEMOS_16;

/// The ObstaDiff overfit test's U-Net (tests/training.rs: widths [64, 128], step embedding
/// 32, 10 DDIM steps) over a ResNet-18 of base width 16 reading `image_input`.
fn dp_policy(image_input: ImageInput) -> PolicyConfig {
    PolicyConfig {
        obs_height: DEMOS.height,
        obs_width: DEMOS.width,
        encoder: EncoderKind::Resnet18,
        image_input,
        resnet_base_width: 16,
        down_dims: vec![64, 128],
        step_embed_dim: 32,
        num_inference_steps: 10,
        prediction_type: PredictionType::Sample,
        ..PolicyConfig::default()
    }
}

/// Training loss falls ≥ 10× and the DDIM samples (EMA weights of the `last` checkpoint,
/// centre crop) from each demonstration's first frame lie within 0.1 of its positions, on
/// the schedule of the ObstaDiff overfit test (1000 steps, clean-action prediction).
///
/// Measured (12 Dec, 1000 steps, the same in the dev and release profiles): DP(RGB) loss
/// 0.301 → 1.22e-4 (÷2467), largest position errors 0.077 / 0.088 (episodes 0 / 1); DP(TOB)
/// 0.236 → 9.85e-5 (÷2399), errors 0.077 / 0.081; about 4.5 min per test in the dev profile
/// on the 2 busy cores (a ResNet step costs more than a structured-encoder step). Before the
/// encoder scaled its pooled feature by `1/√D` (resnet.rs, "Feature scale") both failed at
/// 0.43–0.61 (loss ÷77): the network told the episodes apart from the image but ignored the
/// pose, i.e. where on the x ramp the first frame is, so the samples followed a phase chosen
/// by the noise seed.
fn overfits(data: &TrainingSet, policy: &PolicyConfig) {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let report = train(
        data,
        policy,
        &diffusion_overfit_schedule(),
        dir.path(),
        false,
    )
    .unwrap();
    let losses: Vec<f64> = report.log.iter().map(|r| r.train_loss).collect();
    eprintln!("{:?}: {losses:?}", policy.image_input);
    let (first, last) = (losses[0], losses[losses.len() - 1]);
    assert!(
        last * 10.0 <= first,
        "loss fell only from {first} to {last}"
    );
    let mut p = DiffusionPolicy::load(&report.last_checkpoint, Some(policy)).unwrap();
    let offset = policy.n_obs_steps - 1;
    let errors: Vec<f32> = (0..2)
        .map(|ep| {
            let chunk = p.predict(&DEMOS.history(ep, policy.n_obs_steps)).unwrap();
            assert_eq!(chunk.poses.len(), policy.horizon);
            for pose in &chunk.poses {
                assert!((pose.rotation.quaternion().norm() - 1.0).abs() < 1e-9);
            }
            DEMOS.worst_position_error(ep, &chunk.poses, offset)
        })
        .collect();
    eprintln!(
        "{:?}: largest position errors {errors:?}",
        policy.image_input
    );
    assert!(
        errors.iter().all(|&e| e < 0.1),
        "position errors {errors:?}"
    );
}

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn dp_rgb_overfits_two_demonstrations() {
    overfits(&DEMOS.rgb_set(), &dp_policy(ImageInput::Rgb));
}

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn dp_tob_overfits_two_demonstrations() {
    overfits(&DEMOS.tob_set(), &dp_policy(ImageInput::Tob));
}
