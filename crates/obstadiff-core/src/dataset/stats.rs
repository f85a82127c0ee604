//! Per-key statistics for `dataset info`, accumulated one episode at a time so that a
//! full-resolution dataset need not fit in memory.

use serde::Serialize;

use super::frames::Frames;
use super::reader::Dataset;
use super::store::Key;
use crate::Result;

/// Minimum, maximum and mean of one dimension over its finite values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DimStats {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
}

/// What `dataset info` reports for one key.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum KeyStats {
    /// Per dimension; `nan_rows` counts rows with a NaN (target not visible).
    LowDim {
        dims: Vec<Option<DimStats>>,
        nan_rows: u64,
    },
    /// Per colour channel.
    Rgb { channels: Vec<Option<DimStats>> },
    /// Over valid (non-zero) pixels, millimetres.
    Depth {
        valid: Option<DimStats>,
        invalid_fraction: f64,
    },
    /// Fraction of pixels per label that occurs.
    Seg { label_fractions: Vec<(u8, f64)> },
}

#[derive(Clone, Copy, Debug)]
struct Acc {
    min: f64,
    max: f64,
    sum: f64,
    count: u64,
}

impl Default for Acc {
    fn default() -> Self {
        Self {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            sum: 0.0,
            count: 0,
        }
    }
}

impl Acc {
    fn add(&mut self, x: f64) {
        if x.is_finite() {
            self.min = self.min.min(x);
            self.max = self.max.max(x);
            self.sum += x;
            self.count += 1;
        }
    }

    fn finish(&self) -> Option<DimStats> {
        (self.count > 0).then(|| DimStats {
            min: self.min,
            max: self.max,
            mean: self.sum / self.count as f64,
        })
    }
}

/// Running statistics of every key.
#[derive(Clone, Debug)]
pub struct Stats {
    steps: u64,
    rgb: [Acc; 3],
    depth: Acc,
    depth_pixels: u64,
    seg: Box<[u64; 256]>,
    target_box: [Acc; 4],
    ee_pose: [Acc; 7],
    action: [Acc; 7],
    /// Rows with a NaN in `target_box`, `ee_pose`, `action`.
    nan_rows: [u64; 3],
}

impl Default for Stats {
    fn default() -> Self {
        Self {
            steps: 0,
            rgb: [Acc::default(); 3],
            depth: Acc::default(),
            depth_pixels: 0,
            seg: Box::new([0; 256]),
            target_box: [Acc::default(); 4],
            ee_pose: [Acc::default(); 7],
            action: [Acc::default(); 7],
            nan_rows: [0; 3],
        }
    }
}

impl Stats {
    /// Statistics of the alignment episodes (`replay = false`) or the replay trajectories.
    pub fn of_dataset(ds: &Dataset, replay: bool) -> Result<Self> {
        let mut stats = Stats::default();
        let n = if replay {
            ds.n_replay_entries()
        } else {
            ds.n_episodes()
        };
        for ep in 0..n {
            let frames = if replay {
                ds.read_replay_episodes(ep..ep + 1)?
            } else {
                ds.read_episodes(ep..ep + 1)?
            };
            stats.add(&frames);
        }
        Ok(stats)
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    pub fn add(&mut self, f: &Frames) {
        self.steps += f.len() as u64;
        for px in f.rgb.chunks_exact(3) {
            for (acc, &v) in self.rgb.iter_mut().zip(px) {
                acc.add(f64::from(v));
            }
        }
        self.depth_pixels += f.depth.len() as u64;
        for &d in f.depth.iter().filter(|&&d| d > 0) {
            self.depth.add(f64::from(d));
        }
        for &l in &f.seg {
            self.seg[usize::from(l)] += 1;
        }
        for row in &f.target_box {
            let row = row.map(f64::from);
            add_row(&mut self.target_box, &mut self.nan_rows[0], &row);
        }
        for row in &f.ee_pose {
            add_row(&mut self.ee_pose, &mut self.nan_rows[1], row);
        }
        for row in &f.action {
            add_row(&mut self.action, &mut self.nan_rows[2], row);
        }
    }

    /// The statistics of `key`.
    pub fn key(&self, key: Key) -> KeyStats {
        let dims = |accs: &[Acc]| accs.iter().map(Acc::finish).collect();
        match key {
            Key::Rgb => KeyStats::Rgb {
                channels: dims(&self.rgb),
            },
            Key::Depth => KeyStats::Depth {
                valid: self.depth.finish(),
                invalid_fraction: fraction(
                    self.depth_pixels.saturating_sub(self.depth.count),
                    self.depth_pixels,
                ),
            },
            Key::Seg => {
                let total: u64 = self.seg.iter().sum();
                KeyStats::Seg {
                    label_fractions: (0..=255u8)
                        .zip(self.seg.iter())
                        .filter(|&(_, &c)| c > 0)
                        .map(|(l, &c)| (l, fraction(c, total)))
                        .collect(),
                }
            }
            Key::TargetBox => KeyStats::LowDim {
                dims: dims(&self.target_box),
                nan_rows: self.nan_rows[0],
            },
            Key::EePose => KeyStats::LowDim {
                dims: dims(&self.ee_pose),
                nan_rows: self.nan_rows[1],
            },
            Key::Action => KeyStats::LowDim {
                dims: dims(&self.action),
                nan_rows: self.nan_rows[2],
            },
        }
    }
}

fn add_row(accs: &mut [Acc], nan_rows: &mut u64, row: &[f64]) {
    if row.iter().any(|x| x.is_nan()) {
        *nan_rows += 1;
    }
    for (acc, &v) in accs.iter_mut().zip(row) {
        acc.add(v);
    }
}

fn fraction(part: u64, total: u64) -> f64 {
    if total == 0 {
        0.0
    } else {
        part as f64 / total as f64
    }
}
