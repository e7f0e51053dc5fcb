//! The AERL learner: AESAC (paper Algorithm 2) and its comparisons.
//!
//! - [`config`]: every hyperparameter, the presets, validation;
//! - [`trainer`]: the generation loop over an [`evaluator::Evaluator`];
//! - [`sac`]: SAC v2 on tch with the policy direction (Eq. 7-12); [`replay`]: its buffer;
//! - [`es`]: centered ranks, the ES gradient and Adam; [`population`]: composition, mirrored
//!   pairs, ranking, crossover; [`adaptive`]: Eq. 6 and `RL_Flag`; [`schedule`]: Eq. 13;
//! - [`cluster`]: the Zenoh evaluator (workers anywhere); [`local_workers`]: the embedded default;
//! - [`metrics`]: per-generation rows as JSONL, CSV and TensorBoard events;
//! - [`plot`], [`report`]: the paper's figures and tables from run directories; [`diversity`]:
//!   first-layer snapshots of the population, embedded by [`tsne`];
//! - [`checkpoint`]: atomic checkpoints for exact resume; [`policy_file`]: policies as safetensors.

pub mod adaptive;
pub mod checkpoint;
pub mod cluster;
pub mod config;
pub mod diversity;
pub mod es;
pub mod evaluator;
pub mod local_workers;
pub mod metrics;
pub mod plot;
pub mod policy_file;
pub mod population;
pub mod replay;
pub mod report;
pub mod sac;
pub mod schedule;
pub mod tsne;
pub mod trainer;
