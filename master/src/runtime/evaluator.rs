//! Where rollouts run, behind one trait so that the algorithm does not know how: batches are
//! submitted, then collected, so that an evaluator with its own workers (the Zenoh one in
//! [`crate::runtime::cluster`]) runs them while the learner trains SAC. The in-process evaluator here
//! runs worker rollouts on this process's threads when a batch is collected.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use aerl_proto::layout::PolicyLayout;
use aerl_worker::{Env, Roller, Rollout, RolloutRequest, Task};
use serde::Serialize;

/// One rollout to run: the base blob (shared between the tasks that use it), the mutation
/// `(noise seed, sign, lambda)`, the mode and the episode seed.
pub type EvalTask = RolloutRequest<Arc<[f32]>>;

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
    /// unknown task, invalid content (NaN/inf, wrong shapes).
    pub rejected_malformed: u64,
    pub rejected_oversized: u64,
    pub rejected_version: u64,
    pub rejected_run: u64,
    pub rejected_unknown_task: u64,
    pub rejected_invalid: u64,
}

/// Runs batches of rollouts.
pub trait Evaluator {
    /// Starts running `tasks` (as far as the evaluator can start them now).
    fn submit(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Batch>;
    /// Waits for every result of `batch`; they come back in task order, whatever order they ran in.
    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>>;
    /// Rollout slots available now.
    fn slots(&self) -> usize;
    /// The wire counters so far.
    fn counters(&self) -> WireCounters {
        WireCounters::default()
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
    /// `threads` rollers of `task` running policies of `layout` (0 threads = one per core).
    pub fn new(task: Task, layout: PolicyLayout, assets: &Path, threads: usize) -> anyhow::Result<Self> {
        let threads = if threads == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { threads };
        let rollers = (0..threads).map(|_| Ok(Roller::new(Env::new(task, assets)?, layout))).collect::<anyhow::Result<_>>()?;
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
        let tasks = self.batches.remove(&batch.0).ok_or_else(|| anyhow::anyhow!("batch {} was never submitted", batch.0))?;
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
