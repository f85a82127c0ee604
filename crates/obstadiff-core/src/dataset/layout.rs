//! One ReplayBuffer inside the store — `data/` + `meta/episode_ends` at the root, or the
//! same under `replay/` with the library's `g0` and `start_pose` — and the checks that
//! tie its arrays to the manifest's committed counts.

use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

use super::frames::Frames;
use super::manifest::{Manifest, Resolution};
use super::store::{Column, Key, Spec, Store, create_group};
use crate::Result;
use crate::sampler::check_episode_ends;

/// Prefix of the main buffer.
pub(crate) const MAIN: &str = "";
/// Prefix of the replay library's buffer.
pub(crate) const REPLAY: &str = "replay/";

/// The arrays of one buffer.
pub(crate) struct Part {
    /// Per-step columns in [`Key::ALL`] order.
    pub keys: Vec<Column>,
    /// `data/joints`, where the dataset records joint positions.
    pub joints: Option<Column>,
    pub episode_ends: Column,
    /// `g0` and `start_pose`, in the replay buffer only.
    pub library: Option<[Column; 2]>,
}

/// Specs of the per-step keys, `episode_ends`, the library's columns and `data/joints`.
type Specs = (Vec<Spec>, Spec, Option<[Spec; 2]>, Option<Spec>);

fn specs(prefix: &str, res: Resolution, joint_dim: u32) -> Specs {
    let keys = Key::ALL.iter().map(|k| k.spec(prefix, res)).collect();
    let joints = (joint_dim > 0).then(|| {
        let path = format!("{prefix}data/joints");
        Spec::other(&path, "float64", vec![u64::from(joint_dim)], 1024)
    });
    let ends = Spec::other(&format!("{prefix}meta/episode_ends"), "int64", vec![], 1024);
    let library = (prefix == REPLAY).then(|| {
        [
            Spec::other(&format!("{prefix}g0"), "float64", vec![3], 1024),
            Spec::other(&format!("{prefix}start_pose"), "float64", vec![7], 1024),
        ]
    });
    (keys, ends, library, joints)
}

impl Part {
    /// Creates the groups and empty arrays.
    pub fn create(
        store: &Arc<Store>,
        root: &Path,
        prefix: &str,
        res: Resolution,
        joint_dim: u32,
    ) -> Result<Self> {
        if !prefix.is_empty() {
            create_group(store, root, &format!("/{}", prefix.trim_end_matches('/')))?;
        }
        create_group(store, root, &format!("/{prefix}data"))?;
        create_group(store, root, &format!("/{prefix}meta"))?;
        let (keys, ends, library, joints) = specs(prefix, res, joint_dim);
        let keys = keys
            .into_iter()
            .map(|s| Column::create(store, root, s))
            .collect::<Result<Vec<_>>>()?;
        let joints = joints.map(|s| Column::create(store, root, s)).transpose()?;
        let episode_ends = Column::create(store, root, ends)?;
        let library = match library {
            Some([g0, start]) => Some([
                Column::create(store, root, g0)?,
                Column::create(store, root, start)?,
            ]),
            None => None,
        };
        Ok(Self {
            keys,
            joints,
            episode_ends,
            library,
        })
    }

    /// Opens every array, checks dtypes, shapes and lengths against the committed counts,
    /// and returns the committed `episode_ends`.
    pub fn open(
        store: &Arc<Store>,
        root: &Path,
        prefix: &str,
        res: Resolution,
        joint_dim: u32,
        episodes: u64,
        steps: u64,
    ) -> Result<(Self, Vec<u64>)> {
        let (keys, ends, library, joints) = specs(prefix, res, joint_dim);
        let keys = keys
            .into_iter()
            .map(|s| Column::open(store, root, s, steps))
            .collect::<Result<Vec<_>>>()?;
        let joints = joints
            .map(|s| Column::open(store, root, s, steps))
            .transpose()?;
        let episode_ends = Column::open(store, root, ends, episodes)?;
        let library = match library {
            Some([g0, start]) => Some([
                Column::open(store, root, g0, episodes)?,
                Column::open(store, root, start, episodes)?,
            ]),
            None => None,
        };
        let raw: Vec<i64> = episode_ends.read(0..episodes)?;
        let ends: Vec<u64> = raw
            .iter()
            .map(|&e| u64::try_from(e))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| episode_ends.error("holds a negative entry"))?;
        check_episode_ends(&ends).map_err(|e| episode_ends.error(e))?;
        let last = ends.last().copied().unwrap_or(0);
        if last != steps {
            return Err(episode_ends.error(format!(
                "last end is {last} but the data arrays commit {steps} steps"
            )));
        }
        Ok((
            Self {
                keys,
                joints,
                episode_ends,
                library,
            },
            ends,
        ))
    }

    /// Opens the main and the replay buffer as `manifest` commits them, each with its
    /// committed `episode_ends`.
    pub fn open_both(
        store: &Arc<Store>,
        root: &Path,
        manifest: &Manifest,
    ) -> Result<[(Self, Vec<u64>); 2]> {
        let (c, res, j) = (manifest.counts, manifest.resolution, manifest.joint_dim);
        Ok([
            Self::open(store, root, MAIN, res, j, c.episodes, c.steps)?,
            Self::open(
                store,
                root,
                REPLAY,
                res,
                j,
                c.replay_entries,
                c.replay_steps,
            )?,
        ])
    }

    pub fn column(&self, key: Key) -> &Column {
        // `keys` is built in `Key::ALL` order, which is the declaration order.
        &self.keys[key as usize]
    }

    /// Cuts every array back to the committed counts (drops an interrupted episode).
    pub fn truncate(&mut self, episodes: u64, steps: u64) -> Result<()> {
        for c in self.keys.iter_mut().chain(&mut self.joints) {
            c.set_rows(steps)?;
        }
        self.episode_ends.set_rows(episodes)?;
        if let Some(lib) = &mut self.library {
            for c in lib {
                c.set_rows(episodes)?;
            }
        }
        Ok(())
    }

    /// Appends the per-step columns of `frames` (not `episode_ends`).
    pub fn append_frames(&mut self, frames: &Frames) -> Result<()> {
        let flat4: Vec<f32> = frames.target_box.iter().flatten().copied().collect();
        let ee: Vec<f64> = frames.ee_pose.iter().flatten().copied().collect();
        let action: Vec<f64> = frames.action.iter().flatten().copied().collect();
        for (key, column) in Key::ALL.iter().zip(&mut self.keys) {
            match key {
                Key::Rgb => column.append(&frames.rgb)?,
                Key::Depth => column.append(&frames.depth)?,
                Key::Seg => column.append(&frames.seg)?,
                Key::TargetBox => column.append(&flat4)?,
                Key::EePose => column.append(&ee)?,
                Key::Action => column.append(&action)?,
            }
        }
        if let Some(column) = &mut self.joints {
            column.append(&frames.joints)?;
        }
        Ok(())
    }

    /// Reads the rows `rows` of every per-step column.
    pub fn read_frames(&self, res: Resolution, rows: Range<u64>) -> Result<Frames> {
        let joint_dim = self
            .joints
            .as_ref()
            .map_or(0, |c| c.spec.row_shape[0] as usize);
        let mut f = Frames::with_joints(res.width, res.height, joint_dim);
        f.rgb = self.column(Key::Rgb).read(rows.clone())?;
        f.depth = self.column(Key::Depth).read(rows.clone())?;
        f.seg = self.column(Key::Seg).read(rows.clone())?;
        f.target_box = rows4(self.column(Key::TargetBox).read(rows.clone())?);
        f.ee_pose = rows7(self.column(Key::EePose).read(rows.clone())?);
        f.action = rows7(self.column(Key::Action).read(rows.clone())?);
        if let Some(column) = &self.joints {
            f.joints = column.read(rows)?;
        }
        Ok(f)
    }
}

fn rows4(flat: Vec<f32>) -> Vec<[f32; 4]> {
    flat.chunks_exact(4)
        .map(|c| [c[0], c[1], c[2], c[3]])
        .collect()
}

pub(crate) fn rows7(flat: Vec<f64>) -> Vec<[f64; 7]> {
    flat.chunks_exact(7)
        .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]])
        .collect()
}
