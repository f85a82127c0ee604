//! ResNet-18 encoder of the baselines: parameter counts, shapes, crops, DP condition.

mod common;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use common::device_turn;
use obstadiff_core::frame::{DepthImage, RgbImage};
use obstadiff_core::policy::PolicyFrame;
use obstadiff_core::pose::Pose;
use obstadiff_core::tob::Tob;
use obstadiff_policy::resnet::{
    CROP_RATIO, Crop, DpResnetEncoder, ImageInput, ObsEncoder, Resnet18, ResnetConfig, center_crop,
    center_crop_offset, crop_size, random_crop,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// torchvision's resnet18 has 11 689 512 parameters, 513 000 of them in `fc`; GroupNorm has
/// the same two per channel as BatchNorm. Four input channels add 64·7·7 to conv1.
#[test]
fn resnet18_has_torchvision_parameter_count() {
    let _turn = device_turn();
    let device = Device::flex();
    let rgb = Resnet18::new(ResnetConfig::resnet18(3), &device).unwrap();
    assert_eq!(rgb.num_params(), 11_689_512 - 513_000);
    let tob = Resnet18::new(ResnetConfig::resnet18(4), &device).unwrap();
    assert_eq!(tob.num_params(), 11_689_512 - 513_000 + 64 * 7 * 7);
}

#[test]
fn resnet18_feature_map_and_pooled_shapes() {
    let _turn = device_turn();
    let device = Device::flex();
    for (channels, h, w, fh, fw) in [(3, 64, 64, 2, 2), (4, 96, 128, 3, 4)] {
        let net = Resnet18::new(ResnetConfig::resnet18(channels), &device).unwrap();
        let x = Tensor::<4>::ones([2, channels, h, w], &device);
        assert_eq!(net.feature_map(x.clone()).dims(), [2, 512, fh, fw]);
        assert_eq!(net.pooled(x).dims(), [2, 512]);
    }
    let bad = ResnetConfig {
        in_channels: 3,
        base_width: 24,
    };
    assert!(Resnet18::new(bad, &device).is_err());
}

/// Each frame's row is `[pooled feature / √D ‖ pose]`: the image part keeps the backbone's
/// feature up to the factor and has a norm of order 1 (unscaled it is ≈ 0.9 per dimension
/// and drowned the pose, see the module docs), the pose passes unchanged.
#[test]
fn dp_feature_is_pooled_over_sqrt_dim_then_pose() {
    let _turn = device_turn();
    let device = Device::flex();
    let config = ResnetConfig {
        in_channels: 3,
        base_width: 16,
    };
    let enc = DpResnetEncoder::new(config, &device).unwrap();
    let data: Vec<f32> = (0..2 * 3 * 14 * 14)
        .map(|i| (i as f32 * 0.37).sin() * 0.5 + 0.5)
        .collect();
    let images = Tensor::<4>::from_data(TensorData::new(data, [2, 3, 14, 14]), &device);
    let pose: Vec<f32> = (0..14).map(|i| i as f32 / 7.0 - 1.0).collect();
    let poses = Tensor::<2>::from_data(TensorData::new(pose.clone(), [2, 7]), &device);
    let row: Vec<f32> = enc
        .forward(images.clone(), poses)
        .into_data()
        .try_to_vec()
        .unwrap();
    let signed = images.mul_scalar(2.0).sub_scalar(1.0);
    let pooled: Vec<f32> = enc
        .backbone
        .pooled(signed)
        .into_data()
        .try_to_vec()
        .unwrap();
    let d = config.feature_dim();
    assert_eq!(row.len(), 2 * (d + 7));
    for n in 0..2 {
        let (feat, p) = row[n * (d + 7)..(n + 1) * (d + 7)].split_at(d);
        for (f, raw) in feat.iter().zip(&pooled[n * d..(n + 1) * d]) {
            assert!((f - raw / (d as f32).sqrt()).abs() < 1e-6, "{f} vs {raw}");
        }
        assert_eq!(p, &pose[n * 7..(n + 1) * 7]);
        let norm = feat.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((0.1..5.0).contains(&norm), "feature norm {norm}");
    }
}

#[test]
fn dp_condition_is_two_steps_of_512_plus_pose() {
    let _turn = device_turn();
    let device = Device::flex();
    let config = ResnetConfig::resnet18(3);
    let enc = ObsEncoder::Resnet(DpResnetEncoder::new(config, &device).unwrap());
    assert_eq!(DpResnetEncoder::out_dim(config), 519);
    // Batch 2, T_o = 2 → 4 frames.
    let images = Tensor::<4>::ones([4, 3, 40, 48], &device);
    let poses = Tensor::<2>::zeros([4, 7], &device);
    let cond = enc
        .global_cond(images, poses.clone(), 2, Crop::Center)
        .unwrap();
    assert_eq!(cond.dims(), [2, 1038]);
    // The pose is carried through unchanged at the end of each step's row.
    let row: Vec<f32> = cond
        .slice([0..1, 512..519])
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert_eq!(row, vec![0.0; 7]);
}

fn ramp(n: usize, c: usize, h: usize, w: usize, device: &Device) -> Tensor<4> {
    let data: Vec<f32> = (0..n * c * h * w).map(|i| i as f32).collect();
    Tensor::<4>::from_data(TensorData::new(data, [n, c, h, w]), device)
}

#[test]
fn crops_are_seeded_and_cut_the_right_window() {
    let _turn = device_turn();
    assert_eq!(crop_size(240, 320, CROP_RATIO), (216, 288));
    assert_eq!(crop_size(96, 128, CROP_RATIO), (86, 115));
    assert_eq!(center_crop_offset((10, 12), (8, 8)), (1, 2));
    let device = Device::flex();
    let (n, c, h, w) = (3, 2, 10, 12);
    let x = ramp(n, c, h, w, &device);
    let a: Vec<f32> = random_crop(x.clone(), (8, 8), &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    let b: Vec<f32> = random_crop(x.clone(), (8, 8), &mut ChaCha8Rng::seed_from_u64(5))
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert_eq!(a, b);
    // Each crop is a contiguous window of its own image: consecutive values in a row.
    for img in 0..n {
        let first = a[img * c * 64];
        let (top, left) = (
            (first as usize % (h * w)) / w,
            (first as usize % (h * w)) % w,
        );
        assert!(top + 8 <= h && left + 8 <= w);
        assert_eq!(first as usize / (c * h * w), img);
        for y in 0..8 {
            for xx in 0..8 {
                let expect = (img * c * h * w + (top + y) * w + left + xx) as f32;
                assert_eq!(a[img * c * 64 + y * 8 + xx], expect);
            }
        }
    }
    let centre: Vec<f32> = center_crop(x, (8, 8))
        .unwrap()
        .into_data()
        .try_to_vec::<f32>()
        .unwrap();
    assert_eq!(centre[0], (w + 2) as f32);
    assert!(
        random_crop(
            ramp(1, 1, 4, 4, &device),
            (5, 4),
            &mut ChaCha8Rng::seed_from_u64(0)
        )
        .is_err()
    );
}

#[test]
fn image_inputs_select_and_resize_channels() {
    let _turn = device_turn();
    let (h, w) = (4, 6);
    let mut tob = Tob {
        height: h as u32,
        width: w as u32,
        data: vec![0.0; 4 * h * w],
    };
    tob.data[3 * h * w..].fill(0.25);
    let frame = PolicyFrame {
        rgb: RgbImage::from_pixel(12, 8, image::Rgb([255, 0, 51])),
        depth: DepthImage::new(12, 8),
        tob,
        ee_pose: Pose::from_position(0.0, 0.0, 0.0),
        joints: Vec::new(),
    };
    let mut rgb = Vec::new();
    ImageInput::Rgb
        .append_pixels(&frame, h, w, &mut rgb)
        .unwrap();
    assert_eq!(rgb.len(), 3 * h * w);
    assert!(rgb[..h * w].iter().all(|&v| (v - 1.0).abs() < 1e-6));
    assert!(rgb[2 * h * w..].iter().all(|&v| (v - 0.2).abs() < 1e-6));
    let mut rgbd = Vec::new();
    ImageInput::Rgbd
        .append_pixels(&frame, h, w, &mut rgbd)
        .unwrap();
    assert_eq!(rgbd.len(), 4 * h * w);
    assert_eq!(rgbd[3 * h * w..], vec![0.25; h * w][..]);
    let mut t = Vec::new();
    ImageInput::Tob.append_pixels(&frame, h, w, &mut t).unwrap();
    assert_eq!(t, frame.tob.data);
    assert!(
        ImageInput::Tob
            .append_pixels(&frame, h + 1, w, &mut t)
            .is_err()
    );
}

#[test]
fn structured_encoder_ignores_the_crop_and_resnet_crops_randomly() {
    let _turn = device_turn();
    use obstadiff_policy::encoder::{EncoderConfig, StructuredObsEncoder};
    let device = Device::flex();
    let structured = ObsEncoder::Structured(StructuredObsEncoder::new(
        EncoderConfig {
            mask_channels: 32,
            depth_channels: 16,
        },
        &device,
    ));
    let tobs = ramp(2, 4, 16, 16, &device).div_scalar(2048.0);
    let poses = Tensor::<2>::zeros([2, 7], &device);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = structured
        .global_cond(tobs.clone(), poses.clone(), 1, Crop::Random(&mut rng))
        .unwrap();
    let b = structured
        .global_cond(tobs.clone(), poses.clone(), 1, Crop::Center)
        .unwrap();
    assert_eq!(a.dims(), [1, 206]);
    assert_eq!(
        a.into_data().try_to_vec::<f32>().unwrap(),
        b.into_data().try_to_vec::<f32>().unwrap()
    );
    let config = ResnetConfig {
        in_channels: 4,
        base_width: 16,
    };
    let resnet = ObsEncoder::Resnet(DpResnetEncoder::new(config, &device).unwrap());
    let run = |seed: u64| -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        resnet
            .global_cond(tobs.clone(), poses.clone(), 1, Crop::Random(&mut rng))
            .unwrap()
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    assert_eq!(run(3).len(), 2 * (128 + 7));
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

/// The 1038-D DP condition plugs into the existing conditional U-Net unchanged.
#[test]
fn dp_condition_drives_the_unet() {
    let _turn = device_turn();
    use obstadiff_policy::unet::{ConditionalUnet1d, UnetConfig};
    let device = Device::flex();
    let enc = ObsEncoder::Resnet(DpResnetEncoder::new(ResnetConfig::resnet18(4), &device).unwrap());
    let cond = enc
        .global_cond(
            Tensor::<4>::ones([2, 4, 32, 32], &device),
            Tensor::<2>::zeros([2, 7], &device),
            1,
            Crop::Center,
        )
        .unwrap();
    let unet = ConditionalUnet1d::new(
        &UnetConfig {
            input_dim: 7,
            global_cond_dim: cond.dims()[1],
            step_embed_dim: 16,
            down_dims: vec![16, 32],
            kernel_size: 5,
            n_groups: 8,
        },
        &device,
    );
    let out = unet.forward(Tensor::<3>::zeros([1, 16, 7], &device), &[10], cond);
    assert_eq!(out.dims(), [1, 16, 7]);
}

/// Saved with `skip_enum_variants(true)`, an `ObsEncoder` field keeps the tensor names of a
/// plain `StructuredObsEncoder` field (`encoder.masks…`), so ObstaDiff checkpoints written
/// before the seam still load.
#[test]
fn enum_seam_keeps_checkpoint_names() {
    let _turn = device_turn();
    use burn::store::{ModuleSnapshot, SafetensorsStore};
    use obstadiff_policy::encoder::{EncoderConfig, StructuredObsEncoder};
    #[derive(Module, Debug)]
    struct Model {
        encoder: ObsEncoder,
    }
    let device = Device::flex();
    let config = EncoderConfig {
        mask_channels: 16,
        depth_channels: 16,
    };
    let model = Model {
        encoder: ObsEncoder::Structured(StructuredObsEncoder::new(config, &device)),
    };
    let mut store = SafetensorsStore::from_bytes(None).skip_enum_variants(true);
    model.save_into(&mut store).unwrap();
    let bytes = store.get_bytes().unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = String::from_utf8_lossy(&bytes[8..8 + n]).to_string();
    assert!(
        header.contains("\"encoder.masks.blocks.0.conv.weight\""),
        "{header}"
    );
    assert!(!header.contains("Structured"));
    let mut fresh = Model {
        encoder: ObsEncoder::Structured(StructuredObsEncoder::new(config, &device)),
    };
    let mut load = SafetensorsStore::from_bytes(Some(bytes)).skip_enum_variants(true);
    let result = fresh.load_from(&mut load).unwrap();
    assert!(result.missing.is_empty() && result.errors.is_empty());
}

/// DP(RGB-D): a ResNet-18-conditioned diffusion model takes `[B·T_o, 4, H, W]` images, its
/// condition is `T_o · (8·base + 7)` wide, one epoch of training writes a checkpoint, and
/// the loaded policy plans from RGB-D frames (RGB resized from the camera, TOB depth).
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn dp_rgbd_trains_one_epoch_and_plans_from_frames() {
    let _turn = device_turn();
    use obstadiff_core::policy::{ObsHistory, Policy};
    use obstadiff_policy::config::EncoderKind;
    use obstadiff_policy::data::quantize;
    use obstadiff_policy::model::DiffusionModel;
    use obstadiff_policy::{DiffusionPolicy, PolicyConfig, TrainConfig, TrainingSet, train};

    let (h, w, len) = (24, 32, 20);
    let policy = PolicyConfig {
        obs_height: h,
        obs_width: w,
        encoder: EncoderKind::Resnet18,
        image_input: ImageInput::Rgbd,
        resnet_base_width: 16,
        down_dims: vec![16, 32],
        step_embed_dim: 16,
        num_inference_steps: 4,
        ..PolicyConfig::default()
    };
    assert_eq!(policy.global_cond_dim(), 2 * (128 + 7));
    let device = Device::flex();
    let model = DiffusionModel::new(&policy, &device).unwrap();
    assert!(matches!(model.encoder, ObsEncoder::Resnet(_)));
    let cond = model
        .encoder
        .global_cond(
            Tensor::<4>::ones([4, 4, h, w], &device),
            Tensor::<2>::zeros([4, 7], &device),
            2,
            Crop::Center,
        )
        .unwrap();
    assert_eq!(cond.dims(), [2, policy.global_cond_dim()]);

    let (mut images, mut poses, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for ep in 0..2 {
        for i in 0..len {
            images.extend((0..4 * h * w).map(|p| quantize(((p + 7 * i + ep) % 11) as f32 / 10.0)));
            let s = i as f32 / len as f32;
            poses.push([s, ep as f32, 0.2, 0.0, 0.0, 0.0, 1.0]);
            actions.push([s + 0.05, ep as f32, 0.2, 0.0, 0.0, 0.0, 1.0]);
        }
    }
    let ends = vec![len as u64, 2 * len as u64];
    let data = TrainingSet::from_images(
        4,
        h,
        w,
        images,
        poses.clone(),
        actions.clone(),
        ends.clone(),
    )
    .unwrap();
    let train_cfg = TrainConfig {
        batch_size: 8,
        epochs: 1,
        val_ratio: 0.0,
        progress: false,
        ..TrainConfig::default()
    };
    let dir = std::env::temp_dir().join(format!("obstadiff-dp-rgbd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let report = train(&data, &policy, &train_cfg, &dir, false).unwrap();
    assert!(report.best_loss.is_finite() && report.best_loss > 0.0);

    // 3-channel data is refused by the RGB-D policy, with both shapes named.
    let rgb_data =
        TrainingSet::from_images(3, h, w, vec![0; 2 * len * 3 * h * w], poses, actions, ends)
            .unwrap();
    let err = train(&rgb_data, &policy, &train_cfg, &dir.join("rgb"), false).unwrap_err();
    assert!(err.to_string().contains("3×24×32"), "{err}");

    let mut planner = DiffusionPolicy::load(&report.best_checkpoint, Some(&policy)).unwrap();
    let mut history = ObsHistory::new(2).unwrap();
    let mut tob = Tob {
        height: h as u32,
        width: w as u32,
        data: vec![0.5; 4 * h * w],
    };
    tob.data[..h * w].fill(0.0);
    history.push(PolicyFrame {
        rgb: RgbImage::from_pixel(64, 48, image::Rgb([200, 30, 90])),
        depth: DepthImage::new(64, 48),
        tob,
        ee_pose: Pose::from_position(0.1, 0.0, 0.2),
        joints: Vec::new(),
    });
    let chunks = planner.predict_batch(&[&history]).unwrap();
    assert_eq!(chunks.len(), 1);
    assert_eq!(chunks[0].poses.len(), 16);
    let _ = std::fs::remove_dir_all(&dir);
}
