//! The AERL learner: AESAC (paper Algorithm 2), its comparisons, and the `aerl` command.
//!
//! - [`config`]: every hyperparameter, the presets, validation;
//! - [`generation`]: a generation of Algorithm 2, as the components a mode wires together (the
//!   population, SAC, the phase control, the variants); it submits rollouts to the runtime and
//!   writes nothing;
//! - [`trainer`]: runs the generations, the one place that ties the algorithm to the runtime and
//!   the outputs (rows, snapshots, checkpoints, policies);
//! - [`algo`]: the algorithm: SAC with the policy direction, ES, the population, the adaptive
//!   module, the mutation rate (it imports neither the runtime nor the outputs);
//! - [`runtime`]: where rollouts run: in this process, or on Zenoh workers anywhere;
//! - [`outputs`]: what a run directory holds: metrics, checkpoints, policies, diversity snapshots;
//! - [`figures`]: the paper's figures and tables from run directories;
//! - [`learner`]: the process-wide set-up of a learner process and its device;
//! - [`cmd`]: one module per `aerl` subcommand.

pub mod algo;
pub mod cmd;
pub mod config;
pub mod figures;
pub mod generation;
pub mod learner;
pub mod outputs;
pub mod runtime;
pub mod trainer;
