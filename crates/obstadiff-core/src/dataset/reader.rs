//! Reading a dataset: the committed episodes only, with every array checked on open.

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::Serialize;

use super::frames::{Frames, ReplayBuffer, ReplayData, build_library};
use super::layout::{Part, rows7};
use super::manifest::{MANIFEST_FILE, Manifest};
use super::store::{Column, Key, open_store};
use crate::pose::Pose;
use crate::switching::ReplayLibrary;
use crate::target_state::TargetState;
use crate::{Error, Result};

/// The values of one key, typed as stored.
#[derive(Clone, Debug, PartialEq)]
pub enum KeyData {
    U8(Vec<u8>),
    U16(Vec<u16>),
    F32(Vec<f32>),
    F64(Vec<f64>),
}

impl KeyData {
    pub fn len(&self) -> usize {
        match self {
            KeyData::U8(v) => v.len(),
            KeyData::U16(v) => v.len(),
            KeyData::F32(v) => v.len(),
            KeyData::F64(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Layout facts of one array, for `dataset info`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ArrayInfo {
    /// E.g. `data/rgb`.
    pub path: String,
    pub dtype: &'static str,
    /// Committed shape.
    pub shape: Vec<u64>,
    pub chunks: Vec<u64>,
}

/// An open dataset.
pub struct Dataset {
    root: PathBuf,
    manifest: Manifest,
    data: Part,
    replay: Part,
    episode_ends: Vec<u64>,
    replay_episode_ends: Vec<u64>,
}

impl Dataset {
    /// Opens `dir` and checks every array against the manifest.
    pub fn open(dir: &Path) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::parse(dir, "no dataset here (not a directory)"));
        }
        if !dir.join(MANIFEST_FILE).is_file() {
            return Err(Error::parse(
                dir,
                format!("not an obstadiff dataset ({MANIFEST_FILE} is missing)"),
            ));
        }
        let manifest = Manifest::load(dir)?;
        let store = open_store(dir)?;
        let [(data, episode_ends), (replay, replay_episode_ends)] =
            Part::open_both(&store, dir, &manifest)?;
        Ok(Self {
            root: dir.to_path_buf(),
            manifest,
            data,
            replay,
            episode_ends,
            replay_episode_ends,
        })
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    pub fn n_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    pub fn n_steps(&self) -> u64 {
        self.manifest.counts.steps
    }

    pub fn n_replay_entries(&self) -> usize {
        self.replay_episode_ends.len()
    }

    /// Cumulative episode ends of the alignment demonstrations.
    pub fn episode_ends(&self) -> &[u64] {
        &self.episode_ends
    }

    /// Cumulative ends of the replay trajectories.
    pub fn replay_episode_ends(&self) -> &[u64] {
        &self.replay_episode_ends
    }

    /// Every array with its committed shape and chunking.
    pub fn arrays(&self) -> Vec<ArrayInfo> {
        let c = self.manifest.counts;
        let mut out = Vec::new();
        let mut add = |col: &Column, rows: u64| {
            let mut shape = vec![rows];
            shape.extend_from_slice(&col.spec.row_shape);
            out.push(ArrayInfo {
                path: col.spec.path.clone(),
                dtype: col.spec.dtype,
                shape,
                chunks: col.chunk_shape(),
            });
        };
        for (part, episodes, steps) in [
            (&self.data, c.episodes, c.steps),
            (&self.replay, c.replay_entries, c.replay_steps),
        ] {
            for col in part.keys.iter().chain(&part.joints) {
                add(col, steps);
            }
            add(&part.episode_ends, episodes);
            for col in part.library.iter().flatten() {
                add(col, episodes);
            }
        }
        out
    }

    fn rows(ends: &[u64], episodes: Range<usize>) -> Result<Range<u64>> {
        if episodes.start > episodes.end || episodes.end > ends.len() {
            return Err(Error::InvalidValue(format!(
                "episodes {}..{} do not exist ({} episodes)",
                episodes.start,
                episodes.end,
                ends.len()
            )));
        }
        let start = if episodes.start == 0 {
            0
        } else {
            ends[episodes.start - 1]
        };
        let end = if episodes.is_empty() {
            start
        } else {
            ends[episodes.end - 1]
        };
        Ok(start..end)
    }

    /// The values of `key` over the alignment episodes `episodes`, flattened row-major.
    pub fn read_key(&self, key: Key, episodes: Range<usize>) -> Result<KeyData> {
        let rows = Self::rows(&self.episode_ends, episodes)?;
        let col = self.data.column(key);
        Ok(match key {
            Key::Rgb | Key::Seg => KeyData::U8(col.read(rows)?),
            Key::Depth => KeyData::U16(col.read(rows)?),
            Key::TargetBox => KeyData::F32(col.read(rows)?),
            Key::EePose | Key::Action => KeyData::F64(col.read(rows)?),
        })
    }

    /// Global step rows of the alignment episodes `episodes`.
    pub fn episode_rows(&self, episodes: Range<usize>) -> Result<Range<u64>> {
        Self::rows(&self.episode_ends, episodes)
    }

    /// All keys of the alignment episodes `episodes`.
    pub fn read_episodes(&self, episodes: Range<usize>) -> Result<Frames> {
        let rows = self.episode_rows(episodes)?;
        self.data.read_frames(self.manifest.resolution, rows)
    }

    /// All keys of the replay trajectories `entries`.
    pub fn read_replay_episodes(&self, entries: Range<usize>) -> Result<Frames> {
        let rows = Self::rows(&self.replay_episode_ends, entries)?;
        self.replay.read_frames(self.manifest.resolution, rows)
    }

    /// Every alignment episode in memory, for training.
    pub fn load(&self) -> Result<ReplayBuffer> {
        let frames = self.read_episodes(0..self.n_episodes())?;
        ReplayBuffer::new(self.episode_ends.clone(), frames)
    }

    fn library_columns(&self) -> Result<(Vec<TargetState>, Vec<Pose>)> {
        let n = self.n_replay_entries() as u64;
        let [g0_col, start_col] = self
            .replay
            .library
            .as_ref()
            .ok_or_else(|| Error::parse(&self.root, "replay group has no g0/start_pose"))?;
        let g0: Vec<f64> = g0_col.read(0..n)?;
        let g0 = g0
            .chunks_exact(3)
            .map(|c| TargetState {
                u: c[0],
                v: c[1],
                d: c[2],
            })
            .collect();
        let starts = rows7(start_col.read(0..n)?)
            .iter()
            .map(|p| Pose::from_vec7(p).map_err(|e| start_col.error(e)))
            .collect::<Result<Vec<_>>>()?;
        Ok((g0, starts))
    }

    /// The replay group in memory: trajectories, `g0` and start poses.
    pub fn load_replay(&self) -> Result<ReplayData> {
        let frames = self.read_replay_episodes(0..self.n_replay_entries())?;
        let buffer = ReplayBuffer::new(self.replay_episode_ends.clone(), frames)?;
        let (g0, start_poses) = self.library_columns()?;
        Ok(ReplayData {
            buffer,
            g0,
            start_poses,
        })
    }

    /// The switching rule's library, reading only actions, `g0` and start poses.
    pub fn replay_library(&self) -> Result<ReplayLibrary> {
        let actions = rows7(
            self.replay
                .column(Key::Action)
                .read(0..self.manifest.counts.replay_steps)?,
        );
        let (g0, start_poses) = self.library_columns()?;
        build_library(&g0, &start_poses, &self.replay_episode_ends, &actions)
    }
}
