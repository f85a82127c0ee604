//! The search behind `arm::HOME_SEED`: among the distinct IK solutions of the home pose
//! (from 400 random seeds) whose joints stay behind the aisle (x ≤ 0.40 m) and off their
//! limits, how many bottleneck candidates (the 88 coarse axes at the nominal stand-off,
//! upright) of 10 training scenes each reaches along straight tool paths without a joint
//! jump (> 0.2 rad per 1 cm) or a limit. Run: `cargo run --release -p obstadiff-sim
//! --example home_reach`.

use obstadiff_core::Pose;
use obstadiff_core::env::Setting;
use obstadiff_sim::arm::{IkParams, Joints, home_pose};
use obstadiff_sim::expert::bottleneck::{
    CAMERA_STANDOFF_M, approach_axes, approach_axis, pose_on_axis,
};
use obstadiff_sim::{Sawyer, World, trials};
use rand::{RngExt, SeedableRng};

fn reaches(arm: &Sawyer, home: &Joints, pose: &Pose, ik: &IkParams) -> bool {
    let mut q = *home;
    let from = arm.tip_pose(&q);
    let n = ((from.distance(pose) + 0.2 * from.angle_to(pose)) / 0.01)
        .ceil()
        .max(1.0) as usize;
    for k in 1..=n {
        let Ok(next) = arm.ik(&from.interpolate(pose, k as f64 / n as f64), &q, ik) else {
            return false;
        };
        if (0..7).any(|i| (next[i] - q[i]).abs() > 0.2) || arm.at_limit(&next) {
            return false;
        }
        q = next;
    }
    true
}

fn main() {
    let arm = Sawyer::new();
    let ik = IkParams::default();
    let one = IkParams {
        restarts: 0,
        ..IkParams::default()
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x40e);
    let mut homes: Vec<Joints> = vec![arm.home()];
    for _ in 0..400 {
        let seed: Joints = std::array::from_fn(|i| rng.random_range(arm.lower[i]..arm.upper[i]));
        let Ok(q) = arm.ik(&home_pose(), &seed, &one) else {
            continue;
        };
        let behind = arm.fk(&q).joint_origin.iter().all(|p| p.x <= 0.40);
        let distinct = homes
            .iter()
            .all(|h| (0..7).any(|i| (h[i] - q[i]).abs() >= 0.3));
        if behind && distinct && !arm.at_limit(&q) {
            homes.push(q);
        }
    }
    let scenes: Vec<World> = trials::trials(Setting::Train, 2025)
        .iter()
        .step_by(9)
        .map(|t| World::new(t.scene()))
        .collect();
    for (k, h) in homes.iter().enumerate() {
        let mut ok = 0;
        let mut total = 0;
        for w in &scenes {
            let fruit = w.fruit().pose.position;
            for (p, y) in approach_axes().into_iter().take(88) {
                let pose =
                    pose_on_axis(&fruit, &approach_axis(&fruit, p, y), CAMERA_STANDOFF_M, 0.0);
                total += 1;
                ok += usize::from(reaches(&arm, h, &pose, &ik));
            }
        }
        let margin = (0..7)
            .map(|i| (h[i] - arm.lower[i]).min(arm.upper[i] - h[i]))
            .fold(f64::MAX, f64::min);
        let label = if k == 0 { "current home" } else { "candidate" };
        println!(
            "{label} {:?} margin {margin:.2} rad: {ok}/{total}",
            h.map(|v| (v * 100.0).round() / 100.0)
        );
    }
}
