//! The rollout side of AERL: the six Gymnasium-v5 MuJoCo tasks in Rust, the policy forward pass
//! over proto's flat parameter layout, and rollouts that return fitness and transitions.
//!
//! Nothing here links libtorch: a worker is MuJoCo plus a few matrix-vector products.

pub mod env;
pub mod envs;
pub mod mujoco_log;
pub mod policy;
pub mod rollout;
pub mod serve;

pub use env::{Env, EnvError, StepOutcome};
pub use envs::{EnvId, RewardTerms};
pub use policy::{Policy, Simd};
pub use rollout::{Episode, Mode, Roller, Rollout, RolloutError, RolloutRequest, Transitions};
