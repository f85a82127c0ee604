//! Why the expert's replayed interactions collide: for every trial of an
//! `obstadiff eval --controller expert` run whose replay touched an obstacle, re-executes the
//! logged commands in the simulator and prints which robot part touched what (the plant, its
//! role), at which replay step, how far the replayed tip had left this scene's own straight
//! approach axis (tip at the switch → `interaction_aim`), and whether replaying this scene's
//! own straight approach from the same switch pose (same per-step progress, constant
//! orientation) would also have touched something. The selected entry's start perturbation
//! is measured as the angle between its tool-frame travel direction and the one from its
//! scene's unperturbed bottleneck. Per trial it also says whether the approach is free from
//! the joints at the switch, how far (max |Δq|) those joints are from the IK of the same
//! tool pose along a straight path from home (the IK's path dependence), and, where the
//! trial has a bottleneck (a policy runs trials without one too), the same comparisons with
//! the bottleneck's joints. Works for any controller's evaluation.
//!
//! Run: `cargo run --release -p obstadiff-sim --example replay_collisions -- EVAL_DIR DATASET_DIR`
//! (EVAL_DIR holds `trials.csv` and `logs/`).

use std::collections::BTreeMap;
use std::path::Path;

use obstadiff_core::Pose;
use obstadiff_core::dataset::Dataset;
use obstadiff_core::env::{Environment, Event, TrialId};
use obstadiff_sim::arm::{IkParams, Joints, joint_gap};
use obstadiff_sim::expert::bottleneck::{
    approach_is_free, bottleneck, continuous_ik, interaction_aim,
};
use obstadiff_sim::geometry::V3;
use obstadiff_sim::scene::{ObjectKind, Role, SceneSpec};
use obstadiff_sim::trials::Trial;
use obstadiff_sim::{GreenhouseEnv, Sawyer, SimConfig, World};
use serde_json::Value;

type Res<T> = Result<T, Box<dyn std::error::Error>>;

fn pose(v: &Value) -> Res<Pose> {
    let a: Vec<f64> = serde_json::from_value(v.clone())?;
    Ok(Pose::from_vec7(&a)?)
}

/// Every (part, object, role, depth) the arm penetrates at `q`.
fn contacts(world: &World, arm: &Sawyer, q: &Joints) -> Vec<(&'static str, String, f64)> {
    let mut out = Vec::new();
    for c in arm.fk(q).capsules() {
        world.capsule_distances(&c.a, &c.b, c.radius, 0.0, |id, d| {
            if d < 0.0 {
                let p = &world.scene().primitives[id];
                let what = match world.scene().objects[p.object].kind {
                    ObjectKind::TargetPlant => "target-plant".to_string(),
                    ObjectKind::Obstacle(s) => format!("obstacle-{}", s.name()),
                    ObjectKind::BackgroundPlant(s) => format!("background-{}", s.name()),
                    k => format!("{k:?}").to_lowercase(),
                };
                let role = match p.role {
                    Role::Foliage => "leaf",
                    Role::Stem => "stem",
                    Role::Rigid => "rigid",
                    Role::Target => "fruit",
                };
                out.push((c.name, format!("{what}/{role}"), -d));
            }
        });
    }
    out
}

/// Contacts of one step from `q0` to the arm's joints now, in 8 joint-space substeps.
fn step_contacts(env: &GreenhouseEnv, q0: &Joints) -> Res<BTreeMap<(&'static str, String), f64>> {
    let q1 = env.joints().ok_or("no episode")?;
    let world = env.world().ok_or("no episode")?;
    let mut worst = BTreeMap::new();
    for k in 1..=8 {
        let t = k as f64 / 8.0;
        let q: Joints = std::array::from_fn(|i| q0[i] + (q1[i] - q0[i]) * t);
        for (part, what, d) in contacts(world, env.arm(), &q) {
            let e = worst.entry((part, what)).or_insert(0.0f64);
            *e = e.max(d);
        }
    }
    Ok(worst)
}

struct Run {
    /// First replay step (0 = the switch step's command) with an obstacle event, and what.
    first: Option<(usize, String)>,
    /// Tip distance from the own approach line at that step, and the largest before it.
    off_axis_at_first_m: f64,
    max_off_axis_m: f64,
    ending: String,
    deepest: f64,
    /// The arm's joints at the switch.
    q_switch: Joints,
}

/// Executes `commands` (the logged ones up to the switch, then `replay`) and reports the
/// replay's contacts.
fn execute(sim: &SimConfig, t: &Trial, before: &[Pose], replay: &[Pose]) -> Res<Run> {
    let mut env = GreenhouseEnv::new(sim.clone())?;
    env.reset(t)?;
    for c in before {
        env.step(c)?;
    }
    let world = env.world().ok_or("no episode")?.clone();
    let q_switch = env.joints().ok_or("no episode")?;
    let p0 = env.arm().tip_pose(&q_switch).position;
    let aim = interaction_aim(&world, &p0);
    let dir = (aim - p0).normalize();
    let off = |p: &V3| {
        let v = p - p0;
        (v - dir * v.dot(&dir)).norm()
    };
    let mut run = Run {
        first: None,
        off_axis_at_first_m: 0.0,
        max_off_axis_m: 0.0,
        ending: "replay_exhausted".into(),
        deepest: 0.0,
        q_switch,
    };
    for (k, c) in replay.iter().enumerate() {
        let q0 = env.joints().ok_or("no episode")?;
        let r = env.step(c)?;
        let tip = r.observation.ee_pose.position;
        let hit: Vec<_> = step_contacts(&env, &q0)?.into_iter().collect();
        for e in &r.events {
            if let Event::ObstacleCollision { depth_m, .. } = e {
                run.deepest = run.deepest.max(*depth_m);
            }
        }
        let collided = r
            .events
            .iter()
            .any(|e| matches!(e, Event::ObstacleCollision { .. }));
        if run.first.is_none() {
            run.max_off_axis_m = run.max_off_axis_m.max(off(&tip));
            if collided {
                let what: Vec<String> = hit
                    .iter()
                    .map(|((part, what), d)| format!("{part}>{what} {:.1}mm", d * 1000.0))
                    .collect();
                run.first = Some((k, what.join(", ")));
                run.off_axis_at_first_m = off(&tip);
            }
        }
        if r.done {
            run.ending = r
                .events
                .iter()
                .find_map(|e| match e {
                    Event::TargetTouched => Some("touched".to_string()),
                    Event::Violation { reason } => Some(format!("{reason:?}").to_lowercase()),
                    _ => None,
                })
                .unwrap_or_default();
            break;
        }
    }
    Ok(run)
}

/// Angle (degrees) between the tool-frame travel direction of the entry as recorded and
/// that from its scene's unperturbed bottleneck.
fn perturbation_deg(spec: &SceneSpec, start: &Pose, arm: &Sawyer) -> Res<(f64, f64)> {
    let world = World::new(obstadiff_sim::Scene::build(spec));
    let b = bottleneck(&world, arm).ok_or("entry scene has no bottleneck")?;
    let own = |p: &Pose| p.rotation.inverse() * (interaction_aim(&world, &p.position) - p.position);
    let a = own(start).normalize();
    let c = own(&b.pose).normalize();
    Ok((
        a.dot(&c).clamp(-1.0, 1.0).acos().to_degrees(),
        start.distance(&b.pose),
    ))
}

fn main() -> Res<()> {
    let args: Vec<String> = std::env::args().collect();
    let (eval, data) = match &args[..] {
        [_, e, d] => (Path::new(e), Path::new(d)),
        _ => return Err("usage: replay_collisions EVAL_DIR DATASET_DIR".into()),
    };
    let sim = SimConfig {
        image_width: 32,
        image_height: 24,
        ..SimConfig::default()
    };
    let arm = Sawyer::new();
    let ds = Dataset::open(data)?;
    let library = ds.replay_library()?;
    let replay_scenes = &ds.manifest().replay_scenes;
    let mut perturbations = BTreeMap::new();
    let csv = std::fs::read_to_string(eval.join("trials.csv"))?;
    println!(
        "trial | entry (scene, tilt°, start offset mm, demo brush mm) | ending | first contact: replay step, part>object/role depth | off-axis at contact / max before (mm) | own straight approach: first contact (step), ending"
    );
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let (setting, index, entry) = (f[0], f[1], f[8]);
        let Ok(entry) = entry.parse::<usize>() else {
            continue;
        };
        let id: TrialId = format!("{setting}:{index}").parse()?;
        let log_file: Value = serde_json::from_str(&std::fs::read_to_string(
            eval.join("logs")
                .join(format!("{setting}_{:02}.json", index.parse::<usize>()?)),
        )?)?;
        let log = &log_file["log"];
        let steps = log["steps"].as_array().ok_or("no steps")?;
        let switch = log["switch_step"].as_u64().ok_or("no switch")? as usize;
        let any_contact = steps.iter().any(|s| {
            s["events"]
                .as_array()
                .is_some_and(|e| e.iter().any(|e| e["kind"] == "obstacle_collision"))
        });
        let early = steps[..switch].iter().any(|s| {
            s["events"]
                .as_array()
                .is_some_and(|e| e.iter().any(|e| e["kind"] == "obstacle_collision"))
        });
        if !any_contact {
            continue;
        }
        // The trial as evaluated (a redrawn one where the drawn pose had no bottleneck).
        let t: Trial = serde_json::from_value(log_file["trial"].clone())?;
        if t.id != id {
            return Err(format!("{id}: its log holds trial {}", t.id).into());
        }
        let commands: Vec<Pose> = steps
            .iter()
            .map(|s| pose(&s["commanded"]))
            .collect::<Res<_>>()?;
        let (before, logged_replay) = commands.split_at(switch);
        // The full replay as the runtime would command it (the log stops at the ending).
        let start = pose(&steps[switch]["ee_pose"])?;
        let replay = library.replay(
            entry,
            &start,
            obstadiff_core::switching::ReplayMode::Relative,
        )?;
        assert!(
            replay
                .iter()
                .zip(logged_replay)
                .all(|(a, b)| a.distance(b) < 1e-9),
            "{id}: logged replay differs from the library's"
        );
        let replayed = execute(&sim, &t, before, &replay)?;
        // This scene's own straight approach from the switch pose: the replay's progress
        // along its own travel direction, put on the line to this scene's aim.
        let world = World::new(t.scene());
        let aim = interaction_aim(&world, &start.position);
        let dir = (aim - start.position).normalize();
        let own: Vec<Pose> = replay
            .iter()
            .map(|p| {
                let s = (p.position - start.position).norm();
                Pose::new(start.position + dir * s, start.rotation)
            })
            .collect();
        let straight = execute(&sim, &t, before, &own)?;
        // The bottleneck's approach check from its own joints (straight IK from home) and
        // from the joints the arm has at the switch (after the planner's path).
        // (Trials without a bottleneck, which a policy runs anyway, have none to compare.)
        let from_bottleneck = match bottleneck(&world, &arm) {
            Some(b) => {
                let dq = joint_gap(&b.joints, &replayed.q_switch);
                let elbow = (arm.fk(&b.joints).joint_origin[4]
                    - arm.fk(&replayed.q_switch).joint_origin[4])
                    .norm();
                format!(
                    "free from b.joints {}, max|dq| {dq:.2} rad, j4 moved {:.0} mm, switch {:.0} mm before b",
                    approach_is_free(&world, &arm, &b.joints),
                    elbow * 1000.0,
                    start.distance(&b.pose) * 1000.0,
                )
            }
            None => "no bottleneck".to_string(),
        };
        let free_now = approach_is_free(&world, &arm, &replayed.q_switch);
        // How far the joints the path left the arm with are from those a straight tool
        // path from home gives the same tool pose (the IK's path dependence), as the
        // bottleneck search computes them.
        let from_home = continuous_ik(
            &arm,
            &IkParams::default(),
            &arm.tip_pose(&replayed.q_switch),
        );
        let path_dependence = match from_home {
            Some(q) => format!("{:.2} rad", joint_gap(&q, &replayed.q_switch)),
            None => "not reachable continuously from home".to_string(),
        };
        let scene = &replay_scenes[entry];
        let (tilt, offset) = match perturbations.get(&entry) {
            Some(p) => *p,
            None => {
                let spec: SceneSpec = serde_json::from_value(scene["spec"].clone())?;
                let p = perturbation_deg(&spec, &pose(&scene["goal_pose"])?, &arm)?;
                perturbations.insert(entry, p);
                p
            }
        };
        let first = |r: &Run| {
            r.first
                .as_ref()
                .map_or("none".to_string(), |(k, w)| format!("{k}: {w}"))
        };
        println!(
            "{id} | {entry} ({}, {tilt:.1}°, {:.0}, {:.1}) | {}{} | {} | {:.1} / {:.1} | {} ; {} | from switch joints {free_now}, straight from home to the switch pose max|dq| {path_dependence}, {from_bottleneck}",
            scene["trial"].as_str().unwrap_or("?"),
            offset * 1000.0,
            scene["contact_depth_m"].as_f64().unwrap_or(f64::NAN) * 1000.0,
            replayed.ending,
            if early {
                " (contact before the switch)"
            } else {
                ""
            },
            first(&replayed),
            replayed.off_axis_at_first_m * 1000.0,
            replayed.max_off_axis_m * 1000.0,
            first(&straight),
            straight.ending,
        );
    }
    Ok(())
}
