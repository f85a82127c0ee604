//! The replay library and the gated nearest-neighbour bottleneck switch (§3.5, App. A.3).
//!
//! For replay entry `i` with reference state `g0ⁱ = (u0, v0, d0)` and the live state
//! `g = (u, v, d)`:
//! `e_u = |u − u0| / W`, `e_v = |v − v0| / H`, `e_d = max(0, (d − d0) / D)`.
//! Entry `i` becomes depth-ready, and stays so, the first step `e_d ≤ ε_d`.
//! Among ready entries `i* = argmin (e_u + e_v)` (lowest index on ties); the switch fires
//! when `e_u + e_v ≤ ε_uv` for `i*`. A step without a (finite) target state changes
//! nothing and does not fire.
//!
//! Interaction actions are stored relative to the end-effector pose at the entry's first
//! frame (`aᵢ_rel = start⁻¹ ∘ aᵢ`) and replayed relative to the pose at the switching
//! step (`current ∘ aᵢ_rel`), so an entry recorded at one target position serves another.
//! Absolute replay (the recorded world poses) is available when the library keeps the
//! start poses.

use std::borrow::Borrow;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::pose::Pose;
use crate::target_state::TargetState;
use crate::{Error, Result};

/// One interaction demonstration: its initial target state and its actions, relative to
/// the end-effector pose at its first frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReplayEntry {
    pub g0: TargetState,
    pub actions: Vec<Pose>,
}

impl ReplayEntry {
    /// Builds an entry from absolute actions recorded from `start`.
    pub fn from_absolute(g0: TargetState, start: &Pose, actions: &[Pose]) -> Self {
        Self {
            g0,
            actions: actions.iter().map(|a| a.relative_to(start)).collect(),
        }
    }
}

/// How replayed actions are placed in the world.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayMode {
    /// Relative to the end-effector pose at the switching step (default).
    #[default]
    Relative,
    /// The recorded world poses, as demonstrated.
    Absolute,
}

/// The replay library `D_replay = {(g0ⁱ, A_interⁱ)}`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReplayLibrary {
    entries: Vec<ReplayEntry>,
    /// World pose at each entry's first frame, needed only for absolute replay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    start_poses: Option<Vec<Pose>>,
}

impl From<Vec<ReplayEntry>> for ReplayLibrary {
    fn from(entries: Vec<ReplayEntry>) -> Self {
        Self::new(entries)
    }
}

impl ReplayLibrary {
    pub fn new(entries: Vec<ReplayEntry>) -> Self {
        Self {
            entries,
            start_poses: None,
        }
    }

    /// Keeps the world start pose of every entry so that absolute replay is possible.
    pub fn with_start_poses(mut self, poses: Vec<Pose>) -> Result<Self> {
        if poses.len() != self.entries.len() {
            return Err(Error::shape(
                "replay start poses",
                self.entries.len(),
                poses.len(),
            ));
        }
        self.start_poses = Some(poses);
        Ok(self)
    }

    pub fn entries(&self) -> &[ReplayEntry] {
        &self.entries
    }

    /// The library for a camera image of another size: every `g0`'s pixel position scaled
    /// by `(sx, sy)`, depth unchanged (a library recorded at 640×480 used at 128×96 needs
    /// `sx = sy = 0.2`).
    pub fn rescaled(&self, sx: f64, sy: f64) -> Self {
        let mut out = self.clone();
        for e in &mut out.entries {
            e.g0.u *= sx;
            e.g0.v *= sy;
        }
        out
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The world poses to command when replaying entry `index` from `current`.
    pub fn replay(&self, index: usize, current: &Pose, mode: ReplayMode) -> Result<Vec<Pose>> {
        let entry = self.entries.get(index).ok_or_else(|| {
            Error::InvalidValue(format!(
                "replay entry {index} does not exist (library has {})",
                self.entries.len()
            ))
        })?;
        let base = match mode {
            ReplayMode::Relative => *current,
            ReplayMode::Absolute => match &self.start_poses {
                Some(p) => p[index],
                None => {
                    return Err(Error::InvalidValue(
                        "absolute replay needs a library saved with its start poses".into(),
                    ));
                }
            },
        };
        Ok(entry.actions.iter().map(|a| base.compose(a)).collect())
    }

    /// Reads a library saved by [`ReplayLibrary::save_json`].
    pub fn load_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let lib: Self = serde_json::from_str(&text).map_err(|e| Error::parse(path, e))?;
        lib.validate().map_err(|e| Error::parse(path, e))?;
        Ok(lib)
    }

    /// Writes the library as JSON, atomically (temporary file, then rename).
    pub fn save_json(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::parse(path, e))?;
        crate::config::write_atomic(path, text.as_bytes())
    }

    fn validate(&self) -> std::result::Result<(), String> {
        for (i, e) in self.entries.iter().enumerate() {
            if !e.g0.is_finite() {
                return Err(format!("entry {i} has a non-finite g0"));
            }
            if e.actions.is_empty() {
                return Err(format!("entry {i} has no actions"));
            }
        }
        match &self.start_poses {
            Some(p) if p.len() != self.entries.len() => Err(format!(
                "{} start poses for {} entries",
                p.len(),
                self.entries.len()
            )),
            _ => Ok(()),
        }
    }
}

/// Thresholds and normalisers of the switching rule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SwitchParams {
    /// Depth gate `ε_d` (paper 0.005, i.e. 5 mm with `D = 1000`).
    pub eps_d: f64,
    /// Image-plane gate `ε_uv` (paper 0.2).
    pub eps_uv: f64,
    /// Depth normaliser `D` in millimetres (paper 1000).
    pub depth_scale_mm: f64,
    /// Image width `W` in pixels (paper 640).
    pub image_width: f64,
    /// Image height `H` in pixels (paper 480).
    pub image_height: f64,
}

impl Default for SwitchParams {
    fn default() -> Self {
        Self {
            eps_d: 0.005,
            eps_uv: 0.2,
            depth_scale_mm: 1000.0,
            image_width: 640.0,
            image_height: 480.0,
        }
    }
}

/// The errors of one entry against the live state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EntryError {
    pub e_u: f64,
    pub e_v: f64,
    pub e_d: f64,
}

impl SwitchParams {
    /// `(e_u, e_v, e_d)` of reference `g0` against live state `g`.
    pub fn errors(&self, g: &TargetState, g0: &TargetState) -> EntryError {
        EntryError {
            e_u: (g.u - g0.u).abs() / self.image_width,
            e_v: (g.v - g0.v).abs() / self.image_height,
            e_d: ((g.d - g0.d) / self.depth_scale_mm).max(0.0),
        }
    }
}

/// The stateful switching rule: one depth-ready flag per replay entry.
#[derive(Clone, Debug)]
pub struct BottleneckSwitch {
    references: Vec<TargetState>,
    params: SwitchParams,
    ready: Vec<bool>,
}

impl BottleneckSwitch {
    /// Accepts the library by value or by reference.
    pub fn new<L: Borrow<ReplayLibrary>>(library: L, params: SwitchParams) -> Self {
        let references: Vec<TargetState> = library.borrow().entries.iter().map(|e| e.g0).collect();
        let ready = vec![false; references.len()];
        Self {
            references,
            params,
            ready,
        }
    }

    /// Clears every depth-ready flag (start of a new episode).
    pub fn reset(&mut self) {
        self.ready.iter_mut().for_each(|r| *r = false);
    }

    /// The depth-ready flags `rᵢ(t)`.
    pub fn ready(&self) -> &[bool] {
        &self.ready
    }

    pub fn params(&self) -> &SwitchParams {
        &self.params
    }

    /// One alignment step: updates the flags and returns `Some(i*)` when the rule fires.
    pub fn step(&mut self, state: Option<&TargetState>) -> Option<usize> {
        let g = state.filter(|g| g.is_finite())?;
        let mut best: Option<(usize, f64)> = None;
        for (i, g0) in self.references.iter().enumerate() {
            let e = self.params.errors(g, g0);
            if e.e_d <= self.params.eps_d {
                self.ready[i] = true;
            }
            if self.ready[i] {
                let uv = e.e_u + e.e_v;
                if best.is_none_or(|(_, b)| uv < b) {
                    best = Some((i, uv));
                }
            }
        }
        best.filter(|&(_, uv)| uv <= self.params.eps_uv)
            .map(|(i, _)| i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn g(u: f64, v: f64, d: f64) -> TargetState {
        TargetState { u, v, d }
    }

    fn lib(states: &[TargetState]) -> ReplayLibrary {
        ReplayLibrary::new(
            states
                .iter()
                .map(|&g0| ReplayEntry {
                    g0,
                    actions: vec![Pose::IDENTITY],
                })
                .collect(),
        )
    }

    #[test]
    fn rescaled_library_moves_g0_pixels_only() {
        let lib = lib(&[g(320.0, 240.0, 350.0)]);
        let small = lib.rescaled(0.2, 0.2);
        let e = &small.entries()[0];
        assert_eq!((e.g0.u, e.g0.v, e.g0.d), (64.0, 48.0, 350.0));
        assert_eq!(e.actions, lib.entries()[0].actions);
    }

    #[test]
    fn depth_error_is_one_sided() {
        let p = SwitchParams::default();
        // Closer than the reference: no depth error at all.
        assert_eq!(p.errors(&g(0.0, 0.0, 300.0), &g(0.0, 0.0, 400.0)).e_d, 0.0);
        // 10 mm farther: 0.01.
        assert!((p.errors(&g(0.0, 0.0, 410.0), &g(0.0, 0.0, 400.0)).e_d - 0.01).abs() < 1e-12);
        let e = p.errors(&g(384.0, 288.0, 0.0), &g(320.0, 240.0, 0.0));
        assert_eq!((e.e_u, e.e_v), (0.1, 0.1));
    }

    #[test]
    fn fires_at_the_boundary_when_ready() {
        let mut s = BottleneckSwitch::new(lib(&[g(320.0, 240.0, 400.0)]), SwitchParams::default());
        // 5 mm farther (exactly ε_d) and e_u + e_v = 0.1 + 0.1 = 0.2 (exactly ε_uv).
        assert_eq!(s.step(Some(&g(384.0, 288.0, 405.0))), Some(0));
    }

    #[test]
    fn depth_ready_latches_across_steps() {
        let l = lib(&[g(320.0, 240.0, 400.0)]);
        let mut s = BottleneckSwitch::new(&l, SwitchParams::default());
        // Aligned in the image but 100 mm too far: not ready, no switch.
        assert_eq!(s.step(Some(&g(320.0, 240.0, 500.0))), None);
        assert_eq!(s.ready(), &[false]);
        // Depth enters the gate while the image error is too large: ready, no switch.
        assert_eq!(s.step(Some(&g(600.0, 240.0, 401.0))), None);
        assert_eq!(s.ready(), &[true]);
        // Depth leaves the gate again, image aligns: the latched flag lets it fire.
        assert_eq!(s.step(Some(&g(330.0, 250.0, 480.0))), Some(0));
        s.reset();
        assert_eq!(s.ready(), &[false]);
        assert_eq!(s.step(Some(&g(330.0, 250.0, 480.0))), None);
    }

    #[test]
    fn nearest_ready_entry_wins_and_ties_take_lowest_index() {
        let l = lib(&[
            g(100.0, 100.0, 500.0), // ready but far in the image
            g(320.0, 240.0, 300.0), // exact image match but never depth-ready
            g(300.0, 240.0, 500.0), // ready
            g(340.0, 240.0, 500.0), // ready, same image error as entry 2
        ]);
        let mut s = BottleneckSwitch::new(l, SwitchParams::default());
        assert_eq!(s.step(Some(&g(320.0, 240.0, 450.0))), Some(2));
        assert_eq!(s.ready(), &[true, false, true, true]);
    }

    #[test]
    fn no_ready_entry_or_no_target_never_fires() {
        let mut s = BottleneckSwitch::new(lib(&[g(320.0, 240.0, 400.0)]), SwitchParams::default());
        assert_eq!(s.step(Some(&g(320.0, 240.0, 406.0))), None);
        assert_eq!(s.step(None), None);
        assert_eq!(s.step(Some(&g(f64::NAN, 240.0, 400.0))), None);
        assert_eq!(s.ready(), &[false]);
        let mut empty = BottleneckSwitch::new(ReplayLibrary::default(), SwitchParams::default());
        assert_eq!(empty.step(Some(&g(0.0, 0.0, 0.0))), None);
    }

    #[test]
    fn missing_target_keeps_flags() {
        let mut s = BottleneckSwitch::new(lib(&[g(0.0, 0.0, 400.0)]), SwitchParams::default());
        assert_eq!(s.step(Some(&g(600.0, 400.0, 400.0))), None);
        assert_eq!(s.step(None), None);
        assert_eq!(s.ready(), &[true]);
    }

    #[test]
    fn replay_is_relative_to_the_switching_pose() {
        let start = Pose::new(
            Vector3::new(0.5, 0.0, 0.3),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let recorded = [start, start.compose(&Pose::from_position(0.0, 0.0, 0.05))];
        let entry = ReplayEntry::from_absolute(g(0.0, 0.0, 0.0), &start, &recorded);
        let library = ReplayLibrary::new(vec![entry])
            .with_start_poses(vec![start])
            .unwrap();
        let current = Pose::from_position(1.0, 1.0, 1.0);
        let out = library.replay(0, &current, ReplayMode::Relative).unwrap();
        assert!(out[0].distance(&current) < 1e-12);
        // Moves 5 cm along the tool's own z axis, which for `current` is world z.
        assert!((out[1].position - Vector3::new(1.0, 1.0, 1.05)).norm() < 1e-12);
        let abs = library.replay(0, &current, ReplayMode::Absolute).unwrap();
        assert!(abs[1].distance(&recorded[1]) < 1e-12);
        assert!(
            ReplayLibrary::new(library.entries().to_vec())
                .replay(0, &current, ReplayMode::Absolute)
                .is_err()
        );
        assert!(library.replay(3, &current, ReplayMode::Relative).is_err());
    }

    #[test]
    fn json_round_trip_and_corrupt_file() {
        let dir = std::env::temp_dir().join("obstadiff-replay-test");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("replay.json");
        let l = lib(&[g(1.0, 2.0, 3.0)]);
        l.save_json(&p).unwrap();
        assert_eq!(ReplayLibrary::load_json(&p).unwrap(), l);
        std::fs::write(
            &p,
            r#"{"entries": [{"g0": {"u": 1, "v": 2, "d": 3}, "actions": []}]}"#,
        )
        .unwrap();
        let e = ReplayLibrary::load_json(&p).unwrap_err().to_string();
        assert!(e.contains("replay.json") && e.contains("no actions"), "{e}");
    }
}
