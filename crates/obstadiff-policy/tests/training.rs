//! End-to-end: a tiny policy overfits two demonstrations, checkpoints round-trip, a
//! mismatched config is named, and training resumes where it stopped.

mod common;

use common::{TwoDemos, device_turn, diffusion_overfit_schedule};
use std::path::{Path, PathBuf};
use std::sync::LazyLock;

use obstadiff_core::Pose;
use obstadiff_core::policy::{ActionChunk, ObsHistory, Policy, PolicyFrame};
use obstadiff_policy::checkpoint::load_checkpoint;
use obstadiff_policy::scheduler::PredictionType;
use obstadiff_policy::{
    ActionFrame, DiffusionPolicy, Error, InferenceWeights, PolicyConfig, SampleChoice, TrainConfig,
    TrainingSet, train,
};

const DEMOS: TwoDemos = common::DEMOS_16;
const LEN: usize = DEMOS.len;

fn tiny_policy() -> PolicyConfig {
    DEMOS.tiny_policy()
}

fn demos() -> TrainingSet {
    DEMOS.tob_set()
}

/// The policy of the overfit test: as [`tiny_policy`] but with U-Net widths [64, 128] (at
/// [16, 32], GroupNorm(8) over 2 channels per group, the U-Net could not fit even this data)
/// and predicting the clean actions, as the quick preset.
fn overfit_policy() -> PolicyConfig {
    PolicyConfig {
        down_dims: vec![64, 128],
        step_embed_dim: 32,
        prediction_type: PredictionType::Sample,
        ..tiny_policy()
    }
}

/// Trains `policy` on the two demonstrations with the shared overfit schedule and returns
/// the loss ratio (first / last epoch) and each episode's largest DDIM position error
/// (EMA weights of the `last` checkpoint, from the episode's first frame).
fn fit_two_demonstrations(policy: &PolicyConfig) -> (f64, [f32; 2]) {
    fit_two_demonstrations_on(policy, &demos(), |ep| DEMOS.history(ep, policy.n_obs_steps))
}

/// [`fit_two_demonstrations`] on `data`, episode `ep` sampled from `history(ep)`.
fn fit_two_demonstrations_on(
    policy: &PolicyConfig,
    data: &TrainingSet,
    history: impl Fn(usize) -> ObsHistory,
) -> (f64, [f32; 2]) {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let report = train(
        data,
        policy,
        &diffusion_overfit_schedule(),
        dir.path(),
        false,
    )
    .unwrap();
    for f in [
        "best.safetensors",
        "last.safetensors",
        "resume.bin",
        "train_log.csv",
        "config.toml",
        "normalizer.json",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
    let losses: Vec<f64> = report.log.iter().map(|r| r.train_loss).collect();
    let mut p = DiffusionPolicy::load(&report.last_checkpoint, Some(policy)).unwrap();
    let errors = [0, 1].map(|ep| {
        let chunk = p.predict(&history(ep)).unwrap();
        assert_eq!(chunk.len(), policy.horizon);
        if policy.action_frame.is_joint_space() {
            // The demonstrations' "joints" are their pose values: compare the first three.
            assert!(chunk.poses.is_empty());
            let as_poses: Vec<Pose> = chunk
                .joints
                .iter()
                .map(|q| Pose::from_vec7(q).unwrap())
                .collect();
            return DEMOS.worst_position_error(ep, &as_poses, policy.n_obs_steps - 1);
        }
        assert!(chunk.joints.is_empty());
        for pose in &chunk.poses {
            assert!((pose.rotation.quaternion().norm() - 1.0).abs() < 1e-9);
        }
        DEMOS.worst_position_error(ep, &chunk.poses, policy.n_obs_steps - 1)
    });
    let ratio = losses[0] / losses[losses.len() - 1];
    eprintln!(
        "{:?}: loss ÷{ratio:.1}, position errors {errors:?}",
        policy.prediction_type
    );
    (ratio, errors)
}

/// Training loss falls ≥ 10× and the DDIM samples of both demonstrations' first window lie
/// within 0.1 of the demonstrated positions (the x ramp spans [−1, 1], the episodes differ
/// by 0.5 in y, so a sample that follows the wrong demonstration is ≥ 0.5 off).
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn tiny_policy_overfits_two_demonstrations() {
    let (ratio, errors) = fit_two_demonstrations(&overfit_policy());
    assert!(ratio >= 10.0, "loss fell only {ratio}×");
    assert!(
        errors.iter().all(|&e| e < 0.1),
        "position errors {errors:?}"
    );
}

/// The same with the chunks relative to the latest observed pose: training converts them,
/// sampling converts them back, and the samples must land on the same base-frame poses.
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn tiny_policy_overfits_two_demonstrations_in_the_end_effector_frame() {
    let policy = PolicyConfig {
        action_frame: ActionFrame::EndEffector,
        ..overfit_policy()
    };
    let (ratio, errors) = fit_two_demonstrations(&policy);
    assert!(ratio >= 10.0, "loss fell only {ratio}×");
    assert!(
        errors.iter().all(|&e| e < 0.1),
        "position errors {errors:?}"
    );
}

/// A policy acting in joint space relative to the observed joints: the demonstrations'
/// seven "joint positions" are their pose values and the actions' are the demonstrated
/// poses' values, so training subtracts the latest observed values, sampling adds them
/// back, and the samples must land on the demonstrated values as the pose policies' do.
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn tiny_policy_overfits_two_demonstrations_with_joint_offset_actions() {
    let policy = PolicyConfig {
        action_frame: ActionFrame::JointOffsets,
        observed_joints: 7,
        ..overfit_policy()
    };
    let data = demos();
    let joints: Vec<f32> = (0..data.n_frames())
        .flat_map(|i| *data.ee_pose(i))
        .collect();
    let data = data.with_joints(7, joints).unwrap();
    let history = |ep: usize| {
        let mut h = ObsHistory::new(2).unwrap();
        for f in DEMOS.history(ep, 2).frames() {
            h.push(PolicyFrame {
                joints: f.ee_pose.canonical().to_vec7().to_vec(),
                ..f.clone()
            });
        }
        h
    };
    let (ratio, errors) = fit_two_demonstrations_on(&policy, &data, history);
    assert!(ratio >= 10.0, "loss fell only {ratio}×");
    assert!(
        errors.iter().all(|&e| e < 0.1),
        "position errors {errors:?}"
    );
    // Offsets from joints the policy does not observe are a configuration error.
    let blind = PolicyConfig {
        observed_joints: 0,
        ..policy
    };
    assert!(
        blind
            .validate()
            .unwrap_err()
            .to_string()
            .contains("observed_joints = 7")
    );
}

/// The two demonstrations seen through episode 0's images and poses, told apart only by
/// two joint positions per frame: (−1, 0.3) in episode 0, (+1, 0.3) in episode 1.
fn joint_only_demos() -> (TrainingSet, impl Fn(usize) -> ObsHistory) {
    let joints = |ep: usize| vec![2.0 * ep as f64 - 1.0, 0.3];
    let n = 2 * LEN;
    let tobs: Vec<f32> = std::iter::repeat_n(DEMOS.tob(0), n).flatten().collect();
    let poses: Vec<[f32; 7]> = (0..2)
        .flat_map(|_| (0..LEN).map(|i| DEMOS.pose(0, i)))
        .collect();
    let actions = (0..2)
        .flat_map(|ep| (0..LEN).map(move |i| DEMOS.action(ep, i)))
        .collect();
    let flat = (0..2)
        .flat_map(|ep| std::iter::repeat_n(joints(ep), LEN).flatten())
        .map(|q| q as f32)
        .collect();
    let data = TrainingSet::new(16, 16, tobs, poses, actions, vec![LEN as u64, n as u64])
        .unwrap()
        .with_joints(2, flat)
        .unwrap();
    let history = move |ep: usize| {
        let mut h = ObsHistory::new(2).unwrap();
        for f in DEMOS.history(0, 2).frames() {
            h.push(PolicyFrame {
                joints: joints(ep),
                ..f.clone()
            });
        }
        h
    };
    (data, history)
}

/// A policy that observes joint positions reads them: with the images and poses of the two
/// demonstrations the same, it can follow each only through the joints. Every sampled
/// position lies nearer its own demonstration than the other, which is 0.5 away in y
/// alone: within 0.25. (This asks which demonstration is followed; the overfit tests' 0.1
/// is their precision criterion. Measured: 0.113 / 0.110.)
#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn a_policy_observing_joints_tells_apart_what_only_the_joints_show() {
    let policy = PolicyConfig {
        observed_joints: 2,
        ..overfit_policy()
    };
    let (data, history) = joint_only_demos();
    let (ratio, errors) = fit_two_demonstrations_on(&policy, &data, &history);
    assert!(ratio >= 10.0, "loss fell only {ratio}×");
    assert!(
        errors.iter().all(|&e| e < 0.25),
        "position errors {errors:?}"
    );

    // Data without joints, or a history without them, are named errors.
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let err = train(
        &demos(),
        &policy,
        &diffusion_overfit_schedule(),
        dir.path(),
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("observed_joints = 2"), "{err}");
    let tiny = PolicyConfig {
        observed_joints: 2,
        ..tiny_policy()
    };
    let one_epoch = TrainConfig {
        epochs: 1,
        ..diffusion_overfit_schedule()
    };
    let report = train(&data, &tiny, &one_epoch, dir.path(), false).unwrap();
    let mut p = DiffusionPolicy::load(&report.last_checkpoint, None).unwrap();
    let err = p.predict(&DEMOS.history(0, 2)).unwrap_err().to_string();
    assert!(err.contains("observes 2 joint positions"), "{err}");
    assert_eq!(p.normalizer().joint_dim(), 2);
    // The open-loop report hands the policy the joints it observes.
    let r = obstadiff_policy::open_loop::open_loop_errors(&mut p, &data, &[0, 1], 4, 8).unwrap();
    assert!(r.windows > 0 && r.executed_position_mm.mean.is_finite());
    // A checkpoint that observes joints does not load as one that does not.
    assert!(DiffusionPolicy::load(&report.last_checkpoint, Some(&tiny_policy())).is_err());
}

/// The last checkpoint of [`tiny_policy`] after one epoch on the two demonstrations,
/// without validation: trained once per test run, since the tests only read it. Callers
/// hold the device turn: building a model (to train or to load into) reseeds burn's
/// process-global generator and draws from it, so a test that builds one unguarded can
/// move the weights another test initialises (the overfit test's errors went from 0.088 /
/// 0.076 alone to 0.104 / 0.087 beside the others, past its 0.1).
fn one_epoch_checkpoint() -> &'static Path {
    static CHECKPOINT: LazyLock<PathBuf> = LazyLock::new(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("training-one-epoch");
        // A checkpoint of an earlier run (or another build) must not be resumed from.
        let _ = std::fs::remove_dir_all(&dir);
        let train_cfg = TrainConfig {
            batch_size: 16,
            epochs: 1,
            val_ratio: 0.0,
            progress: false,
            ..TrainConfig::default()
        };
        train(&demos(), &tiny_policy(), &train_cfg, &dir, false)
            .unwrap()
            .last_checkpoint
    });
    &CHECKPOINT
}

#[test]
fn checkpoint_round_trips_and_mismatch_is_named() {
    let _turn = device_turn();
    let policy = tiny_policy();
    let checkpoint = one_epoch_checkpoint();
    let mut a = DiffusionPolicy::load(checkpoint, None).unwrap();
    let mut b = DiffusionPolicy::load(checkpoint, Some(&policy)).unwrap();
    let h = DEMOS.history(0, policy.n_obs_steps);
    assert_eq!(a.predict(&h).unwrap(), b.predict(&h).unwrap());

    // The DDIM step count and the executed slice are sampling settings: a checkpoint loads
    // with others and samples with them, as `set_inference_steps` does.
    let fewer = PolicyConfig {
        num_inference_steps: policy.num_inference_steps / 2,
        n_action_steps: 1,
        ..policy.clone()
    };
    let mut c = DiffusionPolicy::load(checkpoint, Some(&fewer)).unwrap();
    assert_eq!(c.config(), &fewer);
    a.set_inference_steps(fewer.num_inference_steps).unwrap();
    a.reseed(policy.seed);
    assert_eq!(a.predict(&h).unwrap(), c.predict(&h).unwrap());

    // So is the storage of the inference weights: f16 samples far closer to f32 than
    // another noise seed does.
    let half = PolicyConfig {
        inference_weights: InferenceWeights::F16,
        ..fewer.clone()
    };
    let mut d = DiffusionPolicy::load(checkpoint, Some(&half)).unwrap();
    assert_eq!(d.config(), &half);
    a.reseed(policy.seed);
    let full = a.predict(&h).unwrap();
    let halved = d.predict(&h).unwrap();
    let other_noise = a.predict(&h).unwrap();
    let (by_weights, by_noise) = (
        position_gap(&full, &halved),
        position_gap(&full, &other_noise),
    );
    eprintln!("f16 vs f32: {by_weights:.2e} m summed; another noise draw: {by_noise:.2e} m");
    assert!(by_weights * 5.0 < by_noise);

    let other = PolicyConfig {
        down_dims: vec![32, 64],
        ..policy.clone()
    };
    let err = load_checkpoint(checkpoint, Some(&other), &burn::tensor::Device::flex()).unwrap_err();
    assert!(matches!(err, Error::ConfigMismatch { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("policy.down_dims") && msg.contains("[16, 32]") && msg.contains("[32, 64]"),
        "{msg}"
    );

    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"not a checkpoint").unwrap();
    assert!(DiffusionPolicy::load(&garbage, None).is_err());
}

/// Summed position distance between two chunks (m).
fn position_gap(x: &ActionChunk, y: &ActionChunk) -> f64 {
    x.poses
        .iter()
        .zip(&y.poses)
        .map(|(p, q)| p.position.metric_distance(&q.position))
        .sum()
}

/// With several samples per re-plan the policy executes one of the chunks the same noise
/// gives one by one (their medoid), not a blend of them.
#[test]
fn several_samples_per_plan_execute_one_of_them() {
    let _turn = device_turn();
    let policy = tiny_policy();
    let checkpoint = one_epoch_checkpoint();
    let h = DEMOS.history(0, policy.n_obs_steps);
    let mut single = DiffusionPolicy::load(checkpoint, None).unwrap();
    let drawn = single.predict_batch(&[&h, &h, &h, &h]).unwrap();
    let four = PolicyConfig {
        samples_per_plan: 4,
        ..policy.clone()
    };
    let mut medoid = DiffusionPolicy::load(checkpoint, Some(&four)).unwrap();
    let chosen = medoid.predict(&h).unwrap();
    let gaps: Vec<f64> = drawn.iter().map(|d| position_gap(&chosen, d)).collect();
    let spread = position_gap(&drawn[0], &drawn[1]).max(position_gap(&drawn[0], &drawn[2]));
    assert!(spread > 1e-3, "the four draws coincide: {spread}");
    assert!(
        gaps.iter().any(|&g| g < 1e-5 * spread),
        "the chosen chunk is none of the draws: {gaps:?}"
    );
}

/// With the coherent choice the second re-plan executes, of the chunks its noise gives, the
/// one whose positions continue the first re-plan's chunk best (its step `j` against the
/// first chunk's `j + n_action_steps`); after `reset` the choice starts afresh.
#[test]
fn the_coherent_choice_continues_the_previous_chunk() {
    let _turn = device_turn();
    let policy = tiny_policy();
    let checkpoint = one_epoch_checkpoint();
    let h = DEMOS.history(0, policy.n_obs_steps);
    let later = DEMOS.history(1, policy.n_obs_steps);
    let coherent = PolicyConfig {
        samples_per_plan: 4,
        sample_choice: SampleChoice::Coherent,
        ..policy.clone()
    };
    let medoid = PolicyConfig {
        samples_per_plan: 4,
        ..policy.clone()
    };
    let mut single = DiffusionPolicy::load(checkpoint, None).unwrap();
    let mut p = DiffusionPolicy::load(checkpoint, Some(&coherent)).unwrap();
    let mut m = DiffusionPolicy::load(checkpoint, Some(&medoid)).unwrap();
    // The first re-plan has nothing to continue: the medoid.
    let first = p.predict(&h).unwrap();
    assert_eq!(first, m.predict(&h).unwrap());
    single.predict_batch(&[&h, &h, &h, &h]).unwrap();
    let drawn = single.predict_batch(&[&later; 4]).unwrap();
    let shift = policy.n_action_steps;
    let cost = |c: &ActionChunk| -> f64 {
        (0..policy.horizon - shift)
            .map(|j| {
                c.poses[j]
                    .position
                    .metric_distance(&first.poses[j + shift].position)
            })
            .sum()
    };
    let best = drawn
        .iter()
        .min_by(|a, b| cost(a).total_cmp(&cost(b)))
        .unwrap();
    let second = p.predict(&later).unwrap();
    assert!(
        position_gap(&second, best) < 1e-6,
        "not the most coherent draw: costs {:?}, chosen {}",
        drawn.iter().map(cost).collect::<Vec<_>>(),
        cost(&second)
    );
    // After a reset the next re-plan is the medoid again.
    p.reset();
    m.predict(&later).unwrap();
    assert_eq!(p.predict(&later).unwrap(), m.predict(&later).unwrap());
}

/// The observed pose enters the network with `qw ≥ 0`, the sign the training set is
/// written in (the simulator and a robot may report either sign of one rotation).
#[test]
fn the_observed_quaternion_sign_does_not_change_the_chunk() {
    let _turn = device_turn();
    let policy = tiny_policy();
    let checkpoint = one_epoch_checkpoint();
    let mut p = DiffusionPolicy::load(checkpoint, None).unwrap();
    let chunk = p.predict(&DEMOS.history(1, policy.n_obs_steps)).unwrap();
    p.reseed(policy.seed);
    let flipped = p
        .predict(&DEMOS.history_flipped(1, policy.n_obs_steps))
        .unwrap();
    assert_eq!(chunk, flipped);
}

#[test]
#[ignore = "slow tier: cargo test --workspace -- --ignored"]
fn training_resumes_after_the_last_finished_epoch() {
    let _turn = device_turn();
    let dir = tempfile::tempdir().unwrap();
    let policy = tiny_policy();
    let mut cfg = TrainConfig {
        batch_size: 16,
        epochs: 2,
        val_ratio: 0.5,
        progress: false,
        ..TrainConfig::default()
    };
    let first = train(&demos(), &policy, &cfg, dir.path(), true).unwrap();
    assert_eq!(first.resumed_after, None);
    assert!(first.log.iter().all(|r| r.val_loss.is_some()));
    // Same epochs again: nothing left to do.
    let again = train(&demos(), &policy, &cfg, dir.path(), true).unwrap();
    assert_eq!(
        (again.resumed_after, again.log.clone()),
        (Some(2), first.log.clone())
    );
    cfg.epochs = 3;
    let resumed = train(&demos(), &policy, &cfg, dir.path(), true).unwrap();
    assert_eq!(resumed.resumed_after, Some(2));
    assert_eq!(resumed.log[..2], first.log[..]);
    let per_epoch = first.log[0].step;
    assert_eq!(
        (resumed.log.len(), resumed.log[2].epoch, resumed.log[2].step),
        (3, 3, 3 * per_epoch)
    );
    // A changed architecture cannot resume.
    let other = PolicyConfig {
        kernel_size: 3,
        ..policy.clone()
    };
    let err = train(&demos(), &other, &cfg, dir.path(), true).unwrap_err();
    assert!(err.to_string().contains("policy.kernel_size"), "{err}");
    let csv = std::fs::read_to_string(dir.path().join("train_log.csv")).unwrap();
    assert_eq!(csv.lines().count(), 4);
}

/// The open-loop report covers every window of the chosen episodes, measures the "hold the
/// last observed pose" reference exactly (by hand: only x differs, by the ramp) and takes
/// the arrival error at the windows that reach an episode's end.
#[test]
fn open_loop_report_counts_windows_and_measures_holding() {
    let _turn = device_turn();
    use obstadiff_policy::open_loop::open_loop_errors;
    let mut p = DiffusionPolicy::load(one_epoch_checkpoint(), None).unwrap();
    let r = open_loop_errors(&mut p, &demos(), &[0, 1], 1, 8).unwrap();
    // LEN − 16 + 1 + 7 + 1 windows per episode.
    assert_eq!(
        (r.episodes, r.windows, r.ddim_steps),
        (2, 2 * (LEN - 7), 10)
    );
    let mut want = Vec::new();
    for _ep in 0..2 {
        for offset in -1..=(LEN as isize - 9) {
            let frame = |k: isize| (offset + k).clamp(0, LEN as isize - 1) as usize;
            let held = frame(1).saturating_sub(1) as f64 / (LEN - 1) as f64;
            for k in 1..9 {
                want.push((frame(k) as f64 / (LEN - 1) as f64 - held).abs() * 1e3);
            }
        }
    }
    let mean = want.iter().sum::<f64>() / want.len() as f64;
    assert!(
        (r.hold_position_mm.mean - mean).abs() < 1e-3,
        "{} vs {mean}",
        r.hold_position_mm.mean
    );
    assert!(r.hold_angle_deg.max < 1e-3);
    assert!(r.executed_position_mm.mean.is_finite() && r.horizon_angle_deg.max <= 180.0);
    // Windows whose 16 steps reach the episode's last frame: offsets LEN − 16 ..= LEN − 9.
    assert_eq!(r.arrival_windows, 2 * 8);
    assert!(r.arrival_position_mm.mean.is_finite() && r.arrival_angle_deg.max <= 180.0);
}
