//! Per-dimension min–max normalisation to `[−1, 1]` (Diffusion Policy's "range" normaliser)
//! for actions and the end-effector pose. A dimension whose range is below `1e-4` is only
//! centred (scale 1, its minimum maps to 0) instead of being divided by ~0.
//! Statistics come from the training split and are saved with the checkpoint.

use serde::{Deserialize, Serialize};

use crate::config::POSE_DIM;
use crate::{Error, Result};

const RANGE_EPS: f32 = 1e-4;

/// `y = x·scale + offset` per dimension.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MinMax {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
}

impl MinMax {
    /// Statistics of `rows` (each `dim` long).
    pub fn fit<'a>(rows: impl IntoIterator<Item = &'a [f32]>, dim: usize) -> Result<Self> {
        let mut min = vec![f32::INFINITY; dim];
        let mut max = vec![f32::NEG_INFINITY; dim];
        let mut n = 0usize;
        for r in rows {
            if r.len() != dim {
                return Err(Error::Data(format!(
                    "row of {} values, expected {dim}",
                    r.len()
                )));
            }
            for (i, &v) in r.iter().enumerate() {
                if !v.is_finite() {
                    return Err(Error::Data(format!(
                        "non-finite value {v} in dimension {i}"
                    )));
                }
                min[i] = min[i].min(v);
                max[i] = max[i].max(v);
            }
            n += 1;
        }
        if n == 0 {
            return Err(Error::Data("no rows to fit the normaliser on".into()));
        }
        let (scale, offset) = min
            .iter()
            .zip(&max)
            .map(|(&lo, &hi)| {
                if hi - lo < RANGE_EPS {
                    (1.0, -lo)
                } else {
                    let s = 2.0 / (hi - lo);
                    (s, -1.0 - s * lo)
                }
            })
            .unzip();
        Ok(Self {
            min,
            max,
            scale,
            offset,
        })
    }

    pub fn dim(&self) -> usize {
        self.scale.len()
    }

    /// In place, over consecutive rows of `dim` values.
    pub fn normalize(&self, x: &mut [f32]) {
        let d = self.dim();
        for (i, v) in x.iter_mut().enumerate() {
            *v = *v * self.scale[i % d] + self.offset[i % d];
        }
    }

    pub fn unnormalize(&self, x: &mut [f32]) {
        let d = self.dim();
        for (i, v) in x.iter_mut().enumerate() {
            *v = (*v - self.offset[i % d]) / self.scale[i % d];
        }
    }
}

/// The normalisers of one policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizer {
    pub action: MinMax,
    pub ee_pose: MinMax,
}

impl Normalizer {
    pub fn validate(&self) -> Result<()> {
        for (name, m) in [("action", &self.action), ("ee_pose", &self.ee_pose)] {
            let d = m.dim();
            if d != POSE_DIM || m.min.len() != d || m.max.len() != d || m.offset.len() != d {
                return Err(Error::Data(format!(
                    "{name} normaliser must have {POSE_DIM} dimensions"
                )));
            }
            if m.scale.iter().any(|s| !s.is_finite() || *s == 0.0) {
                return Err(Error::Data(format!(
                    "{name} normaliser has a zero or non-finite scale"
                )));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_range_to_unit_interval_and_centres_constants() {
        let rows: Vec<[f32; 2]> = vec![[0.0, 5.0], [2.0, 5.0], [4.0, 5.0]];
        let m = MinMax::fit(rows.iter().map(|r| &r[..]), 2).unwrap();
        let mut x = vec![0.0, 5.0, 4.0, 5.0, 2.0, 5.0];
        m.normalize(&mut x);
        assert_eq!(x, vec![-1.0, 0.0, 1.0, 0.0, 0.0, 0.0]);
        m.unnormalize(&mut x);
        assert_eq!(x, vec![0.0, 5.0, 4.0, 5.0, 2.0, 5.0]);
        assert!(MinMax::fit(std::iter::empty(), 2).is_err());
        assert!(MinMax::fit([&[1.0f32][..]], 2).is_err());
    }
}
