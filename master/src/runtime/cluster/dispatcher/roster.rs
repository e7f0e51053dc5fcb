//! The workers a dispatcher may hand tasks to, and what it holds against each: the worker set
//! as liveliness tokens announce it (a second token of a known worker keeps its tasks and never
//! raises its slots), the tasks each runs with their deadlines, refusals and time-outs in a row,
//! agreements with other workers' results, and who is set aside and why. It also picks the
//! worker for a task.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::sync::Arc;
use std::time::Instant;

use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::keys::WorkerAd;
use tracing::{debug, info, warn};
use zenoh::sample::SampleKind;

use super::super::{MAX_STRIKES_IN_ROW, MAX_TIMEOUTS_IN_ROW, Shared};

/// A worker the dispatcher may hand tasks to.
pub(super) struct Worker {
    /// Its live liveliness tokens, each with the slots it claims. A worker normally has one; a
    /// second one (a restart racing its old session, or a client copying the name) adds nothing.
    tokens: BTreeMap<String, usize>,
    /// Tasks it runs now, with their deadlines.
    pub(super) running: BTreeMap<u64, Instant>,
    /// Refusals and invalid answers in a row (a result resets it).
    pub(super) strikes_in_row: u32,
    /// Tasks in a row whose deadline passed while it ran them (a result resets it).
    pub(super) timeouts_in_row: u32,
    /// Why it is set aside (kept out of dispatch until it rejoins), if it is.
    pub(super) excluded: Option<String>,
    /// Times its result agreed with another worker's (see [`super::super::verify::VOUCH_AFTER`]).
    pub(super) agreed: u32,
}

impl Worker {
    /// Rollout slots: the fewest any of its tokens claims, so that a copied token never raises them.
    fn slots(&self) -> usize {
        self.tokens.values().copied().min().unwrap_or(0)
    }

    /// Slots it does not use now.
    pub(super) fn free(&self) -> usize {
        self.slots().saturating_sub(self.running.len())
    }
}

/// What a liveliness sample changed.
pub(super) enum Change {
    /// Nothing the dispatcher acts on.
    None,
    /// A new worker joined.
    Joined,
    /// A worker left, with the tasks it ran.
    Left { worker: String, running: Vec<u64> },
}

/// The worker set.
pub(super) struct Roster {
    shared: Arc<Shared>,
    env_set: u64,
    workers: BTreeMap<String, Worker>,
    /// Tokens of workers that cannot serve this run (another version or environment set), logged once.
    ignored: HashSet<String>,
}

impl std::ops::Index<&str> for Roster {
    type Output = Worker;
    fn index(&self, worker: &str) -> &Worker {
        &self.workers[worker]
    }
}

impl Roster {
    /// No worker yet; the slot count goes to `shared`, workers must speak environment set `env_set`.
    pub(super) fn new(shared: Arc<Shared>, env_set: u64) -> Self {
        Roster { shared, env_set, workers: BTreeMap::new(), ignored: HashSet::new() }
    }

    /// The worker named `worker`, if it is here.
    pub(super) fn get(&self, worker: &str) -> Option<&Worker> {
        self.workers.get(worker)
    }

    /// The worker named `worker`, mutably.
    pub(super) fn get_mut(&mut self, worker: &str) -> Option<&mut Worker> {
        self.workers.get_mut(worker)
    }

    /// Every worker, by name.
    pub(super) fn iter(&self) -> impl Iterator<Item = (&String, &Worker)> {
        self.workers.iter()
    }

    /// How many workers are here.
    pub(super) fn len(&self) -> usize {
        self.workers.len()
    }

    /// The earliest deadline of a running task.
    pub(super) fn next_deadline(&self) -> Option<Instant> {
        self.workers.values().flat_map(|w| w.running.values()).min().copied()
    }

    /// Whether any worker runs `task`.
    pub(super) fn runs(&self, task: u64) -> bool {
        self.workers.values().any(|w| w.running.contains_key(&task))
    }

    /// Whether a worker not set aside has a free slot.
    pub(super) fn any_free(&self) -> bool {
        self.workers.values().any(|w| w.excluded.is_none() && w.free() > 0)
    }

    /// Whether any worker is not set aside.
    pub(super) fn any_usable(&self) -> bool {
        self.workers.values().any(|w| w.excluded.is_none())
    }

    /// `worker` no longer runs `task`.
    pub(super) fn stop_running(&mut self, worker: &str, task: u64) {
        if let Some(w) = self.workers.get_mut(worker) {
            w.running.remove(&task);
        }
    }

    /// No worker runs `task` any longer.
    pub(super) fn forget_task(&mut self, task: u64) {
        self.workers.values_mut().for_each(|w| {
            w.running.remove(&task);
        });
    }

    /// The (worker, task) pairs whose deadline has passed at `now`.
    pub(super) fn late(&self, now: Instant) -> Vec<(String, u64)> {
        self.workers
            .iter()
            .flat_map(|(w, s)| s.running.iter().filter(|(_, d)| **d <= now).map(move |(t, _)| (w.clone(), *t)))
            .collect()
    }

    fn update_slots(&self) {
        *self.shared.slots.lock().unwrap() =
            self.workers.values().filter(|w| w.excluded.is_none()).map(Worker::slots).sum();
    }

    /// Sets `worker` aside for `why` (once), until it rejoins.
    pub(super) fn set_aside(&mut self, worker: &str, why: String) {
        let Some(w) = self.workers.get_mut(worker) else { return };
        if w.excluded.is_none() {
            warn!(%worker, "no longer using this worker: {why}; it is used again once it restarts");
            w.excluded = Some(why);
            self.update_slots();
        }
    }

    /// `worker` refused a task it ran or answered it with an invalid result (`what`); after
    /// [`MAX_STRIKES_IN_ROW`] in a row it is set aside.
    pub(super) fn strike(&mut self, worker: &str, what: String) {
        let Some(w) = self.workers.get_mut(worker) else { return };
        w.strikes_in_row += 1;
        if w.strikes_in_row >= MAX_STRIKES_IN_ROW {
            let why = format!("{MAX_STRIKES_IN_ROW} refusals or invalid results in a row (the last: {what})");
            self.set_aside(worker, why);
        }
    }

    /// A task's deadline passed on `worker`; after [`MAX_TIMEOUTS_IN_ROW`] in a row it is set aside.
    pub(super) fn timed_out(&mut self, worker: &str) {
        let Some(w) = self.workers.get_mut(worker) else { return };
        w.timeouts_in_row += 1;
        if w.timeouts_in_row >= MAX_TIMEOUTS_IN_ROW {
            self.set_aside(worker, format!("{MAX_TIMEOUTS_IN_ROW} of its tasks in a row timed out"));
        }
    }

    /// Each of `workers` had a result agree with another worker's.
    pub(super) fn agreed(&mut self, workers: &[&String]) {
        for name in workers {
            if let Some(w) = self.workers.get_mut(*name) {
                w.agreed += 1;
            }
        }
    }

    /// The worker with the most free slots that may run `task` now: one not in `never` (whose
    /// answer awaits another's), not running it, and not in `tried` (timed out or failed on it),
    /// or, when no such worker is usable at all, any with a free slot. `None`: wait.
    pub(super) fn choose(&self, task: u64, never: &[&str], tried: &[&BTreeSet<String>]) -> Option<String> {
        let usable = |(name, w): (&String, &Worker)| {
            w.excluded.is_none() && !w.running.contains_key(&task) && !never.contains(&name.as_str())
        };
        let was_tried = |name: &String| tried.iter().any(|t| t.contains(name));
        let best = |fresh: bool| {
            self.workers
                .iter()
                .filter(|&(name, w)| usable((name, w)) && w.free() > 0 && (!fresh || !was_tried(name)))
                .max_by_key(|(name, w)| (w.free(), std::cmp::Reverse((*name).clone())))
                .map(|(name, _)| name.clone())
        };
        let others_usable = self.workers.iter().any(|(name, w)| usable((name, w)) && !was_tried(name));
        best(true).or_else(|| if others_usable { None } else { best(false) })
    }

    /// Follows one liveliness sample of `key`.
    pub(super) fn on_liveliness(&mut self, kind: SampleKind, key: &str) -> Change {
        let Some(ad) = WorkerAd::parse(key) else {
            if self.ignored.insert(key.to_string()) {
                warn!(key, "ignoring a liveliness token that is not a worker's");
            }
            return Change::None;
        };
        match kind {
            SampleKind::Put => self.on_token(key, ad),
            SampleKind::Delete => {
                let Some(w) = self.workers.get_mut(&ad.worker) else { return Change::None };
                w.tokens.remove(key);
                if !w.tokens.is_empty() {
                    self.update_slots();
                    return Change::None;
                }
                let w = self.workers.remove(&ad.worker).expect("looked up above");
                self.update_slots();
                Change::Left { worker: ad.worker, running: w.running.keys().copied().collect() }
            }
        }
    }

    /// A token `key` announcing `ad`.
    fn on_token(&mut self, key: &str, ad: WorkerAd) -> Change {
        if ad.version != PROTOCOL_VERSION || ad.env_set != self.env_set {
            if self.ignored.insert(key.to_string()) {
                warn!(
                    worker = %ad.worker,
                    "ignoring worker: it speaks protocol v{} with environment set {:016x}, this learner v{PROTOCOL_VERSION} with {:016x}; run learner and workers of the same release",
                    ad.version,
                    ad.env_set,
                    self.env_set
                );
            }
            return Change::None;
        }
        if let Some(w) = self.workers.get_mut(&ad.worker) {
            // A second token of a known worker keeps its tasks and never adds slots.
            w.tokens.insert(key.to_string(), ad.slots);
            debug!(worker = %ad.worker, tokens = w.tokens.len(), "another token of a known worker");
            self.update_slots();
            return Change::None;
        }
        let w = Worker {
            tokens: BTreeMap::from([(key.to_string(), ad.slots)]),
            running: BTreeMap::new(),
            strikes_in_row: 0,
            timeouts_in_row: 0,
            excluded: None,
            agreed: 0,
        };
        self.workers.insert(ad.worker.clone(), w);
        self.update_slots();
        info!(worker = %ad.worker, slots = ad.slots, workers = self.workers.len(), "worker joined");
        Change::Joined
    }
}
