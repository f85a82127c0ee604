//! The expert's commands at test time (`--controller expert`): the demonstrator's plan,
//! kept only where its execution arrives with a free interaction approach.

use obstadiff_core::Pose;
use obstadiff_core::env::Environment;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::DemoParams;
use super::motion::time_parameterise;
use super::record::{arrived_with_free_approach, attempt_seed, checker};
use crate::config::SimConfig;
use crate::env::GreenhouseEnv;
use crate::expert::ExpertError;
use crate::expert::bottleneck::Bottleneck;
use crate::expert::planner::plan;
use crate::trials::Trial;

/// The expert's commands at test time (the reference row `--controller expert`): the
/// demonstrator's planner from home to `b` in `trial`'s scene, time-parameterised at the
/// control rate as a demonstration is but without the hand tremor; the last command is `b`'s
/// pose. The commands are tried out in a private environment first (the evaluation executes
/// them again): a plan is kept only if its execution arrives at `b` with joints from which
/// the interaction approach is free (`arrived_with_free_approach`). A planner failure or
/// a rejected execution is retried with a new seed, at most
/// [`EXPERT_ATTEMPTS_PER_MAX_ATTEMPT`] × [`DemoParams::max_attempts`] times: on the six
/// hardest trials of the quick preset only 0–30 % of the attempts arrive on joints with a
/// free approach (measured over 20 seeds each).
pub fn expert_commands(
    sim: &SimConfig,
    trial: &Trial,
    b: &Bottleneck,
    seed: u64,
    p: &DemoParams,
) -> Result<Vec<Pose>, ExpertError> {
    let p = DemoParams {
        tremor_m: 0.0,
        ..p.clone()
    };
    // Images are not needed: the commands are tried out at the smallest size.
    let mut env = GreenhouseEnv::new(SimConfig {
        image_width: 32,
        image_height: 24,
        ..sim.clone()
    })?;
    env.reset(trial)?;
    let q0 = env.arm().home();
    let start = env.arm().tip_pose(&q0);
    let attempts = EXPERT_ATTEMPTS_PER_MAX_ATTEMPT * p.max_attempts;
    for attempt in 0..attempts {
        let mut rng = ChaCha8Rng::seed_from_u64(attempt_seed(seed, attempt));
        let path = {
            let checker = checker(&env, &p)?;
            plan(&checker, &q0, &start, &b.pose, &mut rng)
        };
        if let Some(path) = path {
            let mut commands = time_parameterise(&path, &env, &p, &mut rng);
            commands.push(b.pose);
            if arrives_with_free_approach(&mut env, trial, &commands, b, &p)? {
                return Ok(commands);
            }
        }
    }
    Err(ExpertError::GaveUp {
        trial: trial.id.to_string(),
        attempts,
    })
}

/// How many more attempts the expert at test time gets than a demonstration (see
/// [`expert_commands`]): a demonstration the demonstrator gives up on has its training
/// scene's target pose redrawn, a benchmark trial cannot be.
pub const EXPERT_ATTEMPTS_PER_MAX_ATTEMPT: usize = 4;

/// Executes `commands` from home in `env`, then holds `b` until the tool settles (at most
/// [`DemoParams::settle_steps`]); whether the arm got there without a violation and with
/// joints from which the interaction approach is free (`arrived_with_free_approach`).
fn arrives_with_free_approach(
    env: &mut GreenhouseEnv,
    trial: &Trial,
    commands: &[Pose],
    b: &Bottleneck,
    p: &DemoParams,
) -> Result<bool, ExpertError> {
    env.reset(trial)?;
    for cmd in commands {
        if env.step(cmd)?.done {
            return Ok(false);
        }
    }
    for _ in 0..p.settle_steps {
        let r = env.step(&b.pose)?;
        let at = r.observation.ee_pose;
        if r.done
            || (at.distance(&b.pose) <= p.goal_tolerance_m
                && at.angle_to(&b.pose) <= p.goal_tolerance_rad)
        {
            break;
        }
    }
    arrived_with_free_approach(env)
}
