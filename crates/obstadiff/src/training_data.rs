//! Demonstrations → the policy's in-memory training set.
//!
//! Each recorded frame goes through the same [`Perception`] as at run time, with the
//! simulated detector in front of it (seeded per episode), so the policy is trained on
//! what the robot's detector would have reported — the paper trains on YOLO-World +
//! MobileSAM output, not on ground truth. End-effector poses and actions are written with
//! `qw ≥ 0` ([`obstadiff_core::Pose::canonical`]). The image each method sees is taken
//! from the perceived frame by its [`ImageInput`]: the TOB, RGB, or RGB + TOB depth. A
//! policy acting in joint space (`policy.action_frame = "joints"` or `"joint-offsets"`)
//! gets as its actions the joint goals the arm's IK makes of the recorded commands.

use anyhow::{Context, Result};
use obstadiff_core::dataset::Dataset;
use obstadiff_core::env::{Detector, Observation};
use obstadiff_policy::TrainingSet;
use obstadiff_policy::data::quantize;
use obstadiff_policy::resnet::ImageInput;
use obstadiff_sim::GreenhouseEnv;
use obstadiff_sim::arm::DOF;
use obstadiff_sim::detector::SimDetector;

use crate::config::Config;
use obstadiff_runtime::Perception;

/// Demonstrations decoded at a time: the raw frames (RGB, depth and segmentation at the
/// render size) of all 270 of the quick preset took 1.5 GB beside the 0.3 GB set they are
/// reduced to.
const EPISODES_PER_READ: usize = 8;

/// Builds the training set of every demonstration in `dataset`, images as `input`.
pub fn training_set(
    cfg: &Config,
    dataset: &Dataset,
    seed: u64,
    input: ImageInput,
) -> Result<TrainingSet> {
    let n = dataset.n_episodes();
    anyhow::ensure!(
        n > 0,
        "{}: the dataset has no demonstration",
        dataset.root().display()
    );
    let ends = dataset.episode_ends().to_vec();
    let mut perception = Perception::new(
        cfg.tob.clone(),
        cfg.target_state.clone(),
        cfg.depth.hole_fill_max_age,
    );
    // Images go straight into the set's byte storage (see `obstadiff_policy::data`).
    let (h, w) = (cfg.tob.height as usize, cfg.tob.width as usize);
    let rows = ends.last().map_or(0, |&e| e as usize);
    let mut images = Vec::with_capacity(rows * input.channels() * h * w);
    let mut pixels = Vec::new();
    let (mut ee_poses, mut actions) = (Vec::with_capacity(rows), Vec::with_capacity(rows));
    let joint_dim = dataset.manifest().joint_dim as usize;
    // A joint-space policy learns the joints the simulated arm's IK gives each recorded
    // command from the recorded joints: the goal the arm was driven to, undisturbed.
    let ik = if cfg.policy.action_frame.is_joint_space() {
        anyhow::ensure!(
            joint_dim == DOF,
            "{}: policy.action_frame = {:?} learns the arm's {DOF} joint positions, but the \
             dataset records {joint_dim} per step (one collected before joints were recorded \
             has none)",
            dataset.root().display(),
            cfg.policy.action_frame
        );
        Some(GreenhouseEnv::new(cfg.sim.clone())?)
    } else {
        None
    };
    let mut joints = Vec::with_capacity(rows * joint_dim);
    for group in (0..n).step_by(EPISODES_PER_READ) {
        let episodes = group..(group + EPISODES_PER_READ).min(n);
        let first_row = dataset.episode_rows(episodes.clone())?.start as usize;
        let frames = dataset.read_episodes(episodes.clone())?;
        for ep in episodes {
            let ep_rows = dataset.episode_rows(ep..ep + 1)?;
            perception.reset();
            let mut detector = SimDetector::new(cfg.detector.clone(), false, seed ^ ep as u64)?;
            for row in ep_rows.start as usize..ep_rows.end as usize {
                let i = row - first_row;
                let obs = Observation {
                    rgb: frames.rgb_image(i)?,
                    depth: frames.depth_image(i)?,
                    seg: Some(frames.seg_map(i)?),
                    target_box: frames.target_bbox(i)?,
                    ee_pose: frames.ee_pose(i)?,
                    joints: frames.joints(i)?.to_vec(),
                    time: 0.0,
                };
                let dets = detector.detect(&obs)?;
                let perceived = perception
                    .process(&obs, &dets)
                    .with_context(|| format!("episode {ep}, frame {row}"))?;
                pixels.clear();
                input.append_pixels(&perceived.frame, h, w, &mut pixels)?;
                images.extend(pixels.iter().map(|&v| quantize(v)));
                ee_poses.push(obs.ee_pose.canonical().to_vec7_f32());
                joints.extend(obs.joints.iter().map(|&q| q as f32));
                let action = frames.action(i)?;
                actions.push(match &ik {
                    None => action.canonical().to_vec7_f32(),
                    Some(env) => {
                        let q: [f64; DOF] = std::array::from_fn(|k| obs.joints[k]);
                        let goal = env.arm().ik(&action, &q, env.ik_params()).map_err(|e| {
                            anyhow::anyhow!("episode {ep}, frame {row}: IK of the action: {e:?}")
                        })?;
                        goal.map(|v| v as f32)
                    }
                });
            }
        }
    }
    Ok(
        TrainingSet::from_images(input.channels(), h, w, images, ee_poses, actions, ends)?
            .with_joints(joint_dim, joints)?,
    )
}
