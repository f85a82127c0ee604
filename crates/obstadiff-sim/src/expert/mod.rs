//! The expert demonstrator that takes the human teacher's place (§4.1): the bottleneck
//! pose ([`bottleneck`]), an obstacle-aware planner ([`planner`]), and demonstrations
//! recorded by executing its commands through the environment ([`demo`]).

pub mod bottleneck;
pub mod demo;
pub mod planner;

pub use bottleneck::{Bottleneck, CAMERA_STANDOFF_M, bottleneck};
pub use demo::{Demo, DemoInfo, DemoParams, alignment_demo, expert_commands, interaction_demo};
pub use planner::{PlannedPath, PlannerParams, plan};

/// Errors of the demonstrator.
#[derive(Debug, thiserror::Error)]
pub enum ExpertError {
    #[error(transparent)]
    Sim(#[from] crate::SimError),
    #[error(transparent)]
    Core(#[from] obstadiff_core::Error),
    #[error("the simulator gave no segmentation map to record")]
    NoSegmentation,
    #[error("{trial}: no valid plan or demonstration in {attempts} attempts")]
    GaveUp { trial: String, attempts: usize },
}
