//! User-tunable settings of the simulator: the `[sim]` section of a preset.

use serde::{Deserialize, Serialize};

/// Simulator settings. `Default` = the standard values documented on each field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of the greenhouse (its plants); trial sets are deterministic given it. 2025.
    pub greenhouse_seed: u64,
    /// Control rate of the arm, Hz. 10 (the paper's setup).
    pub control_rate_hz: f64,
    /// An episode fails with `Timeout` after this long, seconds. 60.
    pub episode_timeout_s: f64,
    /// Observation image size, pixels (intrinsics scale from the D455's 640×480). 640×480.
    pub image_width: u32,
    pub image_height: u32,
    /// Depth range of the D455: nearer or farther is invalid (0), metres. 0.26 / 6.0.
    pub depth_min_m: f64,
    pub depth_max_m: f64,
    /// Depth noise σ = `depth_noise_per_m2 · z²` (stereo error), 1/m. 0.0025.
    pub depth_noise_per_m2: f64,
    /// Stereo baseline for the occlusion shadows at depth edges, metres. 0.095 (D455).
    pub stereo_baseline_m: f64,
    /// Structures narrower than this many pixels (at 640 px width) lose depth. 3.
    pub thin_structure_px: f64,
    /// Probability that a pixel of such a thin structure has no depth. 0.85.
    pub thin_dropout: f64,
    /// Scale of the joint velocity limits (1 = Sawyer's URDF limits). 0.5.
    pub joint_velocity_scale: f64,
    /// Joint acceleration limit, rad/s². 4.
    pub joint_accel_rad_s2: f64,
    /// Foliage penetration beyond this fails with `Penetration`, metres. 0.03.
    pub penetration_limit_m: f64,
    /// Penetration of a stem (or rigid structure) beyond this fails, metres. 0.004.
    pub stem_strike_limit_m: f64,
    /// The reported minimum clearance is capped here, metres. 0.05.
    pub clearance_cap_m: f64,
    /// The tip touches the fruit within this distance of its surface, metres. 0.01.
    pub touch_distance_m: f64,
    /// Workspace box of the end-effector tip: min and max corner, metres.
    /// [0.15, −0.6, −0.25] – [1.1, 0.6, 0.8].
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            greenhouse_seed: 2025,
            control_rate_hz: 10.0,
            episode_timeout_s: 60.0,
            image_width: 640,
            image_height: 480,
            depth_min_m: 0.26,
            depth_max_m: 6.0,
            depth_noise_per_m2: 0.0025,
            stereo_baseline_m: 0.095,
            thin_structure_px: 3.0,
            thin_dropout: 0.85,
            joint_velocity_scale: 0.5,
            joint_accel_rad_s2: 4.0,
            penetration_limit_m: 0.03,
            stem_strike_limit_m: 0.004,
            clearance_cap_m: 0.05,
            touch_distance_m: 0.01,
            workspace_min: [0.15, -0.6, -0.25],
            workspace_max: [1.1, 0.6, 0.8],
        }
    }
}

impl SimConfig {
    /// Checks ranges; names the first bad key.
    pub fn validate(&self) -> Result<(), crate::SimError> {
        let bad = |key: &str, why: &str| Err(crate::SimError::Config(format!("sim.{key} {why}")));
        if !(self.control_rate_hz > 0.0 && self.control_rate_hz.is_finite()) {
            return bad("control_rate_hz", "must be positive");
        }
        if self.episode_timeout_s.is_nan() || self.episode_timeout_s <= 0.0 {
            return bad("episode_timeout_s", "must be positive");
        }
        if self.image_width < 8 || self.image_height < 8 {
            return bad("image_width/image_height", "must be at least 8 pixels");
        }
        if !(self.depth_min_m >= 0.0 && self.depth_max_m > self.depth_min_m) {
            return bad("depth_min_m/depth_max_m", "must satisfy 0 ≤ min < max");
        }
        if !(0.0..=1.0).contains(&self.thin_dropout) {
            return bad("thin_dropout", "must lie in [0, 1]");
        }
        if !(self.joint_velocity_scale > 0.0 && self.joint_accel_rad_s2 > 0.0) {
            return bad(
                "joint_velocity_scale/joint_accel_rad_s2",
                "must be positive",
            );
        }
        if (0..3).any(|i| self.workspace_min[i] >= self.workspace_max[i]) {
            return bad(
                "workspace_min/workspace_max",
                "min must be below max on every axis",
            );
        }
        Ok(())
    }
}
