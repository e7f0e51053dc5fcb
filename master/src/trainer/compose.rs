//! Composing a generation (Algorithm 2's population): `N_RL` RL, `N_CX` crossover and the rest
//! ES individuals, in mirrored groups of one base vector, one noise seed and one episode seed;
//! its ES and crossover tasks go out at once, since they do not depend on the SAC phase.

use aerl_proto::noise::NoiseRng;
use aerl_worker::{Episode, Mode};

use super::Trainer;
use crate::algo::population::{Composition, Kind, Slot};
use crate::config::{CrossoverPartner, Mode as RunMode, ReplaySource};
use crate::runtime::evaluator::{Base, Batch, EvalTask, Evaluator};

impl<E: Evaluator> Trainer<E> {
    /// Composes the population of the coming generation (`N_RL` as decided, the elites and ES
    /// mean as updated) and submits its ES and crossover individuals at once: they do not depend
    /// on the SAC phase. The RL individuals get the actor's parameters when the generation starts.
    ///
    /// Each mirrored group (see [`Composition::slots`]) has one base vector, one noise seed and
    /// (with `shared_episode_seed`) one episode seed, so that a pair's `(u+ - u-) eps` is a
    /// finite difference around its base. Crossover group `j` is `crossover(elite_j, ES mean)`
    /// (or the next elite, with `crossover_partner = "elite"`) with the mask of one seed from the
    /// crossover stream; its task names it by that recipe.
    ///
    /// In the replay-matched controls every individual is the actor: mutated (`sac-perturbed`),
    /// or unmutated and sampling its actions (`sac-more-data`). With `cem_rl_steps`, the `+eps`
    /// half of every crossover and ES pair (and a lone one) is held back until the generation
    /// starts, when it takes its actor steps through the critics as the phase left them.
    pub(super) fn compose(&mut self) -> anyhow::Result<Composed> {
        let streams_before = [self.noise_rng.clone(), self.env_rng.clone(), self.cx_rng.clone()];
        let cfg = &self.cfg;
        let comp = Composition::new(cfg.n_all, self.n_rl, cfg.crossover_fraction)?;
        let lambda = self.lambda as f32;
        let record = self.sac.is_some() && cfg.replay_source == ReplaySource::All;
        // The groups of each kind: base (the RL ones are filled in later), noise seed, episode seed.
        let mean = Base::from(self.mean.as_slice());
        let n_elites = self.elites.len();
        let partner = |j: usize| match cfg.crossover_partner {
            CrossoverPartner::Elite if n_elites >= 2 => &self.elites[(j + 1) % n_elites],
            _ => &mean,
        };
        let mut groups: Vec<Vec<(Base, u64, u64)>> = Vec::with_capacity(3);
        for kind in Kind::ALL {
            let mut of_kind = Vec::with_capacity(comp.groups(kind));
            for j in 0..comp.groups(kind) {
                let base = match (kind, self.elites.get(j)) {
                    (Kind::Crossover, Some(elite)) => {
                        Base::crossover(elite, partner(j), self.cx_rng.next_u64(), &self.layout)
                    }
                    // Generation 0 has no elites yet: its crossover individuals start from the mean.
                    _ => mean.clone(),
                };
                of_kind.push((base, self.noise_rng.next_u64(), self.env_rng.next_u64()));
            }
            groups.push(of_kind);
        }
        let slots = comp.slots();
        let copies = cfg.mode == RunMode::SacMoreData;
        let tasks: Vec<EvalTask> = slots
            .iter()
            .map(|slot| {
                let (blob, noise_seed, pair_env_seed) = &groups[slot.kind as usize][slot.group];
                // Without a shared episode seed, the `-eps` half of a pair draws its own.
                let own = !cfg.shared_episode_seed && slot.sign < 0.0;
                let episode = Episode {
                    noise_seed: *noise_seed,
                    sign: slot.sign,
                    lambda: if copies { 0.0 } else { lambda },
                    mode: if copies { Mode::Stochastic } else { Mode::Deterministic },
                    env_seed: if own { self.env_rng.next_u64() } else { *pair_env_seed },
                    record,
                };
                EvalTask { blob: blob.clone(), episode }
            })
            .collect();
        let held: Vec<usize> = match (cfg.cem_rl_steps, &self.sac) {
            (1.., Some(_)) => (comp.rl..tasks.len()).filter(|&i| slots[i].sign > 0.0).collect(),
            _ => Vec::new(),
        };
        let rest = (comp.rl..tasks.len()).filter(|i| !held.contains(i)).map(|i| tasks[i].clone()).collect();
        let rest = self.evaluator.submit(rest)?;
        Ok(Composed { comp, slots, tasks, rest, held, streams_before })
    }
}

/// A generation composed ahead: its tasks (the RL ones still without the actor), the batch of
/// its ES and crossover tasks but those held back for CEM-RL's actor steps (`held`, task
/// indices), and the random streams as they were before it was composed.
pub(super) struct Composed {
    pub(super) comp: Composition,
    pub(super) slots: Vec<Slot>,
    pub(super) tasks: Vec<EvalTask>,
    pub(super) rest: Batch,
    pub(super) held: Vec<usize>,
    pub(super) streams_before: [NoiseRng; 3],
}
