//! ResNet-18 image encoder of the baselines (§4.1): Diffusion Policy's real-image encoder,
//! i.e. torchvision's `resnet18(weights=None)` with `fc = Identity` and every BatchNorm
//! swapped for GroupNorm by DP's `replace_bn_with_gn` (`groups = C / 16`).
//!
//! Layout (torchvision): conv1 7×7 stride 2 (pad 3, no bias) → norm → ReLU → max-pool 3×3
//! stride 2 (pad 1) → four stages of two `BasicBlock`s, widths 64/128/256/512, the first
//! block of stages 2–4 with stride 2 and a 1×1 stride-2 conv + norm on the shortcut →
//! global average pool → 512-D. Convolutions are initialised as torchvision does
//! (Kaiming normal, fan-out, ReLU gain), norms with weight 1 and bias 0; no pretrained
//! weights. Only conv1 depends on the input channels (3 for RGB, 4 for RGB-D and TOB).
//! `base_width` (64 in ResNet-18) scales all widths, so tests can run a narrow copy.
//!
//! Inputs of the encoders here are images in `[0, 1]`; they are mapped to `[−1, 1]` first,
//! as DP's image range normaliser does.
//!
//! Cropping follows DP's `CropRandomizer`: in training every image gets its own random
//! crop, at evaluation the centre crop of the same size; the crop is [`CROP_RATIO`] = 0.9
//! of each side (DP: 240×320 → 216×288), rounded to the nearest pixel.
//!
//! [`DpResnetEncoder`] is DP's observation encoder with this backbone: per step
//! `[ResNet feature 512 ‖ normalised 7-D pose]` = 519-D, `T_o = 2` → 1038-D global condition.
//!
//! Feature scale (the one deviation from DP, measured): the pooled feature enters the
//! condition times `1/√D` (`D = 8·base`, `1/√512` in ResNet-18). DP concatenates it raw, but
//! after the last block's ReLU each dimension averages ≈ 0.9 (norm ≈ 17 at `D = 128`), while
//! the pose's dimensions lie in `[−1, 1]`. AdamW moves every FiLM weight by about `lr` per
//! step, so the image inputs shift the FiLM terms by about `lr·Σ|f|` per step and drown the
//! pose. Measured on the 2-demo overfit test (tests/baselines.rs, 1000 steps, lr 1e-3): the
//! unscaled DP(RGB) read the episode from the image but ignored the pose — its clean-action
//! prediction at k = 99 was the same with the pose of frame 0 or of frame 12 and changed
//! with the noise — so its DDIM samples missed by 0.55 / 0.60; with a frozen random backbone
//! it still ignored the pose (0.37 / 0.38), with the image part zeroed it fitted (0.09 /
//! 0.12), scaled by 0.1 it fitted (0.07 / 0.09). The scaled feature keeps everything the
//! image holds (a constant factor the next linear layer could undo) and has a norm of order
//! 1, as the pose vector.
//! [`ObsEncoder`] is the seam that lets the U-Net be conditioned on either encoder.

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::pool::{MaxPool2d, MaxPool2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Initializer, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use image::imageops::FilterType;
use obstadiff_core::policy::PolicyFrame;
use obstadiff_core::tob::Tob;
use rand::{Rng, RngExt};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::POSE_DIM;
use crate::encoder::StructuredObsEncoder;
use crate::fused::{Activation, ChannelAxis, conv2d, group_norm_act};
use crate::{Error, Result};

/// Channels per GroupNorm group (DP's `replace_bn_with_gn`: `num_groups = C // 16`).
pub const GN_GROUP_SIZE: usize = 16;
/// Side ratio of the random / centre crop (DP: 216/240 = 288/320 = 0.9).
pub const CROP_RATIO: f64 = 0.9;
/// Blocks per stage of ResNet-18.
const BLOCKS_PER_STAGE: usize = 2;

/// Input channels and width of a ResNet-18.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ResnetConfig {
    /// 3 for RGB, 4 for RGB-D and TOB.
    pub in_channels: usize,
    /// Width of the stem and the first stage (64 in ResNet-18; stages are ×1, ×2, ×4, ×8).
    pub base_width: usize,
}

impl ResnetConfig {
    /// ResNet-18 with `in_channels` input channels.
    pub fn resnet18(in_channels: usize) -> Self {
        Self {
            in_channels,
            base_width: 64,
        }
    }

    /// Width of the last stage and of the pooled feature (512 in ResNet-18).
    pub fn feature_dim(&self) -> usize {
        8 * self.base_width
    }

    pub fn validate(&self) -> Result<()> {
        if self.in_channels == 0 {
            return Err(Error::Config(
                "resnet in_channels must be at least 1".into(),
            ));
        }
        if self.base_width == 0 || !self.base_width.is_multiple_of(GN_GROUP_SIZE) {
            return Err(Error::Config(format!(
                "resnet base_width = {} must be a positive multiple of {GN_GROUP_SIZE}",
                self.base_width
            )));
        }
        Ok(())
    }
}

fn conv(c_in: usize, c_out: usize, kernel: usize, stride: usize, device: &Device) -> Conv2d {
    let p = kernel / 2;
    Conv2dConfig::new([c_in, c_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
        .with_initializer(Initializer::KaimingNormal {
            gain: std::f64::consts::SQRT_2,
            fan_out_only: true,
        })
        .init(device)
}

fn norm(channels: usize, device: &Device) -> GroupNorm {
    GroupNormConfig::new((channels / GN_GROUP_SIZE).max(1), channels).init(device)
}

/// `act(norm(x))` on a convolution's `[N, C, H, W]` output, fused on flex.
fn norm_act(norm: &GroupNorm, x: Tensor<4>, act: Activation) -> Tensor<4> {
    group_norm_act(norm, x, ChannelAxis::First, act)
}

/// The 1×1 strided projection of a block's shortcut.
#[derive(Module, Debug)]
pub struct Downsample {
    conv: Conv2d,
    norm: GroupNorm,
}

/// torchvision's `BasicBlock`: two 3×3 convs with norms, identity (or projected) shortcut.
#[derive(Module, Debug)]
pub struct BasicBlock {
    conv1: Conv2d,
    bn1: GroupNorm,
    conv2: Conv2d,
    bn2: GroupNorm,
    downsample: Option<Downsample>,
}

impl BasicBlock {
    pub fn new(c_in: usize, c_out: usize, stride: usize, device: &Device) -> Self {
        let downsample = (stride != 1 || c_in != c_out).then(|| Downsample {
            conv: conv(c_in, c_out, 1, stride, device),
            norm: norm(c_out, device),
        });
        Self {
            conv1: conv(c_in, c_out, 3, stride, device),
            bn1: norm(c_out, device),
            conv2: conv(c_out, c_out, 3, 1, device),
            bn2: norm(c_out, device),
            downsample,
        }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => norm_act(&d.norm, conv2d(&d.conv, x.clone()), Activation::Identity),
            None => x.clone(),
        };
        let y = norm_act(&self.bn1, conv2d(&self.conv1, x), Activation::Relu);
        let y = norm_act(&self.bn2, conv2d(&self.conv2, y), Activation::Identity);
        relu(y + identity)
    }
}

/// ResNet-18 trunk with GroupNorm, up to `layer4` (the classifier head is dropped).
#[derive(Module, Debug)]
pub struct Resnet18 {
    conv1: Conv2d,
    bn1: GroupNorm,
    maxpool: MaxPool2d,
    layer1: Vec<BasicBlock>,
    layer2: Vec<BasicBlock>,
    layer3: Vec<BasicBlock>,
    layer4: Vec<BasicBlock>,
}

impl Resnet18 {
    /// Fresh weights from the device's generator (seed it first for reproducibility).
    pub fn new(config: ResnetConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let b = config.base_width;
        let stage = |c_in: usize, c_out: usize, stride: usize| {
            (0..BLOCKS_PER_STAGE)
                .map(|i| {
                    if i == 0 {
                        BasicBlock::new(c_in, c_out, stride, device)
                    } else {
                        BasicBlock::new(c_out, c_out, 1, device)
                    }
                })
                .collect::<Vec<_>>()
        };
        Ok(Self {
            conv1: conv(config.in_channels, b, 7, 2, device),
            bn1: norm(b, device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1: stage(b, b, 1),
            layer2: stage(b, 2 * b, 2),
            layer3: stage(2 * b, 4 * b, 2),
            layer4: stage(4 * b, 8 * b, 2),
        })
    }

    /// `[N, C, H, W] → [N, 8·base, ⌈H/32⌉, ⌈W/32⌉]`, the `layer4` feature map (ACT's tokens).
    pub fn feature_map(&self, x: Tensor<4>) -> Tensor<4> {
        let x = norm_act(&self.bn1, conv2d(&self.conv1, x), Activation::Relu);
        let x = self.maxpool.forward(x);
        [&self.layer1, &self.layer2, &self.layer3, &self.layer4]
            .into_iter()
            .flatten()
            .fold(x, |x, block| block.forward(x))
    }

    /// `[N, C, H, W] → [N, 8·base]`: global average pool of the feature map (DP's 512-D).
    pub fn pooled(&self, x: Tensor<4>) -> Tensor<2> {
        let f = self.feature_map(x);
        let [n, c, _, _] = f.dims();
        f.mean_dim(3).mean_dim(2).reshape([n, c])
    }
}

/// `[0, 1] → [−1, 1]`.
pub fn to_signed(x: Tensor<4>) -> Tensor<4> {
    x.mul_scalar(2.0).sub_scalar(1.0)
}

/// Crop size `(h, w)` of an `h × w` image: `ratio` of each side, rounded, at least 1.
pub fn crop_size(height: usize, width: usize, ratio: f64) -> (usize, usize) {
    let side = |s: usize| ((s as f64 * ratio).round() as usize).clamp(1, s.max(1));
    (side(height), side(width))
}

/// One `(top, left)` per image, uniform over every position of a `crop` window.
pub fn random_crop_offsets<R: Rng + ?Sized>(
    rng: &mut R,
    n: usize,
    (height, width): (usize, usize),
    (ch, cw): (usize, usize),
) -> Vec<(usize, usize)> {
    (0..n)
        .map(|_| {
            (
                rng.random_range(0..=height.saturating_sub(ch)),
                rng.random_range(0..=width.saturating_sub(cw)),
            )
        })
        .collect()
}

/// `(top, left)` of the centre crop (torchvision's `center_crop` rounding).
pub fn center_crop_offset(
    (height, width): (usize, usize),
    (ch, cw): (usize, usize),
) -> (usize, usize) {
    let off = |s: usize, c: usize| (s.saturating_sub(c) as f64 / 2.0).round() as usize;
    (off(height, ch), off(width, cw))
}

/// Crops image `i` of `[N, C, H, W]` at `offsets[i]` to `crop`; `offsets` must hold `N`
/// positions that fit (see [`random_crop_offsets`], [`center_crop_offset`]).
pub fn crop(
    x: Tensor<4>,
    offsets: &[(usize, usize)],
    (ch, cw): (usize, usize),
) -> Result<Tensor<4>> {
    let [n, c, h, w] = x.dims();
    if offsets.len() != n || offsets.iter().any(|&(t, l)| t + ch > h || l + cw > w) {
        return Err(Error::Data(format!(
            "{} crop offsets of {ch}×{cw} for {n} images of {h}×{w}",
            offsets.len()
        )));
    }
    let first = offsets.first().copied();
    if offsets.iter().all(|&o| Some(o) == first) {
        let (t, l) = first.unwrap_or((0, 0));
        return Ok(x.slice([0..n, 0..c, t..t + ch, l..l + cw]));
    }
    let parts = offsets
        .iter()
        .enumerate()
        .map(|(i, &(t, l))| x.clone().slice([i..i + 1, 0..c, t..t + ch, l..l + cw]))
        .collect();
    Ok(Tensor::cat(parts, 0))
}

/// Random crop of every image (training), seeded by `rng`.
pub fn random_crop<R: Rng + ?Sized>(
    x: Tensor<4>,
    size: (usize, usize),
    rng: &mut R,
) -> Result<Tensor<4>> {
    let [n, _, h, w] = x.dims();
    let offsets = random_crop_offsets(rng, n, (h, w), size);
    crop(x, &offsets, size)
}

/// Centre crop of every image (evaluation).
pub fn center_crop(x: Tensor<4>, size: (usize, usize)) -> Result<Tensor<4>> {
    let [n, _, h, w] = x.dims();
    crop(x, &vec![center_crop_offset((h, w), size); n], size)
}

/// Diffusion Policy's observation encoder on images: ResNet-18 pooled feature ‖ pose.
#[derive(Module, Debug)]
pub struct DpResnetEncoder {
    pub backbone: Resnet18,
}

impl DpResnetEncoder {
    pub fn new(config: ResnetConfig, device: &Device) -> Result<Self> {
        Ok(Self {
            backbone: Resnet18::new(config, device)?,
        })
    }

    /// `1/√D` for a `D`-dimensional pooled feature, so the image part of the condition has a
    /// norm of order 1, as the normalised pose (see the module docs: unscaled, its ~0.9 mean
    /// per dimension swamps the pose).
    pub fn feature_scale(dim: usize) -> f32 {
        1.0 / (dim.max(1) as f32).sqrt()
    }

    /// Per-step feature width: `feature_dim + 7` (519 for ResNet-18).
    pub fn out_dim(config: ResnetConfig) -> usize {
        config.feature_dim() + POSE_DIM
    }

    /// `images [N, C, h, w]` in `[0, 1]` (already cropped) and normalised poses `[N, 7]` →
    /// `[N, 512 + 7]`: the pooled feature times
    /// [`Self::feature_scale`] (`1/√512`), then the pose.
    pub fn forward(&self, images: Tensor<4>, poses: Tensor<2>) -> Tensor<2> {
        let feats = self.backbone.pooled(to_signed(images));
        let scale = Self::feature_scale(feats.dims()[1]);
        Tensor::cat(vec![feats.mul_scalar(scale), poses], 1)
    }
}

/// How the ResNet encoder crops its frames: a fresh random window per frame in training,
/// the centre window at validation and inference (DP's `CropRandomizer`).
#[derive(Debug)]
pub enum Crop<'a> {
    Random(&'a mut ChaCha8Rng),
    Center,
}

/// Which observation encoder conditions the U-Net: ObstaDiff's structured TOB encoder or
/// DP's ResNet-18 (DP(RGB), DP(RGB-D), DP(TOB)). Both map `[N, C, H, W]` + poses `[N, 7]`
/// to one row per frame; only the ResNet crops (to [`CROP_RATIO`] of each side).
// One encoder per model, built once: the size of the larger variant does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum ObsEncoder {
    Structured(StructuredObsEncoder),
    Resnet(DpResnetEncoder),
}

impl ObsEncoder {
    /// `[N, C, H, W]` in `[0, 1]` and normalised poses `[N, 7]` → `[N, D]`.
    pub fn forward(&self, images: Tensor<4>, poses: Tensor<2>, crop: Crop) -> Result<Tensor<2>> {
        match self {
            ObsEncoder::Structured(e) => Ok(e.forward(images, poses)),
            ObsEncoder::Resnet(e) => {
                let [_, _, h, w] = images.dims();
                let size = crop_size(h, w, CROP_RATIO);
                let images = match crop {
                    Crop::Random(rng) => random_crop(images, size, rng)?,
                    Crop::Center => center_crop(images, size)?,
                };
                Ok(e.forward(images, poses))
            }
        }
    }

    /// Global condition `[B, T_o · D]` from `B · T_o` frames, oldest first per sample.
    pub fn global_cond(
        &self,
        images: Tensor<4>,
        poses: Tensor<2>,
        batch: usize,
        crop: Crop,
    ) -> Result<Tensor<2>> {
        let feats = self.forward(images, poses, crop)?;
        let [rows, d] = feats.dims();
        Ok(feats.reshape([batch, rows / batch.max(1) * d]))
    }
}

/// The image a baseline sees per frame, built from core's [`PolicyFrame`]: RGB (3 channels),
/// RGB + the TOB's normalised depth channel (RGB-D, 4), or the TOB itself (4). All values in
/// `[0, 1]`, channel-major, at the policy's `height × width` (RGB is resized bilinearly when
/// the camera image has another size; the TOB already is at the policy resolution).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ImageInput {
    Rgb,
    Rgbd,
    Tob,
}

impl ImageInput {
    pub fn channels(self) -> usize {
        match self {
            ImageInput::Rgb => 3,
            ImageInput::Rgbd | ImageInput::Tob => Tob::CHANNELS,
        }
    }

    /// Appends the `channels × height × width` image of `frame` to `out`.
    pub fn append_pixels(
        self,
        frame: &PolicyFrame,
        height: usize,
        width: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let tob = &frame.tob;
        let tob_ok = tob.shape() == [Tob::CHANNELS, height, width]
            && tob.data.len() == Tob::CHANNELS * height * width;
        if self != ImageInput::Rgb && !tob_ok {
            return Err(Error::Data(format!(
                "TOB is {}×{}, the policy expects {height}×{width}",
                tob.height, tob.width
            )));
        }
        if self == ImageInput::Tob {
            out.extend_from_slice(&tob.data);
            return Ok(());
        }
        let (w, h) = (width as u32, height as u32);
        if frame.rgb.width() == 0 || frame.rgb.height() == 0 {
            return Err(Error::Data("the frame's RGB image is empty".into()));
        }
        let resized;
        let rgb = if frame.rgb.dimensions() == (w, h) {
            &frame.rgb
        } else {
            resized = image::imageops::resize(&frame.rgb, w, h, FilterType::Triangle);
            &resized
        };
        for c in 0..3 {
            out.extend(rgb.pixels().map(|p| f32::from(p.0[c]) / 255.0));
        }
        if self == ImageInput::Rgbd {
            out.extend_from_slice(tob.channel(3));
        }
        Ok(())
    }
}
