//! Simulated greenhouse for ObstaDiff: the paper's real-robot benchmark (§4.1) made
//! reproducible in software.
//!
//! - [`scene`] / [`plants`]: a bench in front of a Sawyer arm with a target pepper plant
//!   (fruit on a stalk, own leaves), three obstacle species between the robot and the
//!   target, background plants, pots, supports, trellis wires and walls. Every primitive
//!   carries a label (background / obstacle / target), a contact role and an appearance;
//!   scenes are built from a seeded [`scene::SceneSpec`] and serialise to JSON.
//! - [`trials`]: the three training obstacle configurations × 30 target poses and the
//!   TPG (20), OLG (21) and TAG (20) trial sets, deterministic and disjoint from training;
//!   [`benchmark`]: each trial as evaluated, with a reachable target pose.
//! - [`collection`]: the jobs of a demonstration collection (which scenes, target poses
//!   and replay entries) and the recording of one.
//! - [`camera`] / [`render`]: a wrist-mounted RealSense D455 model (640×480, published
//!   field of view, range, stereo noise, dropout at thin structures and occlusion
//!   edges), ray cast over a BVH of analytic primitives ([`geometry`], [`bvh`]), parallel
//!   over rows, Lambertian shading; any resolution (intrinsics scale with it).
//! - [`arm`]: Sawyer kinematics from its URDF, damped-least-squares IK with restarts.
//! - [`contact`]: capsule contacts and clearance of the arm against the scene.
//! - [`env`]: [`GreenhouseEnv`], the core [`obstadiff_core::env::Environment`].
//!
//! Choices where the paper is silent (documented at each item): world frame = Sawyer
//! base frame (x forward, y left, z up); the end-effector pose is the gripper tip
//! ([`arm::GRIPPER_LENGTH`] beyond the flange); the robot itself is not rendered (the
//! camera is mounted so that the gripper stays out of view); leaves are rigid.

pub mod arm;
pub mod benchmark;
pub mod bvh;
pub mod collection;
pub mod config;
pub mod contact;
pub mod detector;
pub mod env;
pub mod expert;
pub mod geometry;
mod noise;
pub mod plants;
pub mod render;
pub mod scene;
pub mod trials;
pub mod world;

/// The camera model (intrinsics, mount, depth sensor), kept at the crate root for its users.
pub use render::camera;

pub use arm::{Joints, Sawyer};
pub use benchmark::{BenchmarkTrial, benchmark_trial, first_reachable};
pub use config::SimConfig;
pub use env::GreenhouseEnv;
pub use scene::{Scene, SceneSpec};
pub use trials::{Trial, redrawn_trial, training_trial, trial, trials};
pub use world::World;

use obstadiff_core::env::TrialId;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("no such trial: {0}")]
    NoSuchTrial(String),
    #[error("invalid simulator setting: {0}")]
    Config(String),
    #[error("no episode is running: call reset first")]
    NoEpisode,
    #[error("episode {0} is over: call reset to start another")]
    EpisodeOver(TrialId),
    #[error("joint command {0}")]
    JointCommand(String),
}
