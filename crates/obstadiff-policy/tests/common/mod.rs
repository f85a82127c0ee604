//! The 2-demonstration fixture of the overfit tests (issues 5 and 7: "a small policy
//! overfits a 2-demonstration dataset"), and the turn-taking on burn's device generator.
//!
//! Episode 0 has the target on the left and the arm moving +x; episode 1 has it on the
//! right, the arm moving −x and 0.5 higher in y. Nothing else differs, so a policy fits both
//! only if it reads where the target is from the image.

// Each test file uses a part of this module.
#![allow(dead_code)]

use obstadiff_core::frame::{DepthImage, RgbImage};
use obstadiff_core::policy::{ObsHistory, PolicyFrame};
use obstadiff_core::pose::Pose;
use obstadiff_core::tob::Tob;
use obstadiff_policy::data::quantize;
use obstadiff_policy::{PolicyConfig, TrainConfig, TrainingSet};

/// burn's device generator is process-global: tests that draw weights take turns, so each
/// model comes from its own seed whatever else runs at the same time.
static DEVICE: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn device_turn() -> std::sync::MutexGuard<'static, ()> {
    DEVICE.lock().unwrap_or_else(|e| e.into_inner())
}

/// burn's ndarray CPU backend: a device other than flex on every machine, for the path a
/// GPU takes (tests/devices.rs).
#[allow(deprecated)] // deprecated in favour of flex; kept here as the second backend
pub fn ndarray() -> burn::tensor::Device {
    burn::tensor::Device::ndarray()
}

/// The diffusion overfit tests' schedule (ObstaDiff, DP(RGB), DP(TOB)): 100 epochs of batch
/// 8 (500 steps), lr 1e-3, 20 warm-up steps, EMA capped at 0.95 (Diffusion Policy's 500 warm-up steps
/// and 0.9999 cap are for runs of 10⁵ steps), no validation split.
pub fn diffusion_overfit_schedule() -> TrainConfig {
    TrainConfig {
        batch_size: 8,
        epochs: 200,
        lr: 1e-3,
        warmup_steps: 20,
        ema_max_decay: 0.95,
        val_ratio: 0.0,
        progress: false,
        ..TrainConfig::default()
    }
}

/// The diffusion tests' fixture: 24 frames at 16×16 (training, baselines, devices).
pub const DEMOS_16: TwoDemos = TwoDemos {
    height: 16,
    width: 16,
    len: 24,
};

/// Two demonstrations of `len` frames at `height × width`.
#[derive(Clone, Copy, Debug)]
pub struct TwoDemos {
    pub height: usize,
    pub width: usize,
    pub len: usize,
}

impl TwoDemos {
    /// A tiny ObstaDiff policy for these images (U-Net [16, 32], 10 DDIM steps).
    pub fn tiny_policy(&self) -> PolicyConfig {
        PolicyConfig {
            obs_height: self.height,
            obs_width: self.width,
            mask_channels: 16,
            depth_channels: 16,
            down_dims: vec![16, 32],
            step_embed_dim: 16,
            num_inference_steps: 10,
            ..PolicyConfig::default()
        }
    }

    /// The TOB of every frame of `episode`: the target mask is a box in the middle rows at
    /// the left (episode 0) or right (episode 1) quarter, obstacles everywhere else, depth 0.5.
    pub fn tob(&self, episode: usize) -> Vec<f32> {
        let (h, w) = (self.height, self.width);
        let mut t = vec![0.0f32; 4 * h * w];
        for y in 0..h {
            for x in 0..w {
                let side = if episode == 0 {
                    x < w / 4
                } else {
                    x >= w - w / 4
                };
                let target = side && (3 * h / 8..5 * h / 8).contains(&y);
                t[y * w + x] = if target { 0.0 } else { 1.0 };
                t[2 * h * w + y * w + x] = if target { 1.0 } else { 0.0 };
                t[3 * h * w + y * w + x] = 0.5;
            }
        }
        t
    }

    /// The camera image of `episode`: the TOB's first three channels as RGB.
    pub fn rgb(&self, episode: usize) -> RgbImage {
        let (h, w) = (self.height, self.width);
        let tob = self.tob(episode);
        RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let p = y as usize * w + x as usize;
            image::Rgb([0, 1, 2].map(|c| quantize(tob[c * h * w + p])))
        })
    }

    /// Action `i` of `episode`: x ramps over [0, 1] (episode 0) or [0, −1] (episode 1).
    pub fn action(&self, episode: usize, i: usize) -> [f32; 7] {
        let s = i.min(self.len - 1) as f32 / (self.len - 1) as f32;
        let sign = if episode == 0 { 1.0 } else { -1.0 };
        [sign * s, 0.5 * episode as f32, 0.2, 0.0, 0.0, 0.0, 1.0]
    }

    /// The end-effector pose at frame `i`: where the previous action led. Frames 0 and 1
    /// therefore show the same observation, so a policy's first chunk may lag or lead by one
    /// ramp step, `1 / (len − 1)`.
    pub fn pose(&self, episode: usize, i: usize) -> [f32; 7] {
        self.action(episode, i.saturating_sub(1))
    }

    fn poses_and_actions(&self) -> (Vec<[f32; 7]>, Vec<[f32; 7]>) {
        (0..2)
            .flat_map(|ep| (0..self.len).map(move |i| (self.pose(ep, i), self.action(ep, i))))
            .unzip()
    }

    fn episode_ends(&self) -> Vec<u64> {
        vec![self.len as u64, 2 * self.len as u64]
    }

    /// The training set with TOB images (ObstaDiff, DP(TOB), ACT(TOB)).
    pub fn tob_set(&self) -> TrainingSet {
        let tobs: Vec<f32> = (0..2)
            .flat_map(|ep| std::iter::repeat_n(self.tob(ep), self.len).flatten())
            .collect();
        let (poses, actions) = self.poses_and_actions();
        TrainingSet::new(
            self.height,
            self.width,
            tobs,
            poses,
            actions,
            self.episode_ends(),
        )
        .unwrap()
    }

    /// The training set with RGB images (DP(RGB), ACT(RGB)).
    pub fn rgb_set(&self) -> TrainingSet {
        let mut images = Vec::new();
        for ep in 0..2 {
            let rgb = self.rgb(ep);
            for _ in 0..self.len {
                for c in 0..3 {
                    images.extend(rgb.pixels().map(|p| p.0[c]));
                }
            }
        }
        let (poses, actions) = self.poses_and_actions();
        TrainingSet::from_images(
            3,
            self.height,
            self.width,
            images,
            poses,
            actions,
            self.episode_ends(),
        )
        .unwrap()
    }

    /// The observation history at the first frame of `episode` (RGB and TOB).
    pub fn history(&self, episode: usize, n_obs_steps: usize) -> ObsHistory {
        let mut h = ObsHistory::new(n_obs_steps).unwrap();
        h.push(PolicyFrame {
            rgb: self.rgb(episode),
            depth: DepthImage::new(1, 1),
            tob: Tob {
                height: self.height as u32,
                width: self.width as u32,
                data: self.tob(episode),
            },
            ee_pose: Pose::from_vec7_f32(&self.pose(episode, 0)).unwrap(),
            joints: Vec::new(),
        });
        h
    }

    /// [`Self::history`] with every observed pose's quaternion negated (the same rotation).
    pub fn history_flipped(&self, episode: usize, n_obs_steps: usize) -> ObsHistory {
        let mut h = ObsHistory::new(n_obs_steps).unwrap();
        for f in self.history(episode, n_obs_steps).frames() {
            let mut v = f.ee_pose.to_vec7_f32();
            v[3..].iter_mut().for_each(|q| *q = -*q);
            h.push(PolicyFrame {
                ee_pose: Pose::from_vec7_f32(&v).unwrap(),
                ..f.clone()
            });
        }
        h
    }

    /// The largest position error of `chunk` against the actions from frame 0 of `episode`,
    /// where step `k` of the chunk is frame `k − offset` (`offset = T_o − 1`: the first
    /// window repeats frame 0).
    pub fn worst_position_error(&self, episode: usize, poses: &[Pose], offset: usize) -> f32 {
        poses
            .iter()
            .enumerate()
            .flat_map(|(k, pose)| {
                let want = self.action(episode, k.saturating_sub(offset));
                let got = pose.to_vec7_f32();
                (0..3).map(move |d| (got[d] - want[d]).abs())
            })
            .fold(0.0, f32::max)
    }
}
