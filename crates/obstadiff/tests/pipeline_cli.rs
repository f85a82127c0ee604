//! collect → train → eval through the command line, on a tiny configuration: the loop the
//! quickstart runs, small enough for CI.

use std::path::Path;
use std::process::Command;

fn obstadiff(args: &[&str], paths: &[(&str, &Path)]) -> std::process::Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_obstadiff"));
    cmd.args(args);
    for (flag, p) in paths {
        cmd.arg(flag).arg(p);
    }
    cmd.output().unwrap()
}

fn ok(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// 1 configuration × 3 poses rendered at 32×24, TOB 24×32, no replay library.
const TINY: [&str; 16] = [
    "--set",
    "sim.image_width=32",
    "--set",
    "sim.image_height=24",
    "--set",
    "switch.image_width=32.0",
    "--set",
    "switch.image_height=24.0",
    "--set",
    "tob.height=24",
    "--set",
    "tob.width=32",
    "--set",
    "collect.n_configs=1",
    "--set",
    "collect.poses_per_config=3",
];

/// `eval` arguments for the first TPG trial, cut short.
const ONE_TPG_TRIAL: [&str; 6] = [
    "--settings",
    "tpg",
    "--limit",
    "1",
    "--set",
    "sim.episode_timeout_s=1.5",
];

/// One epoch of ObstaDiff on `data` at the tiny configuration, with `extra` arguments.
fn train_tiny(data: &Path, run: &Path, extra: &[&str]) {
    let mut args = vec![
        "train",
        "--set",
        "train.epochs=1",
        "--set",
        "train.batch_size=8",
    ];
    args.extend(extra);
    args.extend(TINY);
    ok(&obstadiff(&args, &[("--data", data), ("--out", run)]));
}

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn collect_train_and_evaluate_three_trials() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    let (data, run, eval) = (root.join("data"), root.join("run"), root.join("eval"));

    let mut args = vec!["collect", "--quiet", "--set", "collect.n_replay=0"];
    args.extend(TINY);
    ok(&obstadiff(&args, &[("--out", &data)]));

    train_tiny(&data, &run, &["--set", "collect.n_replay=0"]);
    assert!(run.join("checkpoints/best.safetensors").exists());
    assert!(run.join("config.toml").exists());

    let args = ["eval", "--limit", "1", "--set", "sim.episode_timeout_s=1.5"];
    let out = obstadiff(&args, &[("--run", &run), ("--out", &eval)]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("| obstadiff |"));
    let csv = std::fs::read_to_string(eval.join("trials.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), 3, "{csv}");
    assert!(
        rows[0].starts_with("tpg,0,")
            && rows[1].starts_with("olg,0,")
            && rows[2].starts_with("tag,0,")
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["pooled"]["n"], 3);
    for f in [
        "table.md",
        "table.csv",
        "rates.png",
        "sheet_tpg.png",
        "paths/olg_00.png",
    ] {
        assert!(eval.join(f).exists(), "{f}");
    }

    // The straight-line reference row runs through the same loop.
    let straight = root.join("straight");
    let mut args = vec!["eval", "--controller", "straight"];
    args.extend(ONE_TPG_TRIAL);
    let out = obstadiff(&args, &[("--run", &run), ("--out", &straight)]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("| straight |"));

    // A policy acting in joint space, relative to the observed joints: trained on the
    // IK's joint goals of the recorded commands and executed as joint commands.
    let joint_run = root.join("joint-run");
    train_tiny(
        &data,
        &joint_run,
        &[
            "--set",
            "policy.action_frame=joint-offsets",
            "--set",
            "policy.observed_joints=7",
        ],
    );
    let joint_eval = root.join("joint-eval");
    let mut args = vec!["eval"];
    args.extend(ONE_TPG_TRIAL);
    ok(&obstadiff(
        &args,
        &[("--run", &joint_run), ("--out", &joint_eval)],
    ));
    let log: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(joint_eval.join("logs/tpg_00.json")).unwrap(),
    )
    .unwrap();
    let steps = log["log"]["steps"].as_array().unwrap();
    assert!(!steps.is_empty());
    for s in steps.iter().filter(|s| s["stage"] == "align") {
        assert_eq!(
            s["commanded_joints"].as_array().map(Vec::len),
            Some(7),
            "{s}"
        );
    }

    // A checkpoint that does not match the run's config is refused with the key named.
    let out = obstadiff(
        &["eval", "--limit", "1", "--set", "policy.down_dims=[8,16]"],
        &[("--run", &run)],
    );
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("down_dims"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The ACT network shrunk for CI.
const TINY_ACT: [&str; 12] = [
    "--set",
    "act.resnet_base_width=16",
    "--set",
    "act.dim_model=32",
    "--set",
    "act.n_heads=4",
    "--set",
    "act.dim_feedforward=64",
    "--set",
    "act_train.epochs=1",
    "--set",
    "act_train.batch_size=8",
];

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn reproduce_trains_and_evaluates_every_method_then_reuses_them() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().to_path_buf();
    // Collected first at the full episode timeout; reproduce then finds the dataset done.
    let mut args = vec!["collect", "--quiet", "--set", "collect.n_replay=0"];
    args.extend(TINY);
    ok(&obstadiff(&args, &[("--out", &root.join("data"))]));

    let mut args = vec![
        "reproduce",
        "--methods",
        "obstadiff,dp-rgb,dp-rgbd,dp-tob,act-rgb,act-tob",
        "--limit",
        "1",
        "--set",
        "collect.n_replay=0",
        "--set",
        "train.epochs=1",
        "--set",
        "train.batch_size=8",
        "--set",
        "sim.episode_timeout_s=1.5",
    ];
    args.extend(TINY);
    args.extend(TINY_ACT);
    ok(&obstadiff(&args, &[("--out", &root)]));

    let csv = std::fs::read_to_string(root.join("table.csv")).unwrap();
    let methods: Vec<&str> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(
        methods,
        [
            "obstadiff",
            "dp-rgb",
            "dp-rgbd",
            "dp-tob",
            "act-rgb",
            "act-tob"
        ],
        "{csv}"
    );
    assert!(csv.lines().skip(1).all(|l| l.ends_with(",3")), "{csv}");
    for f in ["table.md", "rates.png", "val_loss.png"] {
        assert!(root.join(f).exists(), "{f}");
    }
    let config = std::fs::read_to_string(root.join("runs/act-rgb/config.toml")).unwrap();
    assert!(config.contains("image_input = \"rgb\""), "{config}");
    // DP(RGB-D): DP's ResNet on RGB + depth, with the paper's batch of 16.
    let config = std::fs::read_to_string(root.join("runs/dp-rgbd/config.toml")).unwrap();
    let config: toml::Table = toml::from_str(&config).unwrap();
    assert_eq!(config["policy"]["encoder"].as_str(), Some("resnet18"));
    assert_eq!(config["policy"]["image_input"].as_str(), Some("rgbd"));
    assert_eq!(config["train"]["batch_size"].as_integer(), Some(16));

    // A rerun trains nothing again: the logs of the finished runs are left as they were.
    let log = root.join("runs/act-tob/checkpoints/train_log.csv");
    let before = std::fs::metadata(&log).unwrap().modified().unwrap();
    ok(&obstadiff(&args, &[("--out", &root)]));
    assert_eq!(std::fs::metadata(&log).unwrap().modified().unwrap(), before);
    assert_eq!(
        std::fs::read_to_string(root.join("table.csv")).unwrap(),
        csv
    );
}
