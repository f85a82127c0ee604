//! Per-dimension min–max normalisation to `[−1, 1]` (Diffusion Policy's "range" normaliser)
//! for actions, the end-effector pose and, where the policy observes them, the joint
//! positions. A dimension whose range is below `1e-4` is only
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
    /// Of the observed joint positions (`None`: the policy observes none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joints: Option<MinMax>,
}

impl Normalizer {
    pub fn validate(&self) -> Result<()> {
        let joints = self.joints.iter().map(|m| ("joints", m, m.dim()));
        for (name, m, want) in [
            ("action", &self.action, POSE_DIM),
            ("ee_pose", &self.ee_pose, POSE_DIM),
        ]
        .into_iter()
        .chain(joints)
        {
            let d = m.dim();
            if d != want || m.min.len() != d || m.max.len() != d || m.offset.len() != d {
                return Err(Error::Data(format!(
                    "{name} normaliser must have {want} dimensions, not {}",
                    m.min.len()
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

impl Normalizer {
    /// Joint positions per frame this normaliser expects (0 without joints).
    pub fn joint_dim(&self) -> usize {
        self.joints.as_ref().map_or(0, MinMax::dim)
    }

    /// Normalises, in place, the low-dimensional states of consecutive frames: each frame's
    /// pose (7 values) followed by its joint positions (`joint_dim` values).
    pub fn normalize_state(&self, states: &mut [f32]) -> Result<()> {
        let d = POSE_DIM + self.joint_dim();
        if !states.len().is_multiple_of(d) {
            return Err(Error::Data(format!(
                "{} state values are not whole frames of {POSE_DIM} pose and {} joint values",
                states.len(),
                d - POSE_DIM
            )));
        }
        for row in states.chunks_exact_mut(d) {
            let (pose, joints) = row.split_at_mut(POSE_DIM);
            self.ee_pose.normalize(pose);
            if let Some(m) = &self.joints {
                m.normalize(joints);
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

    #[test]
    fn the_state_is_each_frames_pose_then_its_joints() {
        let unit = |d: usize| MinMax {
            min: vec![0.0; d],
            max: vec![2.0; d],
            scale: vec![1.0; d],
            offset: vec![-1.0; d],
        };
        let mut n = Normalizer {
            action: unit(POSE_DIM),
            ee_pose: unit(POSE_DIM),
            joints: None,
        };
        let poses: Vec<f32> = (0..14).map(|i| i as f32).collect();
        let mut pose_only = poses.clone();
        n.normalize_state(&mut pose_only).unwrap();
        assert_eq!(
            pose_only,
            (0..14).map(|i| i as f32 - 1.0).collect::<Vec<_>>()
        );
        n.joints = Some(MinMax {
            scale: vec![10.0; 2],
            offset: vec![0.0; 2],
            ..unit(2)
        });
        n.validate().unwrap();
        let mut state: Vec<f32> = [&poses[..7], &[0.1, 0.2], &poses[7..], &[0.3, 0.4]].concat();
        n.normalize_state(&mut state).unwrap();
        assert_eq!(state.len(), 18);
        assert_eq!(&state[..7], &pose_only[..7]);
        assert_eq!(&state[7..9], &[1.0, 2.0]);
        assert_eq!(&state[9..16], &pose_only[7..]);
        assert_eq!(&state[16..], &[3.0, 4.0]);
        assert!(n.normalize_state(&mut poses.clone()).is_err());
    }
}
