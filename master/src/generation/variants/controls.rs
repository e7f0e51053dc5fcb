//! The replay-matched controls: SAC with aesac's environment steps and updates, and a
//! population that does not evolve (no ES mean update, no elites bred, no crossover), so that
//! what the population adds beyond more replay data can be measured.

use aerl_proto::messages::Episode;
use aerl_proto::messages::Mode;

use super::Variant;

/// `sac-more-data`: every generation `N_ALL` stochastic episodes of the actor as it is (no
/// mutation), for the replay.
pub struct MoreData;

impl Variant for MoreData {
    fn first_n_rl(&self, _n_rl: usize, n_all: usize) -> usize {
        n_all
    }
    fn evolves(&self) -> bool {
        false
    }
    fn shape(&self, episode: &mut Episode) {
        episode.lambda = 0.0;
        episode.mode = Mode::Stochastic;
    }
}

/// `sac-perturbed`: every generation `N_ALL` mutated copies of the actor (mirrored parameter
/// noise at lambda).
pub struct Perturbed;

impl Variant for Perturbed {
    fn first_n_rl(&self, _n_rl: usize, n_all: usize) -> usize {
        n_all
    }
    fn evolves(&self) -> bool {
        false
    }
}
