//! ACT: shapes in training and inference, KL, parameter count, checkpoint round trip,
//! resume, and overfitting two demonstrations.

use std::path::Path;

mod common;

use burn::module::{Module, ModuleMapper, Param};
use burn::tensor::{Device, Tensor, TensorData};
use common::{TwoDemos, device_turn, ndarray};
use obstadiff_core::frame::RgbImage;
use obstadiff_core::policy::Policy;
use obstadiff_policy::Error;
use obstadiff_policy::act::checkpoint::ActMeta;
use obstadiff_policy::act::data::{ActNormalizer, MeanStd};
use obstadiff_policy::act::model::kl_divergence;
use obstadiff_policy::act::{
    ActConfig, ActModel, ActPolicy, ActTrainConfig, train_act, train_act_on,
};
use obstadiff_policy::checkpoint::{checkpoint_bytes, model_from_bytes};
use obstadiff_policy::resnet::ImageInput;

const H: usize = 32;
const W: usize = 32;
/// The fixture of the training tests.
const DEMOS: TwoDemos = TwoDemos {
    height: H,
    width: W,
    len: 40,
};

fn tiny(h: usize, w: usize) -> ActConfig {
    ActConfig {
        image_input: ImageInput::Tob,
        obs_height: h,
        obs_width: w,
        resnet_base_width: 16,
        dim_model: 32,
        n_heads: 4,
        dim_feedforward: 64,
        n_vae_encoder_layers: 2,
        n_encoder_layers: 2,
        n_decoder_layers: 1,
        latent_dim: 8,
        ..ActConfig::default()
    }
}

#[test]
fn forward_shapes_in_training_and_inference() {
    let _turn = device_turn();
    let device = Device::flex();
    let config = tiny(64, 96); // 2×3 feature-map tokens
    let model = ActModel::new(&config, &device).unwrap();
    let images = Tensor::<4>::ones([3, 4, 64, 96], &device);
    let state = Tensor::<2>::zeros([3, 7], &device);
    let actions = Tensor::<3>::zeros([3, 16, 7], &device);
    let noise = Tensor::<2>::ones([3, 8], &device);
    let train = model.forward(images.clone(), state.clone(), Some(actions), Some(noise));
    assert_eq!(train.actions.dims(), [3, 16, 7]);
    let (mu, logvar) = train.posterior.unwrap();
    assert_eq!(mu.dims(), [3, 8]);
    assert_eq!(logvar.dims(), [3, 8]);
    let infer = model.forward(images, state, None, None);
    assert_eq!(infer.actions.dims(), [3, 16, 7]);
    assert!(infer.posterior.is_none());
}

#[test]
fn kl_is_zero_at_the_prior_and_grows_with_the_mean() {
    let _turn = device_turn();
    let device = Device::flex();
    let zeros = Tensor::<2>::zeros([4, 32], &device);
    let kl: Vec<f32> = kl_divergence(zeros.clone(), zeros.clone())
        .into_data()
        .try_to_vec()
        .unwrap();
    assert_eq!(kl, vec![0.0]);
    // KL(N(1, 1) ‖ N(0, 1)) = 1/2 per dimension.
    let kl: Vec<f32> = kl_divergence(zeros.clone().add_scalar(1.0), zeros)
        .into_data()
        .try_to_vec()
        .unwrap();
    assert!((kl[0] - 16.0).abs() < 1e-4, "{kl:?}");
}

/// Transformer layers: MHA 4(d²+d), FFN 2·d·ff + ff + d, LayerNorm 2d; 4 + 4 encoder layers
/// (CVAE and observation), 1 decoder layer (2 MHA, 3 norms); the projections, embeddings
/// and ResNet-18 (11 176 512 with 3 channels) — LeRobot's ACT has ≈ 51.6 M.
#[test]
fn full_size_act_parameter_count() {
    let _turn = device_turn();
    let device = Device::flex();
    let (d, ff, l, chunk) = (512usize, 3200usize, 32usize, 16usize);
    let mha = 4 * (d * d + d);
    let ffn = 2 * d * ff + ff + d;
    let enc = mha + ffn + 4 * d;
    let dec = 2 * mha + ffn + 6 * d;
    let rest = d
        + 2 * (7 * d + d)
        + (d * 2 * l + 2 * l)
        + (512 * d + d)
        + (l * d + d)
        + (7 * d + d)
        + 2 * d
        + 2 * d
        + chunk * d
        + (7 * d + 7);
    let expected = 8 * enc + dec + rest + 11_176_512;
    assert_eq!(expected, 51_565_831);
    let model = ActModel::new(&ActConfig::default(), &device).unwrap();
    assert_eq!(model.num_params(), expected);
}

struct Shift;
impl ModuleMapper for Shift {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        p.map(|t| t.add_scalar(0.01))
    }
}

fn unit_normalizer() -> ActNormalizer {
    let m = MeanStd {
        mean: vec![0.0; 7],
        std: vec![1.0; 7],
    };
    ActNormalizer {
        action: m.clone(),
        ee_pose: m,
    }
}

#[test]
fn saved_weights_are_the_loaded_weights() {
    let _turn = device_turn();
    let device = Device::flex();
    let config = tiny(H, W);
    let model = ActModel::new(&config, &device).unwrap().map(&mut Shift);
    let meta = ActMeta {
        config: config.clone(),
        train: Some(ActTrainConfig::default()),
        normalizer: unit_normalizer(),
    };
    let bytes = checkpoint_bytes(&model, &meta).unwrap();
    let (loaded, meta2) =
        model_from_bytes(Path::new("x"), bytes.clone(), Some(&config), &device).unwrap();
    assert_eq!(meta2, meta);
    let out = |m: &ActModel| -> Vec<f32> {
        let images = Tensor::<4>::from_data(
            TensorData::new(
                (0..4 * H * W)
                    .map(|i| (i % 7) as f32 / 7.0)
                    .collect::<Vec<f32>>(),
                [1, 4, H, W],
            ),
            &device,
        );
        let state = Tensor::<2>::ones([1, 7], &device);
        m.forward(images, state, None, None)
            .actions
            .into_data()
            .try_to_vec()
            .unwrap()
    };
    assert_eq!(out(&model), out(&loaded));
    assert_ne!(out(&ActModel::new(&config, &device).unwrap()), out(&loaded));
    let other = ActConfig {
        dim_feedforward: 128,
        ..config
    };
    let err = model_from_bytes(Path::new("x"), bytes, Some(&other), &device).unwrap_err();
    assert!(matches!(err, Error::ConfigMismatch { .. }));
    assert!(err.to_string().contains("dim_feedforward"), "{err}");
}

fn quick_train(epochs: usize) -> ActTrainConfig {
    ActTrainConfig {
        epochs,
        batch_size: 4,
        lr: 1e-3,
        val_ratio: 0.0,
        progress: false,
        ..ActTrainConfig::default()
    }
}

const RUN_FILES: [&str; 6] = [
    "best.safetensors",
    "last.safetensors",
    "resume.bin",
    "train_log.csv",
    "config.toml",
    "normalizer.json",
];

/// The overfit test's fixture: the training tests' demonstrations at 16×16 (ResNet-18's
/// feature map is then one token).
const OVERFIT: TwoDemos = TwoDemos {
    height: 16,
    width: 16,
    len: 40,
};

/// A tiny ACT (width 32, one layer in each of the CVAE encoder, encoder and decoder, latent
/// 8, dropout off; 16×16 images; AdamW lr 1e-3 instead of the full model's 1e-5, batch 16)
/// learns both demonstrations in 200 epochs (800 steps): the loss falls at least 10× and the
/// chunk predicted from each episode's first frame (best checkpoint, `z = 0`) is within 0.1
/// (5 % of the x range) of the demonstrated positions.
///
/// Measured with this config (worst position error of the best checkpoint, episodes 0/1):
/// 0.57/0.56 after 25 epochs, 0.06/0.06 after 100, between 0.036 and 0.095 from there to
/// 300 epochs, 0.047/0.045 at 200. At batch 4 the same error stayed 0.08–0.18 up to 150
/// epochs (the step noise of a constant lr 1e-3).
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn tiny_act_overfits_two_demonstrations() {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let config = ActConfig {
        dropout: 0.0,
        n_vae_encoder_layers: 1,
        n_encoder_layers: 1,
        ..tiny(OVERFIT.height, OVERFIT.width)
    };
    let train = ActTrainConfig {
        batch_size: 16,
        ..quick_train(200)
    };
    let report = train_act(&OVERFIT.tob_set(), &config, &train, dir.path(), false).unwrap();
    let first = report.log[0].train_loss;
    assert!(
        report.best_loss * 10.0 <= first,
        "loss fell only from {first} to {}",
        report.best_loss
    );
    let mut policy = ActPolicy::load(&report.best_checkpoint, Some(&config)).unwrap();
    assert_eq!(policy.n_obs_steps(), 1);
    for ep in 0..2 {
        let chunk = policy.predict(&OVERFIT.history(ep, 1)).unwrap();
        assert_eq!(chunk.poses.len(), 16);
        for p in &chunk.poses {
            assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-9);
        }
        let worst = OVERFIT.worst_position_error(ep, &chunk.poses, 0);
        eprintln!("episode {ep}: worst position error {worst:.4}");
        assert!(worst < 0.1, "episode {ep}: worst position error {worst}");
    }
}

/// Five epochs: the loss falls at least 5×, every run file is written, a resumed run
/// continues the log, a changed config is named.
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn training_falls_writes_its_files_and_resumes() {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let config = tiny(H, W);
    let data = DEMOS.tob_set();
    let first = train_act(&data, &config, &quick_train(5), dir.path(), false).unwrap();
    assert_eq!(first.log.len(), 5);
    let (l0, l4) = (first.log[0].train_loss, first.log[4].train_loss);
    assert!(l4 * 5.0 <= l0, "loss fell only from {l0} to {l4}");
    for f in RUN_FILES {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    let second = train_act(&data, &config, &quick_train(6), dir.path(), true).unwrap();
    assert_eq!(second.resumed_after, Some(5));
    assert_eq!(second.log.len(), 6);
    assert_eq!(second.log[..5], first.log[..]);
    assert!(second.log[5].step > first.log[4].step);
    let mut policy = ActPolicy::load(&second.last_checkpoint, Some(&config)).unwrap();
    let chunk = policy.predict(&DEMOS.history(0, 1)).unwrap();
    assert_eq!(chunk.poses.len(), 16);
    // The observed pose enters with qw ≥ 0, the sign of the training set.
    assert_eq!(policy.predict(&DEMOS.history_flipped(0, 1)).unwrap(), chunk);
    let other = ActConfig {
        latent_dim: 4,
        ..config
    };
    let err = train_act(&data, &other, &quick_train(7), dir.path(), true).unwrap_err();
    assert!(err.to_string().contains("latent_dim"), "{err}");
}

/// On a device other than flex (ndarray here; a GPU in use) ACT trains, the seed fixes the
/// run and the checkpoint deploys on the CPU. Its weights are drawn on the CPU in parameter
/// order before the move, while flex draws them lazily in the order of the first forward
/// pass, so the run starts from another draw of the same seed than on flex and its losses
/// are not flex's: the loss falls 4.4× in these 5 epochs (flex's draw: ≥ 5×); a path that
/// left weights untrained would leave it where it is, hence the bound of 2×.
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn act_trains_on_another_device() {
    let _turn = device_turn();
    let (config, data) = (tiny(H, W), DEMOS.tob_set());
    let dirs = [0, 1].map(|_| tempfile::tempdir().unwrap());
    let runs = dirs.each_ref().map(|dir| {
        train_act_on(
            &data,
            &config,
            &quick_train(5),
            dir.path(),
            false,
            ndarray(),
        )
        .unwrap()
    });
    let (l0, l4) = (runs[0].log[0].train_loss, runs[0].log[4].train_loss);
    assert!(l4 * 2.0 <= l0, "loss fell only from {l0} to {l4}");
    let losses = |r: &obstadiff_policy::TrainReport| -> Vec<(usize, f64)> {
        r.log.iter().map(|e| (e.step, e.train_loss)).collect()
    };
    assert_eq!(losses(&runs[0]), losses(&runs[1]));
    let mut policy = ActPolicy::load(&runs[0].last_checkpoint, Some(&config)).unwrap();
    assert_eq!(
        policy.predict(&DEMOS.history(0, 1)).unwrap().poses.len(),
        16
    );
}

/// ACT(RGB): a three-channel training set and an RGB policy input.
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn act_rgb_trains_on_a_three_channel_set_and_predicts_from_rgb_frames() {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let config = ActConfig {
        image_input: ImageInput::Rgb,
        ..tiny(H, W)
    };
    let data = DEMOS.rgb_set();
    let tob_config = tiny(H, W);
    assert!(train_act(&data, &tob_config, &quick_train(1), dir.path(), false).is_err());
    let report = train_act(&data, &config, &quick_train(1), dir.path(), false).unwrap();
    let mut policy = ActPolicy::load(&report.last_checkpoint, Some(&config)).unwrap();
    let mut h = DEMOS.history(0, 1);
    let mut frame = h.latest().unwrap().clone();
    frame.rgb = RgbImage::from_pixel(2 * W as u32, 2 * H as u32, image::Rgb([0, 255, 0]));
    h.push(frame);
    assert_eq!(policy.predict(&h).unwrap().poses.len(), 16);
}
