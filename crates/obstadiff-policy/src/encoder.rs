//! StructuredObsEncoder (§3.3, App. A.2): the TOB's three masks and its depth channel go
//! through two separate small CNNs whose feature maps become keypoint coordinates by
//! spatial softmax, concatenated with the end-effector pose: 64 + 32 + 7 = 103 per step.
//!
//! Paper-silent choices: "same" padding is `k / 2` on every side (so 240×320 → 60×80 as the
//! appendix states); GroupNorm uses one group per 16 channels (`C / 16`, Diffusion Policy's
//! rule when it swaps BatchNorm for GroupNorm), i.e. 2 groups in the mask branch and 1 in the
//! depth branch; the spatial softmax has temperature 1 and no learned parameters, and emits
//! `(x, y)` per channel with `x` along the width, both on a `[−1, 1]` grid (pixel centres at
//! the ends, as LeRobot/robomimic).

use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, PaddingConfig2d};
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Tensor, TensorData};

use crate::config::POSE_DIM;
use crate::fused::{Activation, ChannelAxis, conv2d, group_norm_act};

/// Channels per GroupNorm group in the encoder.
pub const GROUP_SIZE: usize = 16;
/// `(kernel, stride)` of the four blocks of a branch.
pub const BLOCKS: [(usize, usize); 4] = [(5, 2), (3, 2), (3, 1), (3, 1)];

/// Conv2d → GroupNorm → ReLU.
#[derive(Module, Debug)]
pub struct ConvBlock2d {
    conv: Conv2d,
    norm: GroupNorm,
}

impl ConvBlock2d {
    pub fn new(c_in: usize, c_out: usize, kernel: usize, stride: usize, device: &Device) -> Self {
        let p = kernel / 2;
        let conv = Conv2dConfig::new([c_in, c_out], [kernel, kernel])
            .with_stride([stride, stride])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(device);
        let norm = GroupNormConfig::new((c_out / GROUP_SIZE).max(1), c_out).init(device);
        Self { conv, norm }
    }

    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        group_norm_act(
            &self.norm,
            conv2d(&self.conv, x),
            ChannelAxis::First,
            Activation::Relu,
        )
    }
}

/// Expected `(x, y)` of each channel's softmax over the image, on a `[−1, 1]` grid.
/// `[N, C, H, W] → [N, 2C]`, ordered `x₀, y₀, x₁, y₁, …`.
pub fn spatial_softmax(features: Tensor<4>) -> Tensor<2> {
    let [n, c, h, w] = features.dims();
    let device = features.device();
    let attention = softmax(features.reshape([n * c, h * w]), 1);
    let coord = |i: usize, len: usize| {
        if len > 1 {
            -1.0 + 2.0 * i as f32 / (len - 1) as f32
        } else {
            0.0
        }
    };
    let mut grid = Vec::with_capacity(h * w * 2);
    for y in 0..h {
        for x in 0..w {
            grid.push(coord(x, w));
            grid.push(coord(y, h));
        }
    }
    let grid = Tensor::<2>::from_data(TensorData::new(grid, [h * w, 2]), &device);
    attention.matmul(grid).reshape([n, c * 2])
}

/// One branch: four conv blocks, then spatial softmax.
#[derive(Module, Debug)]
pub struct Branch {
    blocks: Vec<ConvBlock2d>,
}

impl Branch {
    pub fn new(c_in: usize, width: usize, device: &Device) -> Self {
        let blocks = BLOCKS
            .iter()
            .enumerate()
            .map(|(i, &(k, s))| {
                ConvBlock2d::new(if i == 0 { c_in } else { width }, width, k, s, device)
            })
            .collect();
        Self { blocks }
    }

    /// `[N, c_in, H, W] → [N, 2·width]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = self.blocks.iter().fold(x, |x, b| b.forward(x));
        spatial_softmax(x)
    }
}

/// Widths of the two branches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EncoderConfig {
    pub mask_channels: usize,
    pub depth_channels: usize,
}

impl EncoderConfig {
    /// Feature width per observation step: `2·mask + 2·depth + 7`.
    pub fn out_dim(&self) -> usize {
        2 * self.mask_channels + 2 * self.depth_channels + POSE_DIM
    }
}

/// The obstacle-aware structured observation encoder.
#[derive(Module, Debug)]
pub struct StructuredObsEncoder {
    masks: Branch,
    depth: Branch,
}

impl StructuredObsEncoder {
    pub fn new(config: EncoderConfig, device: &Device) -> Self {
        Self {
            masks: Branch::new(3, config.mask_channels, device),
            depth: Branch::new(1, config.depth_channels, device),
        }
    }

    /// `tob [N, 4, H, W]` (channels bg, obstacle, target, depth) and the normalised pose
    /// `[N, 7]` → `[N, 103]` = `[z_seg; z_dep; e]`.
    pub fn forward(&self, tob: Tensor<4>, pose: Tensor<2>) -> Tensor<2> {
        let [n, _, h, w] = tob.dims();
        let masks = tob.clone().slice([0..n, 0..3, 0..h, 0..w]);
        let depth = tob.slice([0..n, 3..4, 0..h, 0..w]);
        Tensor::cat(
            vec![self.masks.forward(masks), self.depth.forward(depth), pose],
            1,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spatial_softmax_of_one_hot_gives_pixel_coordinates() {
        let device = Device::flex();
        let (h, w) = (5, 9);
        let mut data = vec![0.0f32; 2 * h * w];
        // Channel 0: peak at (row 1, col 6); channel 1: peak at (row 4, col 0).
        data[w + 6] = 1e4;
        data[h * w + 4 * w] = 1e4;
        let f = Tensor::<4>::from_data(TensorData::new(data, [1, 2, h, w]), &device);
        let out: Vec<f32> = spatial_softmax(f).into_data().try_to_vec::<f32>().unwrap();
        let expected = [-1.0 + 2.0 * 6.0 / 8.0, -1.0 + 2.0 * 1.0 / 4.0, -1.0, 1.0];
        for (o, e) in out.iter().zip(expected) {
            assert!((o - e).abs() < 1e-5, "{out:?}");
        }
    }

    #[test]
    fn encoder_shapes_follow_the_appendix() {
        let device = Device::flex();
        let config = EncoderConfig {
            mask_channels: 32,
            depth_channels: 16,
        };
        let enc = StructuredObsEncoder::new(config, &device);
        // 240×320 would reduce to 60×80; check the blocks at a quarter of that.
        let x = Tensor::<4>::ones([3, 3, 60, 80], &device);
        let mut y = x;
        for b in &enc.masks.blocks {
            y = b.forward(y);
        }
        assert_eq!(y.dims(), [3, 32, 15, 20]);
        let tob = Tensor::<4>::ones([3, 4, 60, 80], &device);
        let pose = Tensor::<2>::zeros([3, 7], &device);
        assert_eq!(enc.forward(tob, pose).dims(), [3, 103]);
        assert_eq!(config.out_dim(), 103);
    }
}
