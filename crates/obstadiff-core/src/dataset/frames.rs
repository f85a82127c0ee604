//! The per-step columns of a dataset in memory: one finished episode while recording, or a
//! whole buffer with its episode boundaries for training.

use std::ops::Range;

use crate::frame::check_same_size;
use crate::pose::Pose;
use crate::sampler::{SequenceSampler, SequenceSpec, check_episode_ends};
use crate::switching::{ReplayEntry, ReplayLibrary};
use crate::target_state::TargetState;
use crate::{BBox, DepthImage, Error, IndexMap, Result, RgbImage};

/// One recorded control step.
#[derive(Clone, Copy, Debug)]
pub struct Step<'a> {
    pub rgb: &'a RgbImage,
    pub depth: &'a DepthImage,
    pub seg: &'a IndexMap,
    /// `None` where the target is not visible (stored as a NaN row).
    pub target_box: Option<BBox>,
    pub ee_pose: Pose,
    /// Measured joint positions, as many as the buffer's `joint_dim` (none for 0).
    pub joints: &'a [f64],
    /// The pose commanded for the next step.
    pub action: Pose,
}

/// Time-concatenated columns, row-major, one row per step. (`==` follows IEEE: frames with
/// a NaN target-box row never compare equal.)
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    pub width: u32,
    pub height: u32,
    /// `len · H · W · 3`.
    pub rgb: Vec<u8>,
    /// `len · H · W`, millimetres, 0 = invalid.
    pub depth: Vec<u16>,
    /// `len · H · W` labels.
    pub seg: Vec<u8>,
    /// NaN row where the target is not visible.
    pub target_box: Vec<[f32; 4]>,
    pub ee_pose: Vec<[f64; 7]>,
    /// Joint positions per step (0: not recorded).
    pub joint_dim: usize,
    /// `len · joint_dim`, radians.
    pub joints: Vec<f64>,
    pub action: Vec<[f64; 7]>,
}

impl Frames {
    /// No steps yet, images of `width × height`, no joint positions.
    pub fn new(width: u32, height: u32) -> Self {
        Self::with_joints(width, height, 0)
    }

    /// No steps yet, images of `width × height` and `joint_dim` joint positions per step.
    pub fn with_joints(width: u32, height: u32, joint_dim: usize) -> Self {
        Self {
            width,
            height,
            rgb: Vec::new(),
            depth: Vec::new(),
            seg: Vec::new(),
            target_box: Vec::new(),
            ee_pose: Vec::new(),
            joint_dim,
            joints: Vec::new(),
            action: Vec::new(),
        }
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.ee_pose.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ee_pose.is_empty()
    }

    fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Appends one step; every image must have this buffer's size, and the step as many
    /// joint positions as the buffer records.
    pub fn push(&mut self, step: &Step<'_>) -> Result<()> {
        let size = (self.width, self.height);
        check_same_size("rgb", step.rgb.dimensions(), size)?;
        check_same_size("depth", step.depth.dimensions(), size)?;
        check_same_size("seg", step.seg.dimensions(), size)?;
        if step.joints.len() != self.joint_dim {
            return Err(Error::shape(
                "step joint positions",
                self.joint_dim,
                step.joints.len(),
            ));
        }
        self.rgb.extend_from_slice(step.rgb.as_raw());
        self.depth.extend_from_slice(step.depth.as_raw());
        self.seg.extend_from_slice(step.seg.as_raw());
        self.target_box
            .push(step.target_box.map_or([f32::NAN; 4], |b| b.to_array()));
        self.ee_pose.push(step.ee_pose.to_vec7());
        self.joints.extend_from_slice(step.joints);
        self.action.push(step.action.to_vec7());
        Ok(())
    }

    /// Checks that every column has the same number of rows.
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        let p = self.pixels();
        let lens = [
            ("rgb", self.rgb.len(), n * p * 3),
            ("depth", self.depth.len(), n * p),
            ("seg", self.seg.len(), n * p),
            ("target_box", self.target_box.len() * 4, n * 4),
            ("joints", self.joints.len(), n * self.joint_dim),
            ("action", self.action.len() * 7, n * 7),
        ];
        for (what, got, expected) in lens {
            if got != expected {
                return Err(Error::shape(
                    format!("frames column {what}"),
                    format!("{expected} values for {n} steps"),
                    got,
                ));
            }
        }
        Ok(())
    }

    /// Appends all rows of `other` (same resolution and joint count).
    pub fn extend(&mut self, other: &Frames) -> Result<()> {
        check_same_size(
            "frames",
            (other.width, other.height),
            (self.width, self.height),
        )?;
        if other.joint_dim != self.joint_dim {
            return Err(Error::shape(
                "frames joint positions per step",
                self.joint_dim,
                other.joint_dim,
            ));
        }
        self.rgb.extend_from_slice(&other.rgb);
        self.depth.extend_from_slice(&other.depth);
        self.seg.extend_from_slice(&other.seg);
        self.target_box.extend_from_slice(&other.target_box);
        self.ee_pose.extend_from_slice(&other.ee_pose);
        self.joints.extend_from_slice(&other.joints);
        self.action.extend_from_slice(&other.action);
        Ok(())
    }

    fn row(&self, what: &str, i: usize) -> Result<()> {
        if i < self.len() {
            Ok(())
        } else {
            Err(Error::InvalidValue(format!(
                "{what} of step {i}: only {} steps",
                self.len()
            )))
        }
    }

    pub fn rgb_image(&self, i: usize) -> Result<RgbImage> {
        self.row("rgb", i)?;
        let n = self.pixels() * 3;
        RgbImage::from_raw(
            self.width,
            self.height,
            self.rgb[i * n..(i + 1) * n].to_vec(),
        )
        .ok_or_else(|| Error::shape("rgb row", n, "fewer values"))
    }

    pub fn depth_image(&self, i: usize) -> Result<DepthImage> {
        self.row("depth", i)?;
        let n = self.pixels();
        DepthImage::from_raw(
            self.width,
            self.height,
            self.depth[i * n..(i + 1) * n].to_vec(),
        )
        .ok_or_else(|| Error::shape("depth row", n, "fewer values"))
    }

    pub fn seg_map(&self, i: usize) -> Result<IndexMap> {
        self.row("seg", i)?;
        let n = self.pixels();
        IndexMap::from_raw(
            self.width,
            self.height,
            self.seg[i * n..(i + 1) * n].to_vec(),
        )
        .ok_or_else(|| Error::shape("seg row", n, "fewer values"))
    }

    /// The target box of step `i`, `None` for a NaN row.
    pub fn target_bbox(&self, i: usize) -> Result<Option<BBox>> {
        self.row("target_box", i)?;
        let b = self.target_box[i];
        Ok((!b.iter().any(|x| x.is_nan())).then(|| BBox::from(b)))
    }

    pub fn ee_pose(&self, i: usize) -> Result<Pose> {
        self.row("ee_pose", i)?;
        Pose::from_vec7(&self.ee_pose[i])
    }

    /// The joint positions of step `i` (empty where none were recorded).
    pub fn joints(&self, i: usize) -> Result<&[f64]> {
        self.row("joints", i)?;
        Ok(&self.joints[i * self.joint_dim..(i + 1) * self.joint_dim])
    }

    pub fn action(&self, i: usize) -> Result<Pose> {
        self.row("action", i)?;
        Pose::from_vec7(&self.action[i])
    }
}

/// Diffusion Policy's ReplayBuffer in memory: episodes concatenated over time.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayBuffer {
    /// Cumulative ends; the last equals `frames.len()`.
    pub episode_ends: Vec<u64>,
    pub frames: Frames,
}

impl ReplayBuffer {
    /// Checks the episode boundaries against the columns.
    pub fn new(episode_ends: Vec<u64>, frames: Frames) -> Result<Self> {
        check_episode_ends(&episode_ends)?;
        frames.validate()?;
        let last = episode_ends.last().copied().unwrap_or(0);
        if last != frames.len() as u64 {
            return Err(Error::shape(
                "replay buffer episode_ends",
                format!("last end = {} steps", frames.len()),
                last,
            ));
        }
        Ok(Self {
            episode_ends,
            frames,
        })
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    pub fn n_steps(&self) -> usize {
        self.frames.len()
    }

    /// Global step indices of episode `ep`.
    pub fn episode_range(&self, ep: usize) -> Option<Range<usize>> {
        let end = *self.episode_ends.get(ep)? as usize;
        let start = if ep == 0 {
            0
        } else {
            self.episode_ends[ep - 1] as usize
        };
        Some(start..end)
    }

    /// The training windows of the chosen episodes.
    pub fn sampler(&self, episodes: &[usize], spec: SequenceSpec) -> Result<SequenceSampler> {
        SequenceSampler::new(&self.episode_ends, episodes, spec)
    }
}

/// The replay group: the interaction trajectories with their reference states.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayData {
    pub buffer: ReplayBuffer,
    /// `g0` of each trajectory, from its first rendered frame.
    pub g0: Vec<TargetState>,
    /// End-effector pose at each trajectory's first frame.
    pub start_poses: Vec<Pose>,
}

impl ReplayData {
    /// The switching rule's library: actions relative to each start pose, start poses kept
    /// for absolute replay.
    pub fn library(&self) -> Result<ReplayLibrary> {
        build_library(
            &self.g0,
            &self.start_poses,
            &self.buffer.episode_ends,
            &self.buffer.frames.action,
        )
    }
}

/// A [`ReplayLibrary`] from the replay group's columns: entry `i` is trajectory `i`'s
/// absolute actions made relative to `starts[i]`.
pub(crate) fn build_library(
    g0: &[TargetState],
    starts: &[Pose],
    episode_ends: &[u64],
    actions: &[[f64; 7]],
) -> Result<ReplayLibrary> {
    if g0.len() != episode_ends.len() || starts.len() != episode_ends.len() {
        return Err(Error::shape(
            "replay library g0 / start poses / trajectories",
            episode_ends.len(),
            format!("{} / {}", g0.len(), starts.len()),
        ));
    }
    let mut entries = Vec::with_capacity(g0.len());
    let mut begin = 0;
    for (i, &end) in episode_ends.iter().enumerate() {
        let rows = actions
            .get(begin as usize..end as usize)
            .ok_or_else(|| Error::shape("replay actions", format!("{end} rows"), actions.len()))?;
        let poses = rows
            .iter()
            .map(|a| Pose::from_vec7(a))
            .collect::<Result<Vec<_>>>()?;
        entries.push(ReplayEntry::from_absolute(g0[i], &starts[i], &poses));
        begin = end;
    }
    ReplayLibrary::new(entries).with_start_poses(starts.to_vec())
}
