//! Demonstrations and expert commands: clean, reproducible, where they should end.

use obstadiff_core::Pose;
use obstadiff_core::dataset::Frames;
use obstadiff_core::env::{Environment, Event};

use super::*;
use crate::config::SimConfig;
use crate::env::GreenhouseEnv;
use crate::expert::bottleneck::{Bottleneck, approach_is_free};
use crate::trials::{Trial, training_trial};

fn tiny() -> SimConfig {
    SimConfig {
        image_width: 32,
        image_height: 24,
        ..SimConfig::default()
    }
}

/// Re-executes the stored actions in a fresh environment: no contact, no violation.
fn replay_is_clean(sim: &SimConfig, trial: &Trial, frames: &Frames) -> Pose {
    let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
    let mut obs = env.reset(trial).unwrap();
    for (t, a) in frames.action.iter().enumerate() {
        let ee = Pose::from_vec7(&frames.ee_pose[t]).unwrap();
        // IK stops within its tolerance, so a last-bit difference in a command (the
        // quaternion is renormalised when read back) can move a step: measured up to
        // 4.5 mm for one step of train:0 (its IK restarts from another seed), back to
        // 1e-5 m two steps later.
        assert!(
            ee.distance(&obs.ee_pose) < 5e-3,
            "{}: row {t}: stored ee_pose is {} m from the observed one",
            trial.id,
            ee.distance(&obs.ee_pose)
        );
        let r = env.step(&Pose::from_vec7(a).unwrap()).unwrap();
        assert!(
            r.events.iter().all(|e| matches!(e, Event::TargetTouched)),
            "{}: step {t}: {:?}",
            trial.id,
            r.events
        );
        obs = r.observation;
    }
    obs.ee_pose
}

/// The first `n` training scenes (configs interleaved) that have a bottleneck.
fn scenes_with_bottleneck(n: usize, seed: u64) -> Vec<(Trial, Bottleneck)> {
    let arm = crate::arm::Sawyer::new();
    (0..30)
        .map(|i| training_trial(i % 3, i / 3, seed).unwrap())
        .filter_map(|t| {
            crate::expert::bottleneck(&crate::world::World::new(t.scene()), &arm).map(|b| (t, b))
        })
        .take(n)
        .collect()
}

#[test]
fn alignment_demos_are_collision_free_and_end_at_the_bottleneck() {
    let sim = tiny();
    let p = DemoParams::default();
    let scenes = scenes_with_bottleneck(3, sim.greenhouse_seed);
    assert_eq!(scenes.len(), 3);
    for (i, (trial, b)) in scenes.iter().enumerate() {
        let demo = alignment_demo(&sim, trial, b, 11 + i as u64, &p).unwrap();
        let f = &demo.frames;
        assert_eq!(f.len(), demo.info.steps);
        assert!(f.len() > 10, "{} steps", f.len());
        let goal = Pose::from_vec7(&demo.info.goal_pose).unwrap();
        assert!(goal.distance(&b.pose) < 1e-12);
        let last = Pose::from_vec7(f.ee_pose.last().unwrap()).unwrap();
        assert!(last.distance(&goal) <= p.goal_tolerance_m);
        assert!(last.angle_to(&goal) <= p.goal_tolerance_rad);
        let home = crate::arm::Sawyer::new().tip_pose(&crate::arm::Sawyer::new().home());
        assert!(Pose::from_vec7(&f.ee_pose[0]).unwrap().distance(&home) < 1e-3);
        // The path ends with the slide along the goal's tool z at the goal's rotation (the
        // switch fires there): every command after the last turning one lies on that
        // line, off it only by the faded tremor, and the slide spans at least half the entry
        // distance (the planner's shorter entry).
        let commands: Vec<Pose> = f
            .action
            .iter()
            .map(|a| Pose::from_vec7(a).unwrap())
            .collect();
        let axis = goal.rotation * crate::geometry::V3::z();
        let slide_from = commands
            .iter()
            .rposition(|a| a.angle_to(&goal) > 1e-6)
            .map_or(0, |k| k + 1);
        let longest_step = commands
            .windows(2)
            .map(|w| w[0].distance(&w[1]))
            .fold(0.0, f64::max);
        let slide = goal.position - commands[slide_from].position;
        assert!(
            slide.dot(&axis) >= 0.5 * p.planner.entry_m - longest_step,
            "{}: slide of {} m",
            trial.id,
            slide.dot(&axis)
        );
        for a in &commands[slide_from..] {
            let back = goal.position - a.position;
            let off_axis = (back - axis * back.dot(&axis)).norm();
            assert!(
                off_axis <= p.tremor_m,
                "{}: {off_axis} m off the axis",
                trial.id
            );
        }
        // Commands keep the joints under the environment's limits, so a replay tracks.
        replay_is_clean(&sim, trial, f);
        // Same seed, same demonstration.
        let again = alignment_demo(&sim, trial, b, 11 + i as u64, &p).unwrap();
        assert_eq!(again.frames.action, f.action);
    }
}

/// Alignment demonstrations of the first `n` scenes with a bottleneck under two
/// settings, from the same seed per scene, where both were accepted at the same attempt
/// (the same planner seed). About half of all attempts are rejected, whatever the
/// setting (12 scenes × 4 seeds: 25/48 clean, 22–25/48 disturbed by 1–5 cm).
fn paired_demos(
    sim: &SimConfig,
    n: usize,
    a: &DemoParams,
    b: &DemoParams,
) -> Vec<(Trial, Bottleneck, Demo, Demo)> {
    scenes_with_bottleneck(n, sim.greenhouse_seed)
        .into_iter()
        .enumerate()
        .filter_map(|(i, (trial, bn))| {
            let seed = 11 + i as u64;
            let da = alignment_demo(sim, &trial, &bn, seed, a).ok()?;
            let db = alignment_demo(sim, &trial, &bn, seed, b).ok()?;
            (da.info.attempts == db.info.attempts).then_some((trial, bn, da, db))
        })
        .collect()
}

/// With noise injection the arm is driven off the planned path by up to the
/// disturbance while the recorded actions stay the planned commands: the same as the
/// undisturbed demonstration's with that seed until the goal is held.
#[test]
fn disturbed_demos_record_the_planned_commands_and_drift_off_them() {
    let sim = tiny();
    let clean = DemoParams::default();
    let noisy = DemoParams {
        disturbance_m: 0.02,
        disturbance_rad: 0.05,
        ..clean.clone()
    };
    let pairs = paired_demos(&sim, 4, &noisy, &clean);
    assert!(pairs.len() >= 2, "{} scenes compared", pairs.len());
    let mut largest = 0.0_f64;
    for (trial, b, d, c) in &pairs {
        // The path's commands (the last one aside: the goal-holding starts there).
        let n = c.frames.len().min(d.frames.len()) - 2;
        let path = |f: &Frames| f.action[..n].to_vec();
        assert_eq!(path(&d.frames), path(&c.frames), "{}", trial.id);
        // The observed tool is off the clean execution's by the disturbance (plus the
        // arm's lag behind it), and ends at the bottleneck all the same.
        for t in 0..n {
            let at = Pose::from_vec7(&d.frames.ee_pose[t]).unwrap();
            let clean_at = Pose::from_vec7(&c.frames.ee_pose[t]).unwrap();
            largest = largest.max(at.distance(&clean_at));
            assert!(at.distance(&clean_at) < 0.06, "{}: row {t}", trial.id);
        }
        let last = Pose::from_vec7(d.frames.ee_pose.last().unwrap()).unwrap();
        assert!(last.distance(&b.pose) <= noisy.goal_tolerance_m);
    }
    assert!(largest > 0.005, "largest drift {largest} m");
}

/// The shortest of several plans: its first plan is the single-plan demonstration's,
/// so the recorded path is never longer (beyond the tremor; keeping the longest
/// instead fails here, 0.88 m against 0.76 m on train:30).
#[test]
fn several_plans_per_attempt_keep_the_shortest_route() {
    let sim = tiny();
    let one = DemoParams::default();
    let six = DemoParams {
        plans_per_attempt: 6,
        ..one.clone()
    };
    let length = |f: &Frames| -> f64 {
        let p: Vec<Pose> = f
            .action
            .iter()
            .map(|a| Pose::from_vec7(a).unwrap())
            .collect();
        p.windows(2).map(|w| w[0].distance(&w[1])).sum()
    };
    let pairs = paired_demos(&sim, 6, &one, &six);
    assert!(pairs.len() >= 2, "{} scenes compared", pairs.len());
    for (trial, _, a, c) in &pairs {
        let (la, lc) = (length(&a.frames), length(&c.frames));
        assert!(
            lc <= la + 0.01,
            "{}: {lc} m with six plans, {la} m with one",
            trial.id
        );
    }
}

/// On tpg:0 most plans (17 of 20 seeds) bring the arm to the bottleneck with an elbow
/// from which the approach to the fruit strikes a stem (with seed 2 the first plan does,
/// and this test fails without the check); the expert's commands arrive with joints from
/// which it is free.
#[test]
fn expert_commands_arrive_with_a_free_approach() {
    let sim = tiny();
    let p = DemoParams::default();
    let t = crate::trials::trial("tpg:0".parse().unwrap(), sim.greenhouse_seed).unwrap();
    let arm = crate::arm::Sawyer::new();
    let world = crate::world::World::new(t.scene());
    let b = crate::expert::bottleneck(&world, &arm).unwrap();
    let commands = expert_commands(&sim, &t, &b, 2, &p).unwrap();
    assert!(commands.last().unwrap().distance(&b.pose) < 1e-12);
    let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
    env.reset(&t).unwrap();
    for c in commands.iter().chain(std::iter::repeat_n(&b.pose, 10)) {
        let r = env.step(c).unwrap();
        assert!(r.events.is_empty(), "{:?}", r.events);
    }
    assert!(approach_is_free(&world, &arm, &env.joints().unwrap()));
}

#[test]
fn interaction_demo_touches_the_fruit_from_near_the_bottleneck() {
    // The quick preset's size: at 32×24 the fruit's central crop holds a pixel or two.
    let sim = SimConfig {
        image_width: 128,
        image_height: 96,
        ..SimConfig::default()
    };
    let p = DemoParams::default();
    for (trial, b) in scenes_with_bottleneck(2, sim.greenhouse_seed) {
        let demo = interaction_demo(&sim, &trial, &b, 5, &p).unwrap();
        let g0 = demo.g0.unwrap();
        assert!(g0.is_finite());
        // The fruit is near the image centre, its near surface about a radius nearer
        // than the stand-off.
        assert!(
            (g0.u - 64.0).abs() < 12.0 && (g0.v - 48.0).abs() < 12.0,
            "{}: {g0:?}",
            trial.id
        );
        assert!(
            (g0.d - 1000.0 * (b.standoff_m - 0.035)).abs() < 40.0,
            "{}: {g0:?}",
            trial.id
        );
        let start = Pose::from_vec7(&demo.frames.ee_pose[0]).unwrap();
        let goal = Pose::from_vec7(&demo.info.goal_pose).unwrap();
        assert!(start.distance(&goal) <= p.goal_tolerance_m);
        assert!(start.distance(&b.pose) <= 0.02);
        assert!(demo.frames.len() > 3);
        // Foliage may be brushed, never beyond the environment's limit (a violation
        // would have rejected the attempt).
        assert!(demo.info.contact_depth_m < sim.penetration_limit_m);
        // The touch is the tip reaching the fruit: the last commanded step ends within
        // the touch distance of its surface.
        let world = crate::world::World::new(trial.scene());
        let last = Pose::from_vec7(demo.frames.ee_pose.last().unwrap()).unwrap();
        assert!(world.fruit_distance(&last.position) < 0.04, "{}", trial.id);
    }
}
