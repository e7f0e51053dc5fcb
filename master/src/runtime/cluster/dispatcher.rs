//! The dispatcher thread of the Zenoh evaluator: it hands tasks to free worker slots, follows
//! the worker set (liveliness), re-issues a task whose worker vanished, timed out or refused it,
//! checks every result and counts each once, and delivers a batch when its last result is in.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet, VecDeque};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::codec::CodecError;
use aerl_proto::keys::{self, WorkerAd};
use aerl_proto::messages::{self, Outcome, TaskResult, TaskSpec, WireError};
use aerl_worker::{Rollout, envs::env_set_id};
use tracing::{debug, info, warn};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::runtime::evaluator::WireCounters;

use super::{Event, MAX_REFUSALS_IN_ROW, MAX_TRIES, Shared};

/// A worker the dispatcher may hand tasks to.
struct Worker {
    slots: usize,
    /// Tasks it runs now, with their deadlines.
    running: BTreeMap<u64, Instant>,
    refusals_in_row: u32,
    /// Set after too many refusals: kept out of dispatch until it rejoins.
    excluded: bool,
}

/// A task not yet answered.
struct Pending {
    spec: TaskSpec,
    bytes: Vec<u8>,
    batch: u64,
    index: usize,
    /// Workers it was sent to (a result from anyone else is not accepted).
    sent_to: BTreeSet<String>,
    queued: bool,
    tries: u32,
}

/// A batch being collected.
struct BatchState {
    results: Vec<Option<Rollout>>,
    left: usize,
    done: Sender<anyhow::Result<Vec<Rollout>>>,
}

/// The dispatcher thread's state.
pub(super) struct Dispatcher {
    session: Session,
    run: String,
    shared: Arc<Shared>,
    env_set: u64,
    task_timeout: Duration,
    workers: BTreeMap<String, Worker>,
    /// Tokens of workers that cannot serve this run (another version or environment set), logged once.
    ignored: HashSet<String>,
    tasks: HashMap<u64, Pending>,
    queue: VecDeque<u64>,
    batches: HashMap<u64, BatchState>,
    /// Every task id below this was submitted (so an unknown id below it is a finished task).
    finished_below: u64,
    /// Since when tasks wait with no usable worker, and whether that was said.
    idle_since: Option<Instant>,
    said_waiting: bool,
}

impl Dispatcher {
    /// The dispatcher of `run` on `session`: no worker yet, nothing to do.
    pub(super) fn new(session: Session, run: String, shared: Arc<Shared>, task_timeout: Duration) -> Self {
        Dispatcher {
            session,
            run,
            shared,
            env_set: env_set_id(),
            task_timeout,
            workers: BTreeMap::new(),
            ignored: HashSet::new(),
            tasks: HashMap::new(),
            queue: VecDeque::new(),
            batches: HashMap::new(),
            finished_below: 0,
            idle_since: None,
            said_waiting: false,
        }
    }

    pub(super) fn run(mut self, events: Receiver<Event>) {
        loop {
            let now = Instant::now();
            let next_deadline = self.workers.values().flat_map(|w| w.running.values()).min().copied();
            let wait = next_deadline
                .map_or(Duration::from_secs(1), |d| d.saturating_duration_since(now))
                .min(Duration::from_secs(1));
            match events.recv_timeout(wait) {
                Ok(Event::Stop) | Err(RecvTimeoutError::Disconnected) => return,
                Ok(Event::Liveliness(kind, key)) => self.on_liveliness(kind, &key),
                Ok(Event::Result(key, bytes)) => self.on_result(&key, &bytes),
                Ok(Event::Submit { batch, specs, done }) => self.on_submit(batch, specs, done),
                Ok(Event::Cancel(batch)) => self.on_cancel(batch),
                Err(RecvTimeoutError::Timeout) => {}
            }
            self.expire(Instant::now());
            self.dispatch();
        }
    }

    fn count(&self, f: impl FnOnce(&mut WireCounters)) {
        f(&mut self.shared.counters.lock().unwrap());
    }

    fn update_slots(&self) {
        *self.shared.slots.lock().unwrap() = self.workers.values().filter(|w| !w.excluded).map(|w| w.slots).sum();
    }

    fn on_liveliness(&mut self, kind: SampleKind, key: &str) {
        let Some(ad) = WorkerAd::parse(key) else {
            if self.ignored.insert(key.to_string()) {
                warn!(key, "ignoring a liveliness token that is not a worker's");
            }
            return;
        };
        match kind {
            SampleKind::Put => {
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
                    return;
                }
                self.workers.insert(
                    ad.worker.clone(),
                    Worker { slots: ad.slots, running: BTreeMap::new(), refusals_in_row: 0, excluded: false },
                );
                self.update_slots();
                info!(worker = %ad.worker, slots = ad.slots, workers = self.workers.len(), "worker joined");
                self.said_waiting = false;
                self.idle_since = None;
            }
            SampleKind::Delete => {
                let Some(w) = self.workers.remove(&ad.worker) else { return };
                self.update_slots();
                let lost: Vec<u64> = w.running.keys().copied().collect();
                let mut reissued = 0;
                for t in lost.iter().rev() {
                    if self.release(*t, &ad.worker) {
                        reissued += 1;
                    }
                }
                self.count(|c| c.reissued += reissued);
                info!(worker = %ad.worker, reissued, workers = self.workers.len(), "worker left");
            }
        }
    }

    /// `worker` no longer runs `task`; if nobody else does, the task goes back to the front of
    /// the queue. Returns whether it was re-queued.
    fn release(&mut self, task: u64, worker: &str) -> bool {
        if let Some(w) = self.workers.get_mut(worker) {
            w.running.remove(&task);
        }
        let Some(p) = self.tasks.get_mut(&task) else { return false };
        let still_running = self.workers.values().any(|w| w.running.contains_key(&task));
        if still_running || p.queued {
            return false;
        }
        p.queued = true;
        self.queue.push_front(task);
        true
    }

    fn on_submit(&mut self, batch: u64, specs: Vec<TaskSpec>, done: Sender<anyhow::Result<Vec<Rollout>>>) {
        if specs.is_empty() {
            let _ = done.send(Ok(Vec::new()));
            return;
        }
        let n = specs.len();
        for (index, spec) in specs.into_iter().enumerate() {
            let bytes = match messages::encode(&self.run, &spec) {
                Ok(b) => b,
                Err(e) => {
                    let _ = done.send(Err(anyhow::anyhow!("cannot encode task {}: {e}", spec.id)));
                    return;
                }
            };
            self.finished_below = self.finished_below.max(spec.id + 1);
            self.queue.push_back(spec.id);
            self.tasks.insert(
                spec.id,
                Pending { spec, bytes, batch, index, sent_to: BTreeSet::new(), queued: true, tries: 0 },
            );
        }
        self.batches.insert(batch, BatchState { results: vec![None; n], left: n, done });
    }

    /// Forgets the tasks of `batch` (their late results count as duplicates).
    fn on_cancel(&mut self, batch: u64) {
        let ids: Vec<u64> = self.tasks.iter().filter(|(_, p)| p.batch == batch).map(|(&id, _)| id).collect();
        for id in ids {
            let p = self.tasks.remove(&id).unwrap();
            self.release_blobs(&p.spec);
            for w in self.workers.values_mut() {
                w.running.remove(&id);
            }
        }
        self.batches.remove(&batch);
    }

    fn on_result(&mut self, key: &str, bytes: &[u8]) {
        self.count(|c| c.bytes_in += bytes.len() as u64);
        let worker = key.rsplit('/').next().unwrap_or_default().to_string();
        let result: TaskResult = match messages::decode(bytes, messages::MAX_RESULT_BYTES, Some(&self.run)) {
            Ok((_, r)) => r,
            Err(e) => {
                self.count(|c| match e {
                    WireError::Codec(CodecError::TooLarge { .. }) => c.rejected_oversized += 1,
                    WireError::Version { .. } => c.rejected_version += 1,
                    WireError::OtherRun { .. } => c.rejected_run += 1,
                    WireError::Codec(_) | WireError::Invalid(_) => c.rejected_malformed += 1,
                });
                warn!(key, "rejected a result message: {e}");
                return;
            }
        };
        let id = result.task;
        let Some(p) = self.tasks.get(&id) else {
            if let Some(w) = self.workers.get_mut(&worker) {
                w.running.remove(&id);
            }
            if id < self.finished_below {
                self.count(|c| c.duplicates += 1);
                debug!(task = id, %worker, "ignoring a result for a task already counted");
            } else {
                self.count(|c| c.rejected_unknown_task += 1);
                warn!(task = id, %worker, "rejected a result for a task this run never issued");
            }
            return;
        };
        if !p.sent_to.contains(&worker) {
            self.count(|c| c.rejected_unknown_task += 1);
            warn!(task = id, %worker, "rejected a result for task {id} from a worker it was never sent to");
            return;
        }
        if let Err(e) = result.outcome.check(&p.spec) {
            self.count(|c| c.rejected_invalid += 1);
            warn!(task = id, %worker, "rejected an invalid result: {e}");
            // Not a try that counts towards failing the batch (anyone on the router can send
            // this); the task goes out again.
            if self.release(id, &worker) {
                self.count(|c| c.reissued += 1);
            }
            return;
        }
        match result.outcome {
            Outcome::Refused { reason } => {
                warn!(task = id, %worker, "worker refused the task: {reason}");
                if let Some(w) = self.workers.get_mut(&worker) {
                    w.refusals_in_row += 1;
                    if w.refusals_in_row >= MAX_REFUSALS_IN_ROW && !w.excluded {
                        w.excluded = true;
                        warn!(%worker, "no longer using this worker: it refused {MAX_REFUSALS_IN_ROW} tasks in a row");
                        self.update_slots();
                    }
                }
                self.failed(id, &worker, format!("refused by worker {worker}: {reason}"));
            }
            Outcome::Done { fitness, steps, terminated, transitions, seconds } => {
                self.count(|c| c.worker_busy_s += seconds as f64);
                if let Some(w) = self.workers.get_mut(&worker) {
                    w.refusals_in_row = 0;
                }
                let p = self.tasks.remove(&id).expect("looked up above");
                // Another worker may still run a re-issued copy: its slot frees on its answer.
                if let Some(w) = self.workers.get_mut(&worker) {
                    w.running.remove(&id);
                }
                self.release_blobs(&p.spec);
                let Some(b) = self.batches.get_mut(&p.batch) else { return };
                b.results[p.index] = Some(Rollout { fitness, steps, terminated, transitions });
                b.left -= 1;
                if b.left == 0 {
                    let b = self.batches.remove(&p.batch).unwrap();
                    let _ = b.done.send(Ok(b.results.into_iter().map(|r| r.expect("every result is in")).collect()));
                }
            }
        }
    }

    /// One try of `task` on `worker` failed: try it again elsewhere, or fail its batch.
    fn failed(&mut self, task: u64, worker: &str, why: String) {
        let Some(p) = self.tasks.get_mut(&task) else { return };
        p.tries += 1;
        if p.tries < MAX_TRIES {
            if self.release(task, worker) {
                self.count(|c| c.reissued += 1);
            }
            return;
        }
        let batch = p.batch;
        let msg = format!("task {task} failed {MAX_TRIES} times; last: {why}");
        let ids: Vec<u64> = self.tasks.iter().filter(|(_, p)| p.batch == batch).map(|(&id, _)| id).collect();
        for id in ids {
            let p = self.tasks.remove(&id).unwrap();
            self.release_blobs(&p.spec);
        }
        for w in self.workers.values_mut() {
            w.running.remove(&task);
        }
        if let Some(b) = self.batches.remove(&batch) {
            let _ = b.done.send(Err(anyhow::anyhow!(msg)));
        }
    }

    /// The task `spec` no longer reads its blobs.
    fn release_blobs(&self, spec: &TaskSpec) {
        let mut blobs = self.shared.blobs.lock().unwrap();
        spec.base.blobs().for_each(|&id| blobs.release(id));
    }

    /// Tasks past their deadline go to another worker (the late answer, if any, still counts
    /// once).
    fn expire(&mut self, now: Instant) {
        let late: Vec<(String, u64)> = self
            .workers
            .iter()
            .flat_map(|(w, s)| s.running.iter().filter(|(_, d)| **d <= now).map(move |(t, _)| (w.clone(), *t)))
            .collect();
        for (w, t) in late {
            if self.release(t, &w) {
                self.count(|c| c.reissued += 1);
                warn!(task = t, worker = %w, "task timed out after {:?}; re-issuing it", self.task_timeout);
            }
        }
    }

    /// Hands queued tasks to the workers with the most free slots.
    fn dispatch(&mut self) {
        while let Some(&id) = self.queue.front() {
            let Some(p) = self.tasks.get(&id) else {
                self.queue.pop_front();
                continue;
            };
            let choice = self
                .workers
                .iter()
                .filter(|(_, w)| !w.excluded && w.running.len() < w.slots && !w.running.contains_key(&id))
                .max_by_key(|(name, w)| (w.slots - w.running.len(), std::cmp::Reverse((*name).clone())))
                .map(|(name, _)| name.clone());
            let Some(worker) = choice else {
                // Said once per spell without workers, after a grace period for workers starting up.
                if self.workers.values().all(|w| w.excluded) {
                    let since = *self.idle_since.get_or_insert_with(Instant::now);
                    if !self.said_waiting && since.elapsed() > Duration::from_secs(3) {
                        warn!("no workers: waiting for one to join (start one with `aerl-worker --connect ENDPOINT`)");
                        self.said_waiting = true;
                    }
                }
                return;
            };
            self.idle_since = None;
            // Block, not zenoh's default Drop, which may lose a message under load: a lost task
            // stalls until `task_timeout_s`. A worker is sent no more tasks than its free slots,
            // so its queue never fills with them.
            let put = self
                .session
                .put(keys::task(&self.run, &worker), p.bytes.clone())
                .congestion_control(CongestionControl::Block);
            if let Err(e) = put.wait() {
                warn!(task = id, %worker, "cannot send the task: {e}");
                return;
            }
            let len = p.bytes.len() as u64;
            self.count(|c| c.bytes_out += len);
            let p = self.tasks.get_mut(&id).unwrap();
            p.queued = false;
            p.sent_to.insert(worker.clone());
            self.queue.pop_front();
            self.workers.get_mut(&worker).unwrap().running.insert(id, Instant::now() + self.task_timeout);
        }
    }
}
