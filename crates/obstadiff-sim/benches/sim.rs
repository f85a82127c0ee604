//! Speed targets of the simulator (issue 3): a 320×240 frame ≤ 15 ms and a 640×480 frame
//! ≤ 50 ms on 2 cores, a whole-arm contact check ≤ 20 µs, an IK solve from the current
//! joints ≤ 10 µs.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use obstadiff_sim::arm::IkParams;
use obstadiff_sim::camera::{DepthSensor, Intrinsics};
use obstadiff_sim::{Sawyer, SimConfig, World, contact, render, trial};

fn setup() -> (World, Sawyer) {
    let cfg = SimConfig::default();
    let t = trial("olg:4".parse().unwrap(), cfg.greenhouse_seed).unwrap();
    (World::new(t.scene()), Sawyer::new())
}

fn frames(c: &mut Criterion) {
    let (world, arm) = setup();
    let sensor = DepthSensor::from_config(&SimConfig::default());
    let cam = arm.camera_pose(&arm.home());
    for (w, h) in [(320, 240), (640, 480), (160, 120)] {
        let intr = Intrinsics::d455_at(w, h);
        c.bench_function(&format!("render_{w}x{h}"), |b| {
            b.iter(|| black_box(render::render(&world, &cam, &intr, &sensor, 1)))
        });
    }
}

fn arm_queries(c: &mut Criterion) {
    let (world, arm) = setup();
    let cfg = SimConfig::default();
    // A configuration in the middle of the foliage, on the way from home to the fruit.
    let home = arm.home();
    let mid = arm.tip_pose(&home).interpolate(
        &world.fruit().pose.compose(&obstadiff_core::Pose::IDENTITY),
        0.0,
    );
    let mut target = mid;
    target.position = arm.tip_pose(&home).position * 0.4 + world.fruit().pose.position * 0.6;
    let q = arm.ik(&target, &home, &IkParams::default()).unwrap_or(home);
    c.bench_function("contact_check_whole_arm", |b| {
        b.iter(|| {
            let f = arm.fk(black_box(&q));
            black_box(contact::check(
                &world,
                &f.capsules(),
                &f.tip.translation.vector,
                cfg.clearance_cap_m,
                cfg.touch_distance_m,
            ))
        })
    });
    // IK of a 10 Hz tracking step: the command is 1 cm and 1° away from the current pose.
    let current = arm.tip_pose(&q);
    let mut next = current;
    next.position.x += 0.01;
    next.rotation =
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, 1f64.to_radians()) * next.rotation;
    let params = IkParams::default();
    c.bench_function("ik_from_current_joints", |b| {
        b.iter(|| black_box(arm.ik(black_box(&next), &q, &params)))
    });
}

criterion_group!(benches, frames, arm_queries);
criterion_main!(benches);
