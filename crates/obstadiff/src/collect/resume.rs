//! Continuing an interrupted collection: where it resumes in the plan, and the refusal to
//! continue a dataset recorded with other demonstrator settings.

use std::path::Path;

use anyhow::{Result, bail};
use obstadiff_sim::collection::Job;
use serde_json::json;

use crate::config::{CollectConfig, Config};

/// Whether a recorded manifest scene is one `job` may have recorded (episodes from before
/// `target_draw` existed are draw 0).
fn may_record(job: &Job, scene: &serde_json::Value) -> bool {
    let id = &scene["trial"];
    match job {
        Job::Alignment { trial, draw, .. } => {
            *id == json!(trial.id.to_string())
                && scene["target_draw"].as_u64().unwrap_or(0) == *draw as u64
        }
        Job::Interaction { candidates, .. } => candidates
            .iter()
            .any(|(t, _)| *id == json!(t.id.to_string())),
    }
}

/// Where a resumed collection continues in `jobs`: after the last job whose scene is
/// committed. The committed scenes must be, in order, scenes of these jobs (jobs that gave
/// up are missing from them); anything else means the configuration changed.
pub(super) fn resume_point(
    committed: &[serde_json::Value],
    jobs: &[Job],
    dir: &Path,
) -> Result<usize> {
    let mut next = 0;
    for scene in committed {
        let Some(k) = jobs[next..].iter().position(|j| may_record(j, scene)) else {
            bail!(
                "{}: the episodes already collected there do not match this [collect] \
                 configuration (configs, poses or replay count changed); use another --out",
                dir.display()
            );
        };
        next += k + 1;
    }
    Ok(next)
}

/// The demonstrator settings every alignment scene of the manifest records: key, value
/// in `c`, and the value of episodes recorded before the setting existed.
pub(super) fn demonstrator_settings(
    c: &CollectConfig,
) -> [(&'static str, serde_json::Value, f64); 5] {
    [
        ("disturbance_m", json!(c.disturbance_m), 0.0),
        ("disturbance_rad", json!(c.disturbance_rad), 0.0),
        ("draws_per_scene", json!(c.draws_per_scene), 1.0),
        ("plans_per_demo", json!(c.plans_per_demo), 1.0),
        ("clearance_m", json!(c.clearance_m), 0.012),
    ]
}

/// Refuses to continue a dataset whose alignment episodes were recorded with other
/// [`demonstrator_settings`].
pub(super) fn check_settings(
    committed: &[serde_json::Value],
    cfg: &Config,
    dir: &Path,
) -> Result<()> {
    let settings = demonstrator_settings(&cfg.collect);
    for scene in committed {
        for (key, want, default) in &settings {
            let found = scene.get(*key).and_then(|v| v.as_f64()).unwrap_or(*default);
            if Some(found) != want.as_f64() {
                bail!(
                    "{}: its episodes were recorded with collect.{key} = {found}; cannot \
                     continue it with {want}; use another --out",
                    dir.display()
                );
            }
        }
    }
    Ok(())
}
