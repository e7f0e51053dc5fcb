//! Where rollouts run, behind [`evaluator::Evaluator`]: on this process's threads
//! ([`evaluator::InProcess`]), or on Zenoh workers anywhere ([`cluster`]), which the learner can
//! start on its own machine ([`local_workers`], the embedded default).

pub mod cluster;
pub mod door;
pub mod evaluator;
pub mod local_workers;
