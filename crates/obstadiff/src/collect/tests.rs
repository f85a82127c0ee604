//! A small collection end to end: resumed after an interruption, refused with other
//! demonstrator settings, every demonstration clean when executed again.

use super::*;
use obstadiff_core::Pose;
use obstadiff_core::dataset::Dataset;
use obstadiff_core::env::Environment;
use obstadiff_sim::GreenhouseEnv;
use obstadiff_sim::scene::SceneSpec;
use obstadiff_sim::trials::Trial;

/// 1 configuration × 4 poses and 2 replay entries, at a tiny image size.
fn small() -> Config {
    let sets = [
        "sim.image_width=32",
        "sim.image_height=24",
        "switch.image_width=32.0",
        "switch.image_height=24.0",
        "collect.n_configs=1",
        "collect.poses_per_config=4",
        "collect.n_replay=2",
        // The clean demonstrator (the quick preset draws 3 × 6 noisy plans): these
        // tests count demonstrations per scene and turn each option on themselves.
        "collect.draws_per_scene=1",
        "collect.plans_per_demo=1",
        "collect.disturbance_m=0.0",
        "collect.disturbance_rad=0.0",
    ];
    Config::load("quick", &sets.map(String::from)).unwrap()
}

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn interrupted_collection_resumes_and_every_demo_is_clean() {
    let cfg = small();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("dataset");
    // "Interrupted" after three episodes: only those are committed.
    let first = collect(&cfg, &out, false, Some(3)).unwrap();
    assert_eq!((first.new_episodes, first.new_replay), (3, 0));
    assert_eq!(Dataset::open(&out).unwrap().n_episodes(), 3);
    // A rerun continues where it stopped.
    let second = collect(&cfg, &out, false, None).unwrap();
    assert_eq!((second.resumed_episodes, second.resumed_replay), (3, 0));
    // Every scene has a demonstration (a target pose without a bottleneck is redrawn).
    assert_eq!(second.skipped_scenes, 0);
    let n = 4;
    assert_eq!((second.new_episodes, second.new_replay), (n - 3, 2));
    let ds = Dataset::open(&out).unwrap();
    assert_eq!((ds.n_episodes() as u64, ds.n_replay_entries()), (n, 2));
    assert!(ds.replay_library().unwrap().len() == 2);
    // A third run has nothing left to do.
    let third = collect(&cfg, &out, false, None).unwrap();
    assert_eq!((third.new_episodes, third.new_replay), (0, 0));
    // Continuing it with noise injection would mix two kinds of demonstration.
    let mut noisy = cfg.clone();
    noisy.collect.disturbance_m = 0.02;
    let err = collect(&noisy, &out, false, None).unwrap_err();
    assert!(err.to_string().contains("disturbance_m = 0"), "{err}");
    // So would continuing it with more draws per scene.
    let mut more = cfg.clone();
    more.collect.draws_per_scene = 2;
    let err = collect(&more, &out, false, None).unwrap_err();
    assert!(err.to_string().contains("draws_per_scene = 1"), "{err}");

    // Every stored alignment demonstration, executed again, touches no obstacle and
    // ends at its bottleneck.
    let sim = sim_config(&cfg);
    let m = ds.manifest();
    let redraws: u64 = m
        .scenes
        .iter()
        .map(|s| s["target_redraws"].as_u64().unwrap())
        .sum();
    assert_eq!(redraws, second.redraws);
    for scene in &m.scenes {
        assert_eq!(
            (&scene["disturbance_m"], &scene["plans_per_demo"]),
            (&json!(0.0), &json!(1))
        );
    }
    for ep in 0..ds.n_episodes() {
        let f = ds.read_episodes(ep..ep + 1).unwrap();
        let spec: SceneSpec = serde_json::from_value(m.scenes[ep]["spec"].clone()).unwrap();
        let id = m.scenes[ep]["trial"].as_str().unwrap().parse().unwrap();
        let mut env = GreenhouseEnv::new(sim.clone()).unwrap();
        env.reset(&Trial { id, spec }).unwrap();
        for a in &f.action[..f.len() - 1] {
            let r = env.step(&Pose::from_vec7(a).unwrap()).unwrap();
            assert!(r.events.is_empty(), "episode {ep}: {:?}", r.events);
        }
        let goal: Vec<f64> = serde_json::from_value(m.scenes[ep]["goal_pose"].clone()).unwrap();
        let goal = Pose::from_vec7(&goal).unwrap();
        let last = f.ee_pose(f.len() - 1).unwrap();
        assert!(
            last.distance(&goal) < 0.006 && last.angle_to(&goal) < 0.035,
            "episode {ep}"
        );
        assert!(
            f.target_bbox(f.len() - 1).unwrap().is_some(),
            "fruit in view at the end"
        );
    }
    // Every interaction demonstration touched the fruit (the demonstrator keeps only
    // those) brushing foliage less deeply than the environment's limit, with a finite g0.
    let library = ds.replay_library().unwrap();
    for (k, scene) in m.replay_scenes.iter().enumerate() {
        let depth = scene["contact_depth_m"].as_f64().unwrap();
        assert!(depth < cfg.sim.penetration_limit_m, "replay {k}: {depth}");
        assert!(library.entries()[k].g0.is_finite());
    }
}
