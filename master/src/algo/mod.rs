//! The algorithm, readable against the paper, on its own: it imports neither the runtime nor the
//! outputs (the crate's `trainer`, Algorithm 2's generation loop, ties the three together). [`sac`]
//! is SAC v2 with the policy direction (Eq. 7-12) and [`replay`] its buffer; [`es`] the
//! centered ranks and the ES gradient; [`adam`] the optimizer of both; [`population`] the
//! composition, mirrored pairs, ranking and crossover; [`adaptive`] Eq. 6 and `RL_Flag`;
//! [`schedule`] Eq. 13.

pub mod adam;
pub mod adaptive;
pub mod es;
pub mod population;
pub mod replay;
pub mod sac;
pub mod schedule;
