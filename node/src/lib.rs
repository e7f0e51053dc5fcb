//! What every AERL process is made of, learner and worker alike: its Zenoh session's
//! configuration and logs ([`session`]), worker credentials ([`credentials`]), the CPUs it may
//! use ([`cpus`]) and how it is told to stop ([`signals`]). Nothing here knows MuJoCo, libtorch
//! or the algorithm.

pub mod cpus;
pub mod credentials;
pub mod session;
pub mod signals;
