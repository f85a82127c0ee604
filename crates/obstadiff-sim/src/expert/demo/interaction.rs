//! Interaction demonstrations: from a perturbed bottleneck pose (reached unrecorded)
//! straight towards the fruit until the environment reports it touched.

use obstadiff_core::env::{Environment, Observation};
use obstadiff_core::{Pose, TargetStateParams, target_state};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::motion::{SpeedProfile, TREMOR_HZ, Wobble};
use super::record::{Contact, Recorder, Reject, attempt_seed, counts, drive, step};
use super::{Demo, DemoInfo, DemoParams};
use crate::config::SimConfig;
use crate::env::GreenhouseEnv;
use crate::expert::ExpertError;
use crate::expert::bottleneck::{Bottleneck, INTERACTION_PRESS_M, interaction_aim};
use crate::geometry::V3;
use crate::trials::Trial;

/// An interaction demonstration in `trial`: from a perturbed `b` (the
/// [`crate::expert::bottleneck()`] of its scene) to touching the fruit.
pub fn interaction_demo(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Demo, ExpertError> {
    let pressing = SimConfig {
        touch_distance_m: sim.touch_distance_m - INTERACTION_PRESS_M,
        ..sim.clone()
    };
    let mut env = GreenhouseEnv::new(pressing)?;
    let mut failures = 0;
    for attempt in 0..p.max_attempts {
        let s = attempt_seed(seed, attempt);
        let mut rng = ChaCha8Rng::seed_from_u64(s);
        let offset = V3::from_fn(|_, _| rng.random_range(-p.perturb_m..p.perturb_m));
        let tilt = V3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize()
            * rng.random_range(0.0..p.perturb_rad);
        let start = Pose::new(
            b.pose.position + offset,
            nalgebra::UnitQuaternion::from_scaled_axis(tilt) * b.pose.rotation,
        );
        let obs = env.reset(trial)?;
        let mut contact = Contact::new(false);
        let first = match drive(&mut env, obs, &start, p, &mut rng, None, &mut contact)? {
            Ok(o) => o,
            Err(Reject::NoPath) => {
                failures += 1;
                continue;
            }
            Err(Reject::Execution) => continue,
        };
        let Some(g0) = target_state(
            &first.depth,
            first.target_box.as_ref(),
            &TargetStateParams::default(),
        )?
        else {
            continue;
        };
        let mut rec = Recorder::new(&env);
        let mut contact = Contact::new(true);
        if let Some(steps) = approach(&mut env, first, p, &mut rng, &mut rec, &mut contact)? {
            return Ok(Demo {
                frames: rec.frames,
                info: DemoInfo {
                    trial: trial.id.to_string(),
                    description: trial.description(),
                    spec: trial.spec,
                    goal_pose: start.to_vec7(),
                    approach_pitch_deg: b.pitch_deg,
                    approach_yaw_deg: b.yaw_deg,
                    approach_roll_deg: b.roll_deg,
                    standoff_m: b.standoff_m,
                    seed: s,
                    attempts: attempt + 1,
                    steps,
                    min_clearance_m: contact.min_clearance,
                    contact_depth_m: contact.max_depth,
                    final_error_m: 0.0,
                },
                planner: counts(failures, attempt + 1),
                g0: Some(g0),
            });
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts: p.max_attempts,
    })
}

/// Moves the tip straight towards [`interaction_aim`] at constant orientation until the
/// target is touched (the path the bottleneck search checked, from a perturbed start); the
/// number of recorded steps, or `None` on a stem strike, a violation or a miss.
fn approach(
    env: &mut GreenhouseEnv,
    mut obs: Observation,
    p: &DemoParams,
    rng: &mut ChaCha8Rng,
    rec: &mut Recorder,
    contact: &mut Contact,
) -> Result<Option<usize>, ExpertError> {
    let start = obs.ee_pose;
    let dt = 1.0 / env.config().control_rate_hz;
    let aim = interaction_aim(
        env.world().ok_or(crate::SimError::NoEpisode)?,
        &start.position,
    );
    let fruit = &aim;
    let length = (fruit - start.position).norm();
    let profile = SpeedProfile {
        peak: rng.random_range(p.interaction_speed_m_s.0..p.interaction_speed_m_s.1),
        accel: rng.random_range(p.accel_m_s2.0..p.accel_m_s2.1),
        min: p.min_speed_m_s,
        // Decelerate towards the aim point: the surface is touched before it.
        length,
        hesitation: None,
    };
    let tremor = Wobble::random(p.tremor_m, TREMOR_HZ, rng);
    let (mut s, mut t) = (0.0, 0.0);
    // Past the end of the path the aim point stays commanded while the arm catches up.
    for _ in 0..((length / p.min_speed_m_s / dt) as usize + p.settle_steps) {
        s = (s + profile.at(s) * dt).min(length);
        t += dt;
        let mut cmd = start;
        cmd.position = start.position + (fruit - start.position) * (s / length) + tremor.at(t);
        rec.push(&obs, &cmd)?;
        match step(env, &cmd, contact)? {
            Some((_, true)) => return Ok(Some(rec.frames.len())),
            Some((o, false)) => obs = o,
            None => return Ok(None),
        }
    }
    Ok(None)
}
