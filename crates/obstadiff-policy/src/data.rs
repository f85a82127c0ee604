//! In-memory training data: per frame an image observation at the policy resolution, the
//! end-effector pose and the action, plus the cumulative `episode_ends` of Diffusion
//! Policy's ReplayBuffer.
//!
//! Images are stored as `u8` `[N, C, H, W]` (channel-major per frame), a value `v ∈ [0, 1]`
//! as `round(255·v)`, and decoded to `f32` (`/255`) only when a batch is assembled: a
//! quarter of the memory of `f32` (the quick preset's TOBs: 0.45 GB instead of 1.8 GB; the
//! paper's: ≈ 2.8 GB instead of ≈ 11 GB). For TOBs (`C = 4`) the three masks are exactly
//! 0 or 1 and survive unchanged; the normalised depth is quantised to steps of 1/255 (an
//! error of at most 1/510, i.e. 0.2 % of the depth range — finer than the D455's depth noise
//! at the bottleneck distance). Inference feeds the unquantised TOB. The same struct holds
//! RGB (`C = 3`) or RGB-D (`C = 4`) images for the baselines.

use obstadiff_core::sampler::check_episode_ends;
use obstadiff_core::tob::Tob;

use crate::config::POSE_DIM;
use crate::{Error, Result};

/// `v ∈ [0, 1]` as the nearest multiple of 1/255 (out-of-range values are clamped).
pub fn quantize(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The stored byte back in `[0, 1]`.
pub fn dequantize(b: u8) -> f32 {
    f32::from(b) / 255.0
}

/// Frames of every episode, concatenated over time.
#[derive(Clone, Debug)]
pub struct TrainingSet {
    channels: usize,
    height: usize,
    width: usize,
    /// `n_frames × channels × height × width`, channel-major per frame, `round(255·v)`.
    images: Vec<u8>,
    ee_poses: Vec<[f32; POSE_DIM]>,
    /// Joint positions per frame (0: none).
    joint_dim: usize,
    /// `n_frames × joint_dim`.
    joints: Vec<f32>,
    actions: Vec<[f32; POSE_DIM]>,
    episode_ends: Vec<u64>,
}

impl TrainingSet {
    /// TOBs as `f32` in `[0, 1]` (`n_frames × 4 × height × width`), stored quantised (see
    /// the module docs); a value outside `[0, 1]` or not finite is an error.
    pub fn new(
        height: usize,
        width: usize,
        tobs: Vec<f32>,
        ee_poses: Vec<[f32; POSE_DIM]>,
        actions: Vec<[f32; POSE_DIM]>,
        episode_ends: Vec<u64>,
    ) -> Result<Self> {
        if let Some(v) = tobs.iter().find(|v| !(0.0..=1.0).contains(*v)) {
            return Err(Error::Data(format!(
                "TOB value {v} is outside [0, 1] (or not finite)"
            )));
        }
        let images = tobs.into_iter().map(quantize).collect();
        Self::from_images(
            Tob::CHANNELS,
            height,
            width,
            images,
            ee_poses,
            actions,
            episode_ends,
        )
    }

    /// Images already quantised (`n_frames × channels × height × width` bytes, see
    /// [`quantize`]). Checks that every array has one entry per frame and that
    /// `episode_ends` ends at the frame count.
    pub fn from_images(
        channels: usize,
        height: usize,
        width: usize,
        images: Vec<u8>,
        ee_poses: Vec<[f32; POSE_DIM]>,
        actions: Vec<[f32; POSE_DIM]>,
        episode_ends: Vec<u64>,
    ) -> Result<Self> {
        let n = ee_poses.len();
        let frame = channels * height * width;
        if frame == 0 {
            return Err(Error::Data(format!(
                "image size {channels}×{height}×{width} is empty"
            )));
        }
        if images.len() != n * frame {
            return Err(Error::Data(format!(
                "images hold {} values, expected {n} frames × {channels} × {height} × {width} = {}",
                images.len(),
                n * frame
            )));
        }
        if actions.len() != n {
            return Err(Error::Data(format!(
                "{} actions for {n} frames",
                actions.len()
            )));
        }
        check_episode_ends(&episode_ends)?;
        if episode_ends.last().copied() != Some(n as u64) {
            return Err(Error::Data(format!(
                "episode_ends must end at the frame count {n}, got {:?}",
                episode_ends.last()
            )));
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !ee_poses.iter().all(|p| finite(p)) || !actions.iter().all(|a| finite(a)) {
            return Err(Error::Data("non-finite value in the training data".into()));
        }
        Ok(Self {
            channels,
            height,
            width,
            images,
            ee_poses,
            joint_dim: 0,
            joints: Vec::new(),
            actions,
            episode_ends,
        })
    }

    /// The same frames with `joint_dim` joint positions each (`n_frames × joint_dim`
    /// values, finite).
    pub fn with_joints(mut self, joint_dim: usize, joints: Vec<f32>) -> Result<Self> {
        if joints.len() != self.n_frames() * joint_dim {
            return Err(Error::Data(format!(
                "{} joint values for {} frames of {joint_dim}",
                joints.len(),
                self.n_frames()
            )));
        }
        if joints.iter().any(|v| !v.is_finite()) {
            return Err(Error::Data(
                "non-finite joint position in the training data".into(),
            ));
        }
        self.joint_dim = joint_dim;
        self.joints = joints;
        Ok(self)
    }

    /// Image channels (4 for TOBs).
    pub fn channels(&self) -> usize {
        self.channels
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn n_frames(&self) -> usize {
        self.ee_poses.len()
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    pub fn episode_ends(&self) -> &[u64] {
        &self.episode_ends
    }

    /// Stored bytes of frame `i`'s image, `C × H × W`.
    pub fn image(&self, i: usize) -> &[u8] {
        let n = self.channels * self.height * self.width;
        &self.images[i * n..(i + 1) * n]
    }

    /// Appends frame `i`'s image decoded to `[0, 1]`, `C × H × W`.
    pub fn append_image(&self, i: usize, out: &mut Vec<f32>) {
        out.extend(self.image(i).iter().map(|&b| dequantize(b)));
    }

    /// Appends frame `i`'s image moved by `(dy, dx)` pixels, decoded to `[0, 1]`: pixel
    /// `(y, x)` shows the stored `(y − dy, x − dx)`, the border pixels repeated where that
    /// falls outside (DrQ's random shift: replicate padding, then a crop back to `H × W`).
    pub fn append_image_shifted(&self, i: usize, (dy, dx): (isize, isize), out: &mut Vec<f32>) {
        if (dy, dx) == (0, 0) {
            return self.append_image(i, out);
        }
        let (h, w) = (self.height as isize, self.width as isize);
        let source = |p: isize, shift: isize, n: isize| (p - shift).clamp(0, n - 1) as usize;
        for plane in self.image(i).chunks_exact(self.height * self.width) {
            for y in 0..h {
                let row = &plane[source(y, dy, h) * self.width..][..self.width];
                out.extend((0..w).map(|x| dequantize(row[source(x, dx, w)])));
            }
        }
    }

    pub fn ee_pose(&self, i: usize) -> &[f32; POSE_DIM] {
        &self.ee_poses[i]
    }

    /// Joint positions per frame (0 where the data have none).
    pub fn joint_dim(&self) -> usize {
        self.joint_dim
    }

    /// Frame `i`'s joint positions (empty without any).
    pub fn joints(&self, i: usize) -> &[f32] {
        &self.joints[i * self.joint_dim..(i + 1) * self.joint_dim]
    }

    pub fn action(&self, i: usize) -> &[f32; POSE_DIM] {
        &self.actions[i]
    }

    /// Frame index range of `episode`.
    pub fn episode_frames(&self, episode: usize) -> std::ops::Range<usize> {
        let start = if episode == 0 {
            0
        } else {
            self.episode_ends[episode - 1] as usize
        };
        start..self.episode_ends[episode] as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shifted_image_moves_its_pixels_and_repeats_the_border() {
        // One frame of 4 channels × 2 × 3, value = (10·c + 3·y + x) / 255.
        let tob: Vec<f32> = (0..4)
            .flat_map(|c| (0..6).map(move |p| (10 * c + p) as f32 / 255.0))
            .collect();
        let set = TrainingSet::new(2, 3, tob, vec![[0.0; 7]], vec![[0.0; 7]], vec![1]).unwrap();
        let bytes = |shift| {
            let mut out = Vec::new();
            set.append_image_shifted(0, shift, &mut out);
            out.iter().map(|&v| quantize(v)).collect::<Vec<u8>>()
        };
        assert_eq!(bytes((0, 0)), set.image(0));
        // Right by one: each row starts with its first pixel twice.
        assert_eq!(&bytes((0, 1))[..6], &[0, 0, 1, 3, 3, 4]);
        // Down by one and left by two, in the last channel: the top row twice, each row's
        // last pixel repeated.
        assert_eq!(&bytes((1, -2))[18..], &[32, 32, 32, 32, 32, 32]);
        assert_eq!(&bytes((-1, 0))[6..12], &[13, 14, 15, 13, 14, 15]);
    }

    #[test]
    fn shapes_are_validated() {
        let ok = TrainingSet::new(
            2,
            3,
            vec![0.0; 2 * 24],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![1, 2],
        );
        assert_eq!(ok.unwrap().episode_frames(1), 1..2);
        let short = TrainingSet::new(
            2,
            3,
            vec![0.0; 24],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![2],
        );
        assert!(short.unwrap_err().to_string().contains("images"));
        let ends = TrainingSet::new(
            2,
            3,
            vec![0.0; 48],
            vec![[0.0; 7]; 2],
            vec![[0.0; 7]; 2],
            vec![1],
        );
        assert!(ends.is_err());
        let outside =
            TrainingSet::new(2, 3, vec![1.5; 24], vec![[0.0; 7]], vec![[0.0; 7]], vec![1]);
        assert!(outside.unwrap_err().to_string().contains("outside"));
    }

    #[test]
    fn images_are_stored_as_bytes_masks_exact_depth_to_1_255() {
        let mut tob = vec![0.0f32; 4 * 2 * 3];
        tob[..6].copy_from_slice(&[1.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
        let depth = [0.0, 0.123, 0.5, 0.777, 0.999, 1.0];
        tob[18..].copy_from_slice(&depth);
        let set =
            TrainingSet::new(2, 3, tob.clone(), vec![[0.0; 7]], vec![[0.0; 7]], vec![1]).unwrap();
        assert_eq!((set.channels(), set.image(0).len()), (4, 24));
        let mut out = Vec::new();
        set.append_image(0, &mut out);
        assert_eq!(out[..18], tob[..18]);
        for (got, want) in out[18..].iter().zip(depth) {
            assert!((got - want).abs() <= 0.5 / 255.0 + 1e-7, "{got} vs {want}");
        }
        let rgb = TrainingSet::from_images(
            3,
            1,
            2,
            vec![0, 255, 10, 20, 30, 40],
            vec![[0.0; 7]],
            vec![[0.0; 7]],
            vec![1],
        )
        .unwrap();
        let mut out = Vec::new();
        rgb.append_image(0, &mut out);
        assert_eq!(out[..2], [0.0, 1.0]);
        assert_eq!(out.len(), 6);
    }
}
