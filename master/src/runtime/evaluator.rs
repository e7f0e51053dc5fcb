//! Where rollouts run, behind one trait so that the algorithm does not know how: batches are
//! submitted, then collected, so that an evaluator with its own workers (the Zenoh one in
//! [`crate::runtime::cluster`]) runs them while the learner trains SAC. The in-process evaluator here
//! runs worker rollouts on this process's threads when a batch is collected.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_proto::recipe::Recipe;
use aerl_proto::rollout::Rollout;
use aerl_proto::rollout::RolloutRequest;
use aerl_worker::{Env, EnvId, Roller};
use serde::Serialize;

/// One rollout to run: the base (shared between the tasks that use it), the mutation
/// `(noise seed, sign, lambda)`, the mode and the episode seed.
pub type EvalTask = RolloutRequest<Base>;

/// A task's base parameters: their values (what rollers on this process run, and where the
/// learner's exact parameters of the individual start), and the recipe over published blobs
/// that a remote worker builds the same bits from.
#[derive(Clone, Debug)]
pub struct Base {
    pub values: Arc<[f32]>,
    pub recipe: Arc<Recipe<Arc<[f32]>>>,
}

impl Base {
    /// The crossover child of `elite` and `mean` with the mask of `mask_seed`, made from their
    /// values (what [`Recipe::build`] of its recipe makes too, bit for bit).
    pub fn crossover(elite: &Base, mean: &Base, mask_seed: u64, layout: &PolicyLayout) -> Self {
        let n = layout.individual_len();
        let mut child = vec![0f32; n];
        aerl_proto::recipe::crossover(layout, &elite[..n], &mean[..n], &mut NoiseRng::new(mask_seed), &mut child);
        let recipe = Recipe::crossover((*elite.recipe).clone(), (*mean.recipe).clone(), mask_seed);
        Base { values: child.into(), recipe: Arc::new(recipe) }
    }

    /// Values `base + scale * eps(noise_seed)` already computed: the recipe says so, unless it
    /// would be longer than `max_steps` (then the values go out as a blob of their own).
    pub fn mutated(&self, noise_seed: u64, scale: f32, values: Vec<f32>, max_steps: usize) -> Self {
        let values: Arc<[f32]> = values.into();
        let recipe = (*self.recipe).clone().mutated(noise_seed, scale);
        if recipe.steps.len() > max_steps {
            return Base::from(values);
        }
        Base { values, recipe: Arc::new(recipe) }
    }
}

impl From<Arc<[f32]>> for Base {
    /// A blob as it is.
    fn from(values: Arc<[f32]>) -> Self {
        Base { recipe: Arc::new(Recipe::blob(values.clone())), values }
    }
}

impl From<Vec<f32>> for Base {
    /// A blob of these values.
    fn from(values: Vec<f32>) -> Self {
        Base::from(Arc::<[f32]>::from(values))
    }
}

impl From<&[f32]> for Base {
    /// A blob of a copy of these values.
    fn from(values: &[f32]) -> Self {
        Base::from(Arc::<[f32]>::from(values))
    }
}

impl std::ops::Deref for Base {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.values
    }
}

impl AsRef<[f32]> for Base {
    fn as_ref(&self) -> &[f32] {
        &self.values
    }
}

/// A submitted batch, redeemed by [`Evaluator::collect`].
#[derive(Debug, PartialEq, Eq, Hash)]
pub struct Batch(pub u64);

/// What an evaluator counts on the wire, cumulative over the run (all zero in-process).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct WireCounters {
    /// Task and blob bytes the learner sent.
    pub bytes_out: u64,
    /// Result bytes the learner received (accepted or not).
    pub bytes_in: u64,
    /// Tasks handed out again because their worker vanished, timed out or refused them.
    pub reissued: u64,
    /// Results that came again for a task already counted.
    pub duplicates: u64,
    /// Seconds workers spent on the tasks they answered (utilisation = its growth over
    /// slots x wall time).
    pub worker_busy_s: f64,
    /// Messages rejected: malformed, oversized, another protocol version, another run, an
    /// unknown task (never issued, or a refusal from a worker not running it), invalid content
    /// (NaN/inf, wrong shapes).
    pub rejected_malformed: u64,
    pub rejected_oversized: u64,
    pub rejected_version: u64,
    pub rejected_run: u64,
    pub rejected_unknown_task: u64,
    pub rejected_invalid: u64,
    /// Results dropped unread because the learner's inbox was full (a flood).
    pub dropped_inbox: u64,
    /// Episodes run again on another worker to verify a result (`verify_fraction`).
    pub verified: u64,
    /// Workers caught giving a result that two others contradict.
    pub workers_caught: u64,
}

/// Runs batches of rollouts.
pub trait Evaluator {
    /// Starts running `tasks` (as far as the evaluator can start them now).
    fn submit(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Batch>;
    /// Waits for every result of `batch`; they come back in task order, whatever order they ran in.
    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>>;
    /// Waits for every result of each of `batches`, in their order, and has none of them
    /// delivered before all are complete (on a cluster, where a result found wrong in one of
    /// them makes its worker's results in all of them be recomputed first).
    fn collect_all(&mut self, batches: Vec<Batch>) -> anyhow::Result<Vec<Vec<Rollout>>> {
        batches.into_iter().map(|b| self.collect(b)).collect()
    }
    /// Rollout slots available now.
    fn slots(&self) -> usize;
    /// The wire counters so far.
    fn counters(&self) -> WireCounters {
        WireCounters::default()
    }
    /// Workers caught giving wrong results so far, by name (none in-process).
    fn caught(&self) -> Vec<String> {
        Vec::new()
    }
    /// Submits and collects one batch.
    fn evaluate(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Vec<Rollout>> {
        let b = self.submit(tasks)?;
        self.collect(b)
    }
}

/// Worker rollouts on this process's threads, one [`Roller`] per thread; a batch runs when it is
/// collected.
pub struct InProcess {
    rollers: Vec<Roller>,
    batches: HashMap<u64, Vec<EvalTask>>,
    next: u64,
}

impl InProcess {
    /// `threads` rollers of `env` running policies of `layout` (0 threads = one per core).
    pub fn new(env: EnvId, layout: PolicyLayout, assets: &Path, threads: usize) -> anyhow::Result<Self> {
        let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
        let rollers =
            (0..threads).map(|_| Ok(Roller::new(Env::new(env, assets)?, layout))).collect::<anyhow::Result<_>>()?;
        Ok(InProcess { rollers, batches: HashMap::new(), next: 0 })
    }
}

impl Evaluator for InProcess {
    fn submit(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Batch> {
        self.next += 1;
        self.batches.insert(self.next, tasks);
        Ok(Batch(self.next))
    }

    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>> {
        let tasks =
            self.batches.remove(&batch.0).ok_or_else(|| anyhow::anyhow!("batch {} was never submitted", batch.0))?;
        let next = AtomicUsize::new(0);
        let tasks = &tasks;
        let mut done: Vec<(usize, anyhow::Result<Rollout>)> = std::thread::scope(|s| {
            let handles: Vec<_> = self
                .rollers
                .iter_mut()
                .map(|roller| {
                    let next = &next;
                    s.spawn(move || {
                        let mut out = Vec::new();
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
                            let Some(t) = tasks.get(i) else { break out };
                            out.push((i, roller.run(t).map_err(anyhow::Error::from)));
                        }
                    })
                })
                .collect();
            handles.into_iter().flat_map(|h| h.join().expect("rollout thread panicked")).collect()
        });
        done.sort_by_key(|(i, _)| *i);
        done.into_iter().map(|(i, r)| r.map_err(|e| e.context(format!("rollout task {i}")))).collect()
    }

    fn slots(&self) -> usize {
        self.rollers.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aerl_proto::recipe::MAX_RECIPE_STEPS;

    /// Crossover children of crossover children: the recipe grows by three steps a generation
    /// until the elite would make its child's recipe too long; then the elite goes out as a blob,
    /// and every recipe on the way builds the values it stands for.
    #[test]
    fn an_elite_whose_recipe_would_grow_too_long_goes_out_as_a_blob() {
        let layout = PolicyLayout { obs_dim: 3, act_dim: 2, hidden: [8, 8] };
        let n = layout.individual_len();
        let mut mean = vec![0f32; n];
        aerl_proto::noise::fill_standard_normal(1, &mut mean);
        let mean = Base::from(mean);
        let mut elite = mean.clone();
        let mut lengths = Vec::new();
        for g in 0..8u64 {
            let child = Base::crossover(&elite, &mean, 100 + g, &layout);
            assert!(child.recipe.steps.len() <= MAX_RECIPE_STEPS);
            assert_eq!(
                child.recipe.build(&layout).unwrap()[..],
                child.values[..],
                "generation {g}: the child's recipe"
            );
            let mut exact = vec![0f32; n];
            aerl_proto::noise::perturb(&child, 200 + g, 0.05, &mut exact);
            elite = child.mutated(200 + g, 0.05, exact, MAX_RECIPE_STEPS - 2);
            assert_eq!(
                elite.recipe.build(&layout).unwrap()[..],
                elite.values[..],
                "generation {g}: the elite's recipe"
            );
            lengths.push(elite.recipe.steps.len());
        }
        // 1 + 2 + 1 steps, then 3 more a generation, back to a blob beyond 14.
        assert_eq!(lengths, vec![4, 7, 10, 13, 1, 4, 7, 10]);
    }
}
