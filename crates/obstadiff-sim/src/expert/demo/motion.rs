//! How the expert moves along a planned path: a human-like tool speed profile, hand
//! tremor, the slow disturbance of noise injection, and the commands at the control rate.

use obstadiff_core::Pose;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::DemoParams;
use crate::arm::DOF;
use crate::env::GreenhouseEnv;
use crate::expert::planner::{PlannedPath, pose_distance};
use crate::geometry::V3;
use crate::noise::splitmix64;

/// Tool speed profile along a path: accelerate, cruise, decelerate (as functions of arc
/// length), optionally with one hesitation.
pub(super) struct SpeedProfile {
    pub(super) peak: f64,
    pub(super) accel: f64,
    pub(super) min: f64,
    pub(super) length: f64,
    pub(super) hesitation: Option<(f64, f64)>,
}

impl SpeedProfile {
    fn random(length: f64, p: &DemoParams, rng: &mut ChaCha8Rng) -> Self {
        let hesitate = rng.random_range(0.0..1.0) < 0.3;
        let at = rng.random_range(0.3..0.7) * length;
        let depth = rng.random_range(0.3..0.7);
        SpeedProfile {
            peak: rng.random_range(p.speed_m_s.0..p.speed_m_s.1),
            accel: rng.random_range(p.accel_m_s2.0..p.accel_m_s2.1),
            min: p.min_speed_m_s,
            length,
            hesitation: hesitate.then_some((at, depth)),
        }
    }

    pub(super) fn at(&self, s: f64) -> f64 {
        let up = (2.0 * self.accel * s.max(0.0)).sqrt();
        let down = (2.0 * self.accel * (self.length - s).max(0.0)).sqrt();
        let mut v = self.peak.min(up).min(down);
        if let Some((at, depth)) = self.hesitation {
            let width = 0.04;
            v *= 1.0 - depth * (-((s - at) / width).powi(2)).exp();
        }
        v.max(self.min)
    }
}

/// Commanded poses at the control rate along a dense planned path.
pub(super) fn time_parameterise(
    path: &PlannedPath,
    env: &GreenhouseEnv,
    p: &DemoParams,
    rng: &mut ChaCha8Rng,
) -> Vec<Pose> {
    let w = p.planner.rotation_weight;
    let dt = 1.0 / env.config().control_rate_hz;
    let vmax: Vec<f64> = (0..DOF)
        .map(|i| env.arm().velocity[i] * env.config().joint_velocity_scale * p.joint_speed_fraction)
        .collect();
    // Cumulative arc length and, per dense segment, the fastest tool speed that keeps
    // every joint under its limit.
    let mut s = vec![0.0];
    let mut cap = Vec::new();
    for k in 1..path.poses.len() {
        let ds = pose_distance(&path.poses[k - 1], &path.poses[k], w);
        s.push(s[k - 1] + ds);
        let t_min = (0..DOF)
            .map(|i| (path.joints[k][i] - path.joints[k - 1][i]).abs() / vmax[i])
            .fold(0.0, f64::max);
        cap.push(if t_min > 0.0 {
            ds / t_min
        } else {
            f64::INFINITY
        });
    }
    let length = *s.last().unwrap_or(&0.0);
    let profile = SpeedProfile::random(length, p, rng);
    let tremor = Wobble::random(p.tremor_m, TREMOR_HZ, rng);
    let mut out = Vec::new();
    let mut pos = 0.0;
    let mut t = 0.0;
    let mut seg = 0;
    while pos < length {
        while seg + 1 < cap.len() && s[seg + 1] <= pos {
            seg += 1;
        }
        let v = profile
            .at(pos)
            .min(cap.get(seg).copied().unwrap_or(f64::INFINITY));
        pos = (pos + v * dt).min(length);
        t += dt;
        while seg + 1 < cap.len() && s[seg + 1] <= pos {
            seg += 1;
        }
        let k = seg.min(path.poses.len().saturating_sub(2));
        let span = s[k + 1] - s[k];
        let f = if span > 0.0 { (pos - s[k]) / span } else { 1.0 };
        let mut pose = path.poses[k].interpolate(&path.poses[k + 1], f.clamp(0.0, 1.0));
        // Tremor fades out over the last 30 % of the path.
        let fade = ((length - pos) / (0.3 * length).max(1e-9)).clamp(0.0, 1.0);
        pose.position += tremor.at(t) * fade;
        out.push(pose);
    }
    out
}

/// A random smooth offset: a sum of three sinusoids of random direction, frequency in
/// `hz` and phase, each at most `amplitude / 3` per axis.
pub(super) struct Wobble {
    waves: Vec<(V3, f64, f64)>,
}

/// Hand tremor: 0.5–3 Hz (faster ones alias at 10 Hz).
pub(super) const TREMOR_HZ: (f64, f64) = (0.5, 3.0);

/// The disturbance of [`DemoParams::disturbance_m`]: 0.1–0.4 Hz, slow enough that the arm
/// follows it and drifts centimetres off the path as a policy's own errors make it drift.
const DISTURBANCE_HZ: (f64, f64) = (0.1, 0.4);

impl Wobble {
    pub(super) fn random(amplitude: f64, hz: (f64, f64), rng: &mut ChaCha8Rng) -> Self {
        let waves = (0..3)
            .map(|_| {
                let dir = V3::from_fn(|_, _| rng.random_range(-1.0..1.0));
                (
                    dir * (amplitude / 3.0),
                    rng.random_range(hz.0..hz.1),
                    rng.random_range(0.0..std::f64::consts::TAU),
                )
            })
            .collect();
        Wobble { waves }
    }

    pub(super) fn at(&self, t: f64) -> V3 {
        self.waves
            .iter()
            .map(|(a, f, ph)| a * (std::f64::consts::TAU * f * t + ph).sin())
            .sum()
    }
}

/// Noise injected while an alignment demonstration is recorded (DART, Laskey et al.
/// 2017): the environment executes each planned command moved by a slow random offset and
/// rotation, the recorded action is the planned command. The observations then show the
/// arm off its path and the labels lead back onto it — the corrections a policy needs once
/// its own errors have carried it off the demonstrated paths, which clean demonstrations
/// never show. It ramps in over the first second (the arm starts at home, as at test time)
/// and fades out over the last [`DISTURBANCE_FADE`] of the commands, so that the slide into
/// the bottleneck stays clean; the goal is held undisturbed while the tool settles.
pub(super) struct Disturbance {
    offset: Wobble,
    rotation: Wobble,
}

/// Fraction of the commands at the end of a path over which the disturbance fades out.
const DISTURBANCE_FADE: f64 = 0.2;

impl Disturbance {
    /// Drawn from its own generator (seeded by the attempt's seed), so that the planned
    /// path and its timing are those of the undisturbed demonstration with that seed.
    pub(super) fn random(p: &DemoParams, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ 0xd157_u64));
        Disturbance {
            offset: Wobble::random(p.disturbance_m, DISTURBANCE_HZ, &mut rng),
            rotation: Wobble::random(p.disturbance_rad, DISTURBANCE_HZ, &mut rng),
        }
    }

    /// Command `i` of `n` (at the control period `dt`) as executed.
    pub(super) fn apply(&self, cmd: &Pose, i: usize, n: usize, dt: f64) -> Pose {
        let t = i as f64 * dt;
        let ramp = t.min(1.0);
        let fade = ((n - i) as f64 / (DISTURBANCE_FADE * n as f64).max(1.0)).clamp(0.0, 1.0);
        let w = ramp * fade;
        Pose::new(
            cmd.position + self.offset.at(t) * w,
            nalgebra::UnitQuaternion::from_scaled_axis(self.rotation.at(t) * w) * cmd.rotation,
        )
    }
}
