//! Appending finished episodes, one at a time, so that an interrupted collection keeps every
//! finished episode and resumes where it stopped.

use std::path::{Path, PathBuf};

use super::frames::Frames;
use super::layout::{MAIN, Part, REPLAY};
use super::manifest::{Counts, FORMAT_VERSION, MANIFEST_FILE, Manifest, PlannerCounts, Resolution};
use super::store::{create_group, open_store};
use crate::target_state::TargetState;
use crate::{Error, Result};

/// What a dataset is collected with; a resumed dataset must match it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DatasetHeader {
    pub seed: u64,
    pub preset: String,
    pub resolution: Resolution,
    /// Joint positions per step (0: none recorded).
    pub joint_dim: u32,
}

/// Appends episodes to a dataset directory.
pub struct DatasetWriter {
    root: PathBuf,
    manifest: Manifest,
    data: Part,
    replay: Part,
    /// Set when an append failed half-way: the arrays are ahead of the manifest.
    failed: bool,
}

impl DatasetWriter {
    /// Creates `dir` as a new dataset, or opens the dataset already there for appending.
    ///
    /// An existing dataset must have the same seed, preset and resolution. Rows past its
    /// committed counts (an episode whose append was interrupted) and leftover temporary
    /// files are removed; `manifest().counts` says where to continue.
    pub fn create_or_resume(dir: &Path, header: DatasetHeader) -> Result<Self> {
        if header.resolution.width == 0 || header.resolution.height == 0 {
            return Err(Error::InvalidValue(format!(
                "dataset resolution {}×{} must not be empty",
                header.resolution.width, header.resolution.height
            )));
        }
        if dir.join(MANIFEST_FILE).is_file() {
            Self::resume(dir, header)
        } else {
            Self::create(dir, header)
        }
    }

    fn create(dir: &Path, header: DatasetHeader) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        let not_empty = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .next()
            .is_some();
        if not_empty {
            return Err(Error::InvalidValue(format!(
                "{} is not empty and has no {MANIFEST_FILE}; refusing to write a dataset there",
                dir.display()
            )));
        }
        let store = open_store(dir)?;
        create_group(&store, dir, "/")?;
        let data = Part::create(&store, dir, MAIN, header.resolution, header.joint_dim)?;
        let replay = Part::create(&store, dir, REPLAY, header.resolution, header.joint_dim)?;
        let manifest = Manifest {
            format_version: FORMAT_VERSION,
            seed: header.seed,
            preset: header.preset,
            resolution: header.resolution,
            joint_dim: header.joint_dim,
            counts: Counts::default(),
            scenes: Vec::new(),
            replay_scenes: Vec::new(),
        };
        manifest.save(dir)?;
        Ok(Self {
            root: dir.to_path_buf(),
            manifest,
            data,
            replay,
            failed: false,
        })
    }

    fn resume(dir: &Path, header: DatasetHeader) -> Result<Self> {
        let manifest = Manifest::load(dir)?;
        let found = DatasetHeader {
            seed: manifest.seed,
            preset: manifest.preset.clone(),
            resolution: manifest.resolution,
            joint_dim: manifest.joint_dim,
        };
        if found != header {
            return Err(Error::InvalidValue(format!(
                "{} holds a dataset collected with seed {}, preset {:?} at {}×{}, {} joint \
                 positions per step; cannot continue it with seed {}, preset {:?} at {}×{}, {}",
                dir.display(),
                found.seed,
                found.preset,
                found.resolution.width,
                found.resolution.height,
                found.joint_dim,
                header.seed,
                header.preset,
                header.resolution.width,
                header.resolution.height,
                header.joint_dim
            )));
        }
        remove_temporaries(dir)?;
        let store = open_store(dir)?;
        let c = manifest.counts;
        let [(mut data, _), (mut replay, _)] = Part::open_both(&store, dir, &manifest)?;
        data.truncate(c.episodes, c.steps)?;
        replay.truncate(c.replay_entries, c.replay_steps)?;
        Ok(Self {
            root: dir.to_path_buf(),
            manifest,
            data,
            replay,
            failed: false,
        })
    }

    /// The committed state: counts say how many episodes and replay entries exist.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Appends one alignment demonstration; durable when this returns.
    pub fn append_episode(
        &mut self,
        frames: &Frames,
        scene: serde_json::Value,
        planner: PlannerCounts,
    ) -> Result<()> {
        self.check_can_append(frames)?;
        self.failed = true;
        let end = self.manifest.counts.steps + frames.len() as u64;
        self.data.append_frames(frames)?;
        self.data.episode_ends.append(&[end as i64])?;
        let mut next = self.manifest.clone();
        next.counts.episodes += 1;
        next.counts.steps = end;
        next.scenes.push(scene);
        self.commit(next, planner)
    }

    /// Appends one interaction trajectory to the replay library with its reference state
    /// `g0` (from its first rendered frame); its start pose is its first `ee_pose`.
    pub fn append_replay(
        &mut self,
        frames: &Frames,
        g0: TargetState,
        scene: serde_json::Value,
        planner: PlannerCounts,
    ) -> Result<()> {
        self.check_can_append(frames)?;
        if !g0.is_finite() {
            return Err(Error::InvalidValue(format!(
                "replay trajectory g0 {g0:?} is not finite"
            )));
        }
        self.failed = true;
        let end = self.manifest.counts.replay_steps + frames.len() as u64;
        self.replay.append_frames(frames)?;
        if let Some([g0_col, start_col]) = &mut self.replay.library {
            g0_col.append(&[g0.u, g0.v, g0.d])?;
            start_col.append(&frames.ee_pose[0])?;
        }
        self.replay.episode_ends.append(&[end as i64])?;
        let mut next = self.manifest.clone();
        next.counts.replay_entries += 1;
        next.counts.replay_steps = end;
        next.replay_scenes.push(scene);
        self.commit(next, planner)
    }

    fn check_can_append(&self, frames: &Frames) -> Result<()> {
        if self.failed {
            return Err(Error::InvalidValue(format!(
                "an earlier append to {} failed; reopen it with create_or_resume",
                self.root.display()
            )));
        }
        frames.validate()?;
        if frames.is_empty() {
            return Err(Error::Empty("episode to append".into()));
        }
        let r = self.manifest.resolution;
        crate::frame::check_same_size(
            "episode frames",
            (frames.width, frames.height),
            (r.width, r.height),
        )?;
        if frames.joint_dim != self.manifest.joint_dim as usize {
            return Err(Error::shape(
                "episode joint positions per step",
                self.manifest.joint_dim,
                frames.joint_dim,
            ));
        }
        Ok(())
    }

    /// Writes the manifest last: the episode exists from this rename on.
    fn commit(&mut self, mut next: Manifest, planner: PlannerCounts) -> Result<()> {
        next.counts.planner_failures += planner.failures;
        next.counts.planner_retries += planner.retries;
        next.save(&self.root)?;
        self.manifest = next;
        self.failed = false;
        Ok(())
    }
}

/// Removes files an interrupted write left behind: zarrs' `<key>.tmp` and the manifest's
/// `.manifest.json.tmp<pid>`.
fn remove_temporaries(dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let kind = entry.file_type().map_err(|e| Error::io(&path, e))?;
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if kind.is_dir() {
            remove_temporaries(&path)?;
        } else if name.ends_with(".tmp") || name.starts_with(&format!(".{MANIFEST_FILE}.tmp")) {
            std::fs::remove_file(&path).map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(())
}
