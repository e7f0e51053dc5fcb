//! The contract the AERL learner and its workers share, and nothing else.
//!
//! - [`layout`]: the flat parameter layout of the policy network (PyTorch `nn.Linear` order).
//! - [`noise`]: the seed-to-noise generator (a `u64` seed gives the same N(0,1) vector everywhere)
//!   and the mutation `base + s * lambda * eps(seed)` built on it.
//! - [`detmath`]: `ln`, `exp`, `tanh` from IEEE-754 basic operations only, so that every machine
//!   computes the same bits (the platform's libm is not bound to).
//! - [`codec`]: the wire codec (serde + bincode 2) behind one pair of functions.
//! - [`recipe`]: how a base vector is made from blobs (mutation, crossover), so that learner and
//!   workers build the same individual from a few seeds.
//! - [`messages`]: blobs, tasks and results, versioned, size-limited and checked on receipt.
//! - [`keys`]: the Zenoh key expressions, namespaced by run and worker.
//! - [`rollout`]: a rollout's request and its result, as learner and workers speak of them.

pub mod codec;
pub mod detmath;
pub mod keys;
pub mod layout;
pub mod messages;
pub mod noise;
pub mod recipe;
pub mod rollout;

/// Version of the learner-worker protocol; every message carries it.
pub const PROTOCOL_VERSION: u32 = 3;
