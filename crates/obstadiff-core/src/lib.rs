//! Core of ObstaDiff: everything that is exactly specified by the paper and shared by the
//! simulator, the policies and the binary — poses, the target–obstacle–background (TOB)
//! observation, the target state, the bottleneck switching rule with its replay library,
//! the evaluation metrics, and the traits a robot, a detector and a policy implement.
//!
//! Nothing here knows how a frame was rendered or how a policy computes, so a real robot,
//! a learned detector or another policy is one more implementation of a trait.

pub mod config;
pub mod dataset;
pub mod detection;
pub mod env;
pub mod error;
pub mod frame;
pub mod metrics;
pub mod policy;
pub mod pose;
pub mod sampler;
pub mod switching;
pub mod target_state;
pub mod tob;
pub mod val_split;

pub use error::{Error, Result};
pub use frame::{BBox, DepthImage, IndexMap, RgbImage};
pub use pose::Pose;
pub use switching::{BottleneckSwitch, ReplayEntry, ReplayLibrary, SwitchParams};
pub use target_state::{TargetState, TargetStateParams, labelled_target_state, target_state};
pub use tob::{Tob, TobParams, build_tob};
