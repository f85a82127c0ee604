//! ACT (Zhao et al. 2023) as a baseline of Table 1, following LeRobot's implementation:
//! a CVAE over action chunks with a ResNet-18 + transformer policy ([`model`]), trained with
//! `L1 + 10·KL` ([`train`]) and run behind core's `Policy` trait ([`policy`]).
//!
//! Choices (LeRobot's unless said):
//! - one observation step (ACT conditions on the current frame only); the chunk of
//!   `chunk_size = 16` actions starts at the current step and the runtime executes the
//!   first `n_action_steps = 8` of it, the same receding horizon as the diffusion policies;
//!   **temporal ensembling is off** (ACT's optional `exp(−0.01·i)` blending of overlapping
//!   chunks needs a re-plan every step, which the shared runtime does not do);
//! - backbone: the GroupNorm ResNet-18 of [`crate::resnet`] without pretrained weights
//!   (LeRobot uses ImageNet weights with frozen BatchNorm, which a from-scratch network
//!   cannot have); images in `[0, 1]` mapped to `[−1, 1]`, no crop augmentation (ACT uses
//!   none);
//! - post-norm layers, ReLU feed-forward, dropout 0.1 everywhere, 4 CVAE encoder layers,
//!   4 encoder layers, 1 decoder layer, 8 heads, width 512, feed-forward 3200, latent 32;
//! - state and actions normalised by mean/std of the training split, std clipped at ≥ 1e-2
//!   (original ACT);
//! - windows from the same sequence sampler as the diffusion policies (`T_o = 1`, pad after
//!   `n_action_steps − 1` by repeating the last frame); the loss runs over all 16 actions;
//! - validation loss: the L1 error of the deployed prediction (dropout off, `z = 0`, as
//!   LeRobot's eval mode) on the held-out episodes; `best` is the lowest validation loss.
//!   The training loss is `L1 + 10·KL`; after the first epochs the KL term is ≈ 1e-4, so the
//!   two curves are comparable.

pub mod checkpoint;
pub mod config;
pub mod data;
pub mod model;
pub mod policy;
pub mod train;

pub use config::{ActConfig, ActTrainConfig};
pub use model::ActModel;
pub use policy::ActPolicy;
pub use train::{train_act, train_act_on};
