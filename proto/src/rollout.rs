//! One rollout as both sides speak of it: what is asked ([`RolloutRequest`]: a base blob and
//! the episode to run) and what comes back ([`Rollout`]: the return, the steps, the transitions
//! when asked). Workers run them; the learner submits them and reads their results.

use crate::messages::{Episode, Mode, Transitions};

/// What to roll out: an episode of the policy made from `blob`. `B` holds the base blob: a
/// borrowed `&[f32]`, or a shared `Arc<[f32]>` when the request is queued.
#[derive(Clone, Copy, Debug)]
pub struct RolloutRequest<B> {
    /// Base parameters: an individual or a SAC actor blob (see [`crate::layout`]).
    pub blob: B,
    /// How the policy is made from the blob, and how its episode runs.
    pub episode: Episode,
}

impl<B> RolloutRequest<B> {
    /// An episode of `blob` as it is (no mutation).
    pub fn unmutated(blob: B, mode: Mode, env_seed: u64, record: bool) -> Self {
        RolloutRequest { blob, episode: Episode::unmutated(mode, env_seed, record) }
    }
}

/// The result of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    /// Episode return (sum of rewards, f64).
    pub fitness: f64,
    /// Environment steps simulated.
    pub steps: u32,
    /// Ended by termination (not by the time limit).
    pub terminated: bool,
    /// The transitions, when requested.
    pub transitions: Option<Transitions>,
}
