//! Alignment demonstrations: home → the scene's bottleneck pose, planned, executed with a
//! human-like speed profile and tremor (and, with noise injection, a disturbance of the
//! executed commands), then held until the tool settles.

use obstadiff_core::env::Environment;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::motion::Disturbance;
use super::record::{Contact, Recorder, Reject, attempt_seed, counts, drive};
use super::{Demo, DemoInfo, DemoParams};
use crate::config::SimConfig;
use crate::env::GreenhouseEnv;
use crate::expert::ExpertError;
use crate::expert::bottleneck::Bottleneck;
use crate::trials::Trial;

/// An alignment demonstration home → `b` (the [`crate::expert::bottleneck()`] of `trial`'s
/// scene), rendered at `sim`'s image size.
pub fn alignment_demo(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Demo, ExpertError> {
    // Every attempt starts from a copy of the environment at home.
    let mut start = GreenhouseEnv::new(sim.clone())?;
    let start_obs = start.reset(trial)?;
    let mut failures = 0;
    for attempt in 0..p.max_attempts {
        let s = attempt_seed(seed, attempt);
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let mut env = start.clone();
        let obs = start_obs.clone();
        let mut rec = Recorder::new(&env);
        if p.disturbance_m > 0.0 || p.disturbance_rad > 0.0 {
            rec.disturbance = Some(Disturbance::random(p, s));
        }
        let mut contact = Contact::new(false);
        match drive(
            &mut env,
            obs,
            &b.pose,
            p,
            &mut rng,
            Some(&mut rec),
            &mut contact,
        )? {
            Ok(last) => {
                rec.push(&last, &b.pose)?;
                let steps = rec.frames.len();
                return Ok(Demo {
                    frames: rec.frames,
                    info: DemoInfo {
                        trial: trial.id.to_string(),
                        description: trial.description(),
                        spec: trial.spec,
                        goal_pose: b.pose.to_vec7(),
                        approach_pitch_deg: b.pitch_deg,
                        approach_yaw_deg: b.yaw_deg,
                        approach_roll_deg: b.roll_deg,
                        standoff_m: b.standoff_m,
                        seed: s,
                        attempts: attempt + 1,
                        steps,
                        min_clearance_m: contact.min_clearance,
                        contact_depth_m: contact.max_depth,
                        final_error_m: last.ee_pose.distance(&b.pose),
                    },
                    planner: counts(failures, attempt + 1),
                    g0: None,
                });
            }
            Err(Reject::NoPath) => failures += 1,
            Err(Reject::Execution) => {}
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts: p.max_attempts,
    })
}
