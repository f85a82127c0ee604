//! The demonstration dataset on disk: a Zarr v3 store in Diffusion Policy's ReplayBuffer
//! layout, readable from Python with `zarr` (v3) and numpy.
//!
//! ```text
//! DIR/
//!   zarr.json                 root group
//!   manifest.json             version, seed, preset, resolution, counts, scene configs
//!   data/<key>                per-step arrays of all alignment demonstrations, (N_total, …)
//!   meta/episode_ends         int64, cumulative; the last one equals N_total
//!   replay/data/<key>         the interaction trajectories of the replay library, same keys
//!   replay/meta/episode_ends  int64, cumulative over the replay trajectories
//!   replay/g0                 float64 (N_lib, 3): (u, v, d) of each trajectory's first frame
//!   replay/start_pose         float64 (N_lib, 7): end-effector pose at each first frame
//! ```
//!
//! Keys per step (see [`Key`]): `rgb` u8 (N,H,W,3), `depth` u16 millimetres (N,H,W),
//! `seg` u8 index map (N,H,W), `target_box` f32 (N,4) `[x1,y1,x2,y2]` with a NaN row where
//! the target is not visible, `ee_pose` f64 (N,7) and `action` f64 (N,7) in core's
//! `[x,y,z,qx,qy,qz,qw]` order, `action` being the pose commanded for the next step.
//! Poses are stored in double precision because they feed pose algebra (relative replay)
//! as well as the network; the policy casts to f32 itself. Where the manifest's `joint_dim`
//! is above 0 (the simulator's collections since 24 Dec 2026: the Sawyer's 7 joints),
//! `data/joints` and `replay/data/joints` hold the measured joint positions, f64 radians
//! (N, joint_dim); without the key (every older dataset) there is no joints array, and the
//! dataset reads as before.
//!
//! Every array is chunked along time only ([`Key::chunk_rows`]: 32 frames per image chunk,
//! 1024 rows per low-dim chunk, as Diffusion Policy's defaults roughly do) and compressed
//! with zstd (level 3, with checksum, so a corrupted chunk is an error rather than noise);
//! zstd is one of the codecs zarr-python 3 reads without extra packages.
//!
//! Atomicity: every file is written to a temporary name and renamed into place, so no
//! reader ever sees a half-written chunk or metadata file. An episode is appended in this
//! order: its data chunks (and the grown array shapes), then `episode_ends`, then the
//! manifest. The manifest's counts are the commit point: readers use only the committed
//! episodes and ignore rows past them, and [`DatasetWriter::create_or_resume`] cuts an
//! interrupted trailing episode off before appending again.

mod frames;
mod layout;
mod manifest;
mod reader;
mod stats;
mod store;
mod writer;

pub use frames::{Frames, ReplayBuffer, ReplayData, Step};
pub use manifest::{Counts, FORMAT_VERSION, MANIFEST_FILE, Manifest, PlannerCounts, Resolution};
pub use reader::{ArrayInfo, Dataset, KeyData};
pub use stats::{DimStats, KeyStats, Stats};
pub use store::Key;
pub use writer::{DatasetHeader, DatasetWriter};

#[cfg(test)]
mod tests;
