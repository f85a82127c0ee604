//! ObstaDiff's alignment-stage diffusion policy (§3.3–3.4, App. A.2) on burn's flex CPU
//! backend: the [`StructuredObsEncoder`](encoder::StructuredObsEncoder), the conditional
//! 1-D U-Net ([`unet`]), DDPM/DDIM [`scheduler`]s, the min–max [`normalizer`], training with
//! an [`ema`] of the weights ([`train::train`]), safetensors [`checkpoint`]s and the
//! [`DiffusionPolicy`] that implements core's `Policy` trait.
//!
//! Where the paper is silent this crate follows Diffusion Policy (real-stanford) / LeRobot,
//! and each file says which choice it made. In short:
//! - encoder: "same" padding `k/2`; GroupNorm with `C/16` groups; spatial softmax with
//!   temperature 1 on a `[−1, 1]` grid, `(x, y)` per channel; TOB fed in `[0, 1]` as the
//!   paper states; the pose is min–max normalised;
//! - U-Net: Diffusion Policy's `ConditionalUnet1D` (step embedding 128, kernel 5,
//!   GroupNorm 8, FiLM scale + bias, unused finest skip), PyTorch-equivalent default
//!   initialisation (uniform ±1/√fan_in) drawn from the device generator seeded by
//!   `policy.seed`; it runs channel-last with each convolution as one GEMM (same sums);
//!   inference runs the same arithmetic in plain Rust with fused loops
//!   ([`unet_infer::InferenceUnet`], equal to the burn forward within 1e-4);
//! - data: the training set stores images as `u8` (`round(255·v)`: TOB masks exact, depth
//!   to 1/255) and decodes them per batch ([`data`]);
//! - schedulers: diffusers' `squaredcos_cap_v2`, K = 100, ε-prediction (the quick preset
//!   predicts the clean actions instead, diffusers' `prediction_type = "sample"`: see
//!   [`scheduler::PredictionType`]), clip to `[−1, 1]`, DDIM η = 0, `set_alpha_to_one`,
//!   leading timesteps; DDPM "fixed_small";
//! - training: AdamW (1e-4, betas 0.95/0.999, eps 1e-8, wd 1e-6), cosine lr with 500
//!   warm-up steps, EMA power 0.75 / inv_gamma 1 / max 0.9999, validation on the 10 %
//!   held-out episodes (seed 42) with the EMA weights;
//! - baselines (§4.1): [`resnet`] is DP's real-image ResNet-18 (torchvision layout,
//!   GroupNorm with `C/16` groups, no pretrained weights, global average pool → 512-D, scaled
//!   by `1/√512` so it does not drown the pose,
//!   random 90 % crop in training, centre crop at evaluation) with the
//!   [`resnet::ObsEncoder`] seam for the U-Net — `policy.encoder = "resnet18"` with
//!   `policy.image_input = "rgb" | "rgbd" | "tob"` gives DP(RGB), DP(RGB-D), DP(TOB), trained
//!   by the same [`train::train`] (1038-D condition at `T_o = 2`); [`act`] is ACT as LeRobot implements it
//!   (post-norm, 4/4/1 layers, latent 32, `L1 + 10·KL`, AdamW 1e-5, no temporal ensembling).
//!
//! Training on flex runs Mish, GroupNorm → activation and the image encoders' Conv2d
//! (im2col + GEMM) as fused kernels with handwritten backwards, and the AdamW and EMA
//! updates as one pass per parameter ([`fused`], [`adamw`]); the same functions fall back
//! to burn's composition on other devices.
//!
//! Actions are 7-D poses in the robot's base frame (Diffusion Policy), or with
//! `policy.action_frame = "end-effector"` relative to the latest observed pose
//! ([`action_frame`]); the normaliser's action statistics are those of the frame used.
//!
//! Inference runs the U-Net's denoising steps in plain Rust ([`unet_infer`]), its
//! convolution weights in `f32` or, with `policy.inference_weights = "f16"`, in half
//! floats widened inside the product ([`half_gemm`]; our choice, for speed: a step is
//! bound by reading the weights).
//!
//! Training runs on flex unless `train.device` names a GPU backend compiled in with the
//! `cuda` or `wgpu` feature ([`device`]); inference always runs on the CPU.

pub mod act;
pub mod action_frame;
pub mod adamw;
pub mod batch_grads;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod device;
pub mod ema;
pub mod encoder;
mod epochs;
pub mod error;
pub mod fused;
pub mod half_gemm;
pub mod model;
pub mod normalizer;
pub mod open_loop;
pub mod policy;
pub mod resnet;
mod resume;
pub mod scheduler;
pub mod speed;
pub mod train;
pub mod unet;
pub mod unet_infer;

pub use config::{
    ActionFrame, EncoderKind, InferenceWeights, LrScheduler, POSE_DIM, PolicyConfig, SampleChoice,
    TrainConfig,
};
pub use data::TrainingSet;
pub use device::TrainDevice;
pub use error::{Error, Result};
pub use policy::DiffusionPolicy;
pub use train::{TrainReport, train, train_on};
