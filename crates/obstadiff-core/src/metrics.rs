//! Evaluation metrics of §4.1: task success rate (TSR), obstacle collision rate (OCR),
//! task completion time (TCT) and trajectory smoothness.
//!
//! - **TSR** = successful trials / trials × 100; a success reaches and touches the target
//!   without a safety violation.
//! - **OCR** = trials with at least one obstacle collision / trials × 100.
//! - Pooled rates are over all trials together (61 in the paper), not the mean of the
//!   per-setting rates.
//! - **TCT** = seconds from motion onset to task completion, averaged over successful
//!   trials; Table 1 reports it over successful TPG trials (`pooled.tct_s`).
//! - **Smoothness** of a trial, reported in units of 1e-4:
//!   `S = ½ (S(e) + S(a))`, `S(x) = 1/(T−2) Σ_{t=1}^{T−2} ‖x_{t+1} − 2x_t + x_{t−1}‖²`,
//!   the mean squared second difference of the 7-D vectors `[x, y, z, qx, qy, qz, qw]`
//!   (metres; quaternion signs made continuous) of the executed end-effector poses `e`
//!   and of the commanded actions `a`, one sample per control step. Like TCT it is
//!   averaged over successful TPG trials in Table 1.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::pose::{Pose, make_continuous};

/// What one evaluation trial produced.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    /// `tpg`, `olg`, `tag`, …
    pub setting: String,
    pub trial: usize,
    pub success: bool,
    /// At least one obstacle collision happened.
    pub collision: bool,
    /// Why the trial failed, if it did (`timeout`, `penetration`, …).
    pub violation: Option<String>,
    /// Seconds from motion onset to completion; set for successful trials.
    pub completion_time_s: Option<f64>,
    /// Smoothness of the trial in units of 1e-4 (see module docs).
    pub smoothness_1e4: Option<f64>,
    /// Control step at which the bottleneck switch fired.
    pub switch_step: Option<usize>,
    /// Replay entry chosen at the switch.
    pub replay_entry: Option<usize>,
    /// Smallest robot–obstacle distance seen, metres (capped by the simulator).
    pub min_clearance_m: Option<f64>,
    /// Mean policy inference time per re-plan, milliseconds.
    pub mean_inference_ms: Option<f64>,
    /// Where the switch fired, against the scene's bottleneck pose (the demonstrations'
    /// goal) where the environment knows one (simulation): tool distance, millimetres, and
    /// rotation angle, degrees. Shows whether the alignment reached the pose the replay
    /// library was recorded from.
    #[serde(default)]
    pub bottleneck_offset_mm: Option<f64>,
    #[serde(default)]
    pub bottleneck_angle_deg: Option<f64>,
    /// How often the trial's scene was redrawn to be reachable (simulation: the trials as
    /// evaluated, `obstadiff_sim::benchmark`); 0 = as drawn.
    #[serde(default)]
    pub redraws: usize,
}

/// `S(x)` of one sequence; `None` with fewer than 3 samples.
pub fn mean_squared_second_difference(poses: &[Pose]) -> Option<f64> {
    if poses.len() < 3 {
        return None;
    }
    let mut p = poses.to_vec();
    make_continuous(&mut p);
    let v: Vec<[f64; 7]> = p.iter().map(Pose::to_vec7).collect();
    let sum: f64 = v
        .windows(3)
        .map(|w| {
            (0..7)
                .map(|k| (w[2][k] - 2.0 * w[1][k] + w[0][k]).powi(2))
                .sum::<f64>()
        })
        .sum();
    Some(sum / (v.len() - 2) as f64)
}

/// Trial smoothness in units of 1e-4: `½ (S(ee) + S(actions)) / 1e-4`.
pub fn smoothness_1e4(ee_poses: &[Pose], actions: &[Pose]) -> Option<f64> {
    let e = mean_squared_second_difference(ee_poses)?;
    let a = mean_squared_second_difference(actions)?;
    Some(0.5 * (e + a) / 1e-4)
}

/// Rates of one group of trials.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupSummary {
    pub n: usize,
    pub success: usize,
    pub collision: usize,
    /// Task success rate, percent.
    pub tsr: f64,
    /// Obstacle collision rate, percent.
    pub ocr: f64,
    /// Mean completion time over the group's successful trials.
    pub tct_s: Option<f64>,
    /// Mean smoothness (1e-4) over the group's successful trials.
    pub smoothness_1e4: Option<f64>,
}

/// `summary.json`: per setting and pooled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub method: String,
    pub settings: BTreeMap<String, GroupSummary>,
    /// Over all trials; `tct_s` and `smoothness_1e4` over successful TPG trials.
    pub pooled: GroupSummary,
}

/// The setting whose successful trials give Table 1's TCT and smoothness.
pub const TIMING_SETTING: &str = "tpg";

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

fn percent(k: usize, n: usize) -> f64 {
    if n == 0 {
        0.0
    } else {
        100.0 * k as f64 / n as f64
    }
}

/// Rates of a group of trials; TCT and smoothness over its successful members.
pub fn group_summary<'a>(
    trials: impl IntoIterator<Item = &'a TrialOutcome> + Clone,
) -> GroupSummary {
    let all: Vec<&TrialOutcome> = trials.into_iter().collect();
    let n = all.len();
    let success = all.iter().filter(|t| t.success).count();
    let collision = all.iter().filter(|t| t.collision).count();
    let ok = || all.iter().filter(|t| t.success);
    GroupSummary {
        n,
        success,
        collision,
        tsr: percent(success, n),
        ocr: percent(collision, n),
        tct_s: mean(ok().filter_map(|t| t.completion_time_s)),
        smoothness_1e4: mean(ok().filter_map(|t| t.smoothness_1e4)),
    }
}

/// Per-setting and pooled summary, as Table 1.
pub fn summarize(method: &str, trials: &[TrialOutcome]) -> Summary {
    let mut by_setting: BTreeMap<String, Vec<&TrialOutcome>> = BTreeMap::new();
    for t in trials {
        by_setting.entry(t.setting.clone()).or_default().push(t);
    }
    let settings: BTreeMap<String, GroupSummary> = by_setting
        .iter()
        .map(|(k, v)| (k.clone(), group_summary(v.iter().copied())))
        .collect();
    let mut pooled = group_summary(trials.iter());
    let timing = settings.get(TIMING_SETTING);
    pooled.tct_s = timing.and_then(|s| s.tct_s);
    pooled.smoothness_1e4 = timing.and_then(|s| s.smoothness_1e4);
    Summary {
        method: method.to_string(),
        settings,
        pooled,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(setting: &str, success: bool, collision: bool, t: f64, s: f64) -> TrialOutcome {
        TrialOutcome {
            setting: setting.into(),
            trial: 0,
            success,
            collision,
            violation: (!success).then(|| "timeout".into()),
            completion_time_s: success.then_some(t),
            smoothness_1e4: Some(s),
            switch_step: None,
            replay_entry: None,
            min_clearance_m: None,
            mean_inference_ms: None,
            bottleneck_offset_mm: None,
            bottleneck_angle_deg: None,
            redraws: 0,
        }
    }

    #[test]
    fn pooled_rates_are_over_trials_not_mean_of_rates() {
        // tpg: 3/4 success, 1 collision; olg: 0/1, 1 collision.
        let trials = vec![
            trial("tpg", true, false, 10.0, 1.0),
            trial("tpg", true, true, 20.0, 2.0),
            trial("tpg", true, false, 30.0, 3.0),
            trial("tpg", false, false, 99.0, 9.0),
            trial("olg", false, true, 99.0, 9.0),
            trial("tag", true, false, 50.0, 5.0),
        ];
        let s = summarize("obstadiff", &trials);
        let tpg = &s.settings["tpg"];
        assert_eq!((tpg.n, tpg.success, tpg.collision), (4, 3, 1));
        assert_eq!((tpg.tsr, tpg.ocr), (75.0, 25.0));
        assert_eq!(s.settings["olg"].tsr, 0.0);
        assert_eq!(
            (s.pooled.n, s.pooled.success, s.pooled.collision),
            (6, 4, 2)
        );
        // Pooled 4/6 = 66.67 %, while the mean of rates (75, 0, 100) would be 58.33 %.
        assert!((s.pooled.tsr - 400.0 / 6.0).abs() < 1e-12);
        // TCT and smoothness over successful TPG trials only.
        assert_eq!(s.pooled.tct_s, Some(20.0));
        assert_eq!(s.pooled.smoothness_1e4, Some(2.0));
        assert_eq!(s.settings["tag"].tct_s, Some(50.0));
    }

    #[test]
    fn empty_and_failed_groups() {
        let s = summarize("x", &[]);
        assert_eq!((s.pooled.n, s.pooled.tsr, s.pooled.tct_s), (0, 0.0, None));
        let s = summarize("x", &[trial("olg", false, false, 0.0, 0.0)]);
        assert_eq!(s.pooled.tct_s, None);
    }

    #[test]
    fn smoothness_of_hand_made_paths() {
        // Constant velocity has zero second difference.
        let line: Vec<Pose> = (0..5)
            .map(|i| Pose::from_position(0.01 * i as f64, 0.0, 0.0))
            .collect();
        assert!(mean_squared_second_difference(&line).unwrap() < 1e-30);
        // x = 0, 0, 0.01, 0.01: second differences 0.01 and −0.01 → mean 1e-4.
        let jerk: Vec<Pose> = [0.0, 0.0, 0.01, 0.01]
            .iter()
            .map(|&x| Pose::from_position(x, 0.0, 0.0))
            .collect();
        let s = mean_squared_second_difference(&jerk).unwrap();
        assert!((s - 1e-4).abs() < 1e-15);
        assert!((smoothness_1e4(&jerk, &line).unwrap() - 0.5).abs() < 1e-9);
        assert_eq!(smoothness_1e4(&jerk[..2], &line), None);
    }
}
