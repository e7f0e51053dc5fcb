//! The dispatcher thread of the Zenoh evaluator: it hands tasks to free worker slots, follows
//! the worker set (liveliness), re-issues a task whose worker vanished, timed out or refused it,
//! checks every result and counts each once, and delivers a batch when its last result is in.
//!
//! No single client can stall or kill a run through it: a refusal or an invalid answer counts
//! only from the worker the task is running on, once per dispatch, and a batch fails only when
//! [`MAX_TRIES`] distinct workers refused one of its tasks; a task that timed out goes to another
//! worker where one has a free slot; a worker that keeps refusing, answering invalid results or
//! timing out is set aside, with a log line that says why; a second token for a known worker
//! keeps its running tasks and never raises its slots.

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

use super::{Event, MAX_STRIKES_IN_ROW, MAX_TIMEOUTS_IN_ROW, MAX_TRIES, Shared};

/// One of the rejection counters.
type Counter = fn(&mut WireCounters) -> &mut u64;

/// A worker the dispatcher may hand tasks to.
struct Worker {
    /// Its live liveliness tokens, each with the slots it claims. A worker normally has one; a
    /// second one (a restart racing its old session, or a client copying the name) adds nothing.
    tokens: BTreeMap<String, usize>,
    /// Tasks it runs now, with their deadlines.
    running: BTreeMap<u64, Instant>,
    /// Refusals and invalid answers in a row (a result resets it).
    strikes_in_row: u32,
    /// Tasks in a row whose deadline passed while it ran them (a result resets it).
    timeouts_in_row: u32,
    /// Why it is set aside (kept out of dispatch until it rejoins), if it is.
    excluded: Option<String>,
}

impl Worker {
    /// Rollout slots: the fewest any of its tokens claims, so that a copied token never raises them.
    fn slots(&self) -> usize {
        self.tokens.values().copied().min().unwrap_or(0)
    }

    fn free(&self) -> usize {
        self.slots().saturating_sub(self.running.len())
    }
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
    /// Distinct workers that refused it or answered it with an invalid result.
    refused_by: BTreeSet<String>,
    /// Workers on which its deadline passed: it goes elsewhere while another worker has a free slot.
    timed_out_on: BTreeSet<String>,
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
                Ok(Event::Result(key, bytes, cost)) => {
                    self.shared.inbox_bytes.fetch_sub(cost, std::sync::atomic::Ordering::AcqRel);
                    self.on_result(&key, &bytes)
                }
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

    /// Counts one rejected message on `counter`; returns the count where the message is to be
    /// logged: the 1st, 2nd, 4th, 8th, ... of its kind, so that a client flooding the learner
    /// with bad messages cannot flood its log (the metrics count every one).
    fn reject(&self, counter: Counter) -> Option<u64> {
        let mut c = self.shared.counters.lock().unwrap();
        let n = counter(&mut c);
        *n += 1;
        n.is_power_of_two().then_some(*n)
    }

    fn update_slots(&self) {
        *self.shared.slots.lock().unwrap() =
            self.workers.values().filter(|w| w.excluded.is_none()).map(Worker::slots).sum();
    }

    /// Sets `worker` aside for `why` (once), until it rejoins.
    fn set_aside(&mut self, worker: &str, why: String) {
        let Some(w) = self.workers.get_mut(worker) else { return };
        if w.excluded.is_none() {
            warn!(%worker, "no longer using this worker: {why}; it is used again once it restarts");
            w.excluded = Some(why);
            self.update_slots();
        }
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
                if let Some(w) = self.workers.get_mut(&ad.worker) {
                    // A second token of a known worker keeps its tasks and never adds slots.
                    w.tokens.insert(key.to_string(), ad.slots);
                    debug!(worker = %ad.worker, tokens = w.tokens.len(), "another token of a known worker");
                    self.update_slots();
                    return;
                }
                let tokens = BTreeMap::from([(key.to_string(), ad.slots)]);
                let w =
                    Worker { tokens, running: BTreeMap::new(), strikes_in_row: 0, timeouts_in_row: 0, excluded: None };
                self.workers.insert(ad.worker.clone(), w);
                self.update_slots();
                info!(worker = %ad.worker, slots = ad.slots, workers = self.workers.len(), "worker joined");
                self.said_waiting = false;
                self.idle_since = None;
            }
            SampleKind::Delete => {
                let Some(w) = self.workers.get_mut(&ad.worker) else { return };
                w.tokens.remove(key);
                if !w.tokens.is_empty() {
                    self.update_slots();
                    return;
                }
                let w = self.workers.remove(&ad.worker).expect("looked up above");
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
                Pending {
                    spec,
                    bytes,
                    batch,
                    index,
                    sent_to: BTreeSet::new(),
                    queued: true,
                    refused_by: BTreeSet::new(),
                    timed_out_on: BTreeSet::new(),
                },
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
                let counter: Counter = match e {
                    WireError::Codec(CodecError::TooLarge { .. }) => |c| &mut c.rejected_oversized,
                    WireError::Version { .. } => |c| &mut c.rejected_version,
                    WireError::OtherRun { .. } => |c| &mut c.rejected_run,
                    WireError::Codec(_) | WireError::Invalid(_) => |c| &mut c.rejected_malformed,
                };
                if let Some(n) = self.reject(counter) {
                    warn!(key, of_this_kind = n, "rejected a result message: {e}");
                }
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
            } else if let Some(n) = self.reject(|c| &mut c.rejected_unknown_task) {
                warn!(task = id, %worker, of_this_kind = n, "rejected a result for a task this run never issued");
            }
            return;
        };
        if !p.sent_to.contains(&worker) {
            if let Some(n) = self.reject(|c| &mut c.rejected_unknown_task) {
                warn!(task = id, %worker, of_this_kind = n, "rejected a result for task {id} from a worker it was never sent to");
            }
            return;
        }
        // A refusal or an invalid answer counts once per dispatch, from the worker running the
        // task; a result counts from any worker it was sent to (a late answer after a time-out).
        let running_here = self.workers.get(&worker).is_some_and(|w| w.running.contains_key(&id));
        if let Err(e) = result.outcome.check(&p.spec) {
            if let Some(n) = self.reject(|c| &mut c.rejected_invalid) {
                warn!(task = id, %worker, of_this_kind = n, "rejected an invalid result: {e}");
            }
            if running_here {
                self.strike(&worker, format!("invalid result: {e}"));
                self.failed(id, &worker, format!("invalid result from worker {worker}: {e}"));
            }
            return;
        }
        match result.outcome {
            Outcome::Refused { reason } => {
                if !running_here {
                    if let Some(n) = self.reject(|c| &mut c.rejected_unknown_task) {
                        warn!(task = id, %worker, of_this_kind = n, "ignored a refusal of task {id} from a worker not running it now");
                    }
                    return;
                }
                warn!(task = id, %worker, "worker refused the task: {reason}");
                self.strike(&worker, format!("refusal: {reason}"));
                self.failed(id, &worker, format!("refused by worker {worker}: {reason}"));
            }
            Outcome::Done { fitness, steps, terminated, transitions, seconds } => {
                self.count(|c| c.worker_busy_s += seconds as f64);
                if let Some(w) = self.workers.get_mut(&worker) {
                    w.strikes_in_row = 0;
                    w.timeouts_in_row = 0;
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

    /// `worker` refused a task it ran or answered it with an invalid result; after
    /// [`MAX_STRIKES_IN_ROW`] in a row it is set aside.
    fn strike(&mut self, worker: &str, what: String) {
        let Some(w) = self.workers.get_mut(worker) else { return };
        w.strikes_in_row += 1;
        if w.strikes_in_row >= MAX_STRIKES_IN_ROW {
            let why = format!("{MAX_STRIKES_IN_ROW} refusals or invalid results in a row (the last: {what})");
            self.set_aside(worker, why);
        }
    }

    /// One try of `task` on `worker` failed: try it again elsewhere, or fail its batch once
    /// [`MAX_TRIES`] distinct workers have failed it.
    fn failed(&mut self, task: u64, worker: &str, why: String) {
        let Some(p) = self.tasks.get_mut(&task) else { return };
        p.refused_by.insert(worker.to_string());
        if p.refused_by.len() < MAX_TRIES {
            if self.release(task, worker) {
                self.count(|c| c.reissued += 1);
            }
            return;
        }
        let batch = p.batch;
        let msg = format!("task {task} failed on {MAX_TRIES} different workers; last: {why}");
        let ids: Vec<u64> = self.tasks.iter().filter(|(_, p)| p.batch == batch).map(|(&id, _)| id).collect();
        for id in ids {
            let p = self.tasks.remove(&id).unwrap();
            self.release_blobs(&p.spec);
            for w in self.workers.values_mut() {
                w.running.remove(&id);
            }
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
    /// once); a worker whose tasks keep timing out is set aside.
    fn expire(&mut self, now: Instant) {
        let late: Vec<(String, u64)> = self
            .workers
            .iter()
            .flat_map(|(w, s)| s.running.iter().filter(|(_, d)| **d <= now).map(move |(t, _)| (w.clone(), *t)))
            .collect();
        for (w, t) in late {
            if let Some(p) = self.tasks.get_mut(&t) {
                p.timed_out_on.insert(w.clone());
            }
            if self.release(t, &w) {
                self.count(|c| c.reissued += 1);
                warn!(task = t, worker = %w, "task timed out after {:?}; re-issuing it", self.task_timeout);
            }
            let Some(worker) = self.workers.get_mut(&w) else { continue };
            worker.timeouts_in_row += 1;
            if worker.timeouts_in_row >= MAX_TIMEOUTS_IN_ROW {
                self.set_aside(&w, format!("{MAX_TIMEOUTS_IN_ROW} of its tasks in a row timed out"));
            }
        }
    }

    /// The worker with the most free slots that may run `p` now: one it has not timed out or
    /// failed on, or, when no such worker is usable at all, any with a free slot. `None`: wait.
    fn choose(&self, p: &Pending) -> Option<String> {
        let usable = |w: &Worker| w.excluded.is_none() && !w.running.contains_key(&p.spec.id);
        let tried = |name: &String| p.timed_out_on.contains(name) || p.refused_by.contains(name);
        let best = |fresh: bool| {
            self.workers
                .iter()
                .filter(|(name, w)| usable(w) && w.free() > 0 && (!fresh || !tried(name)))
                .max_by_key(|(name, w)| (w.free(), std::cmp::Reverse((*name).clone())))
                .map(|(name, _)| name.clone())
        };
        let others_usable = self.workers.iter().any(|(name, w)| usable(w) && !tried(name));
        best(true).or_else(|| if others_usable { None } else { best(false) })
    }

    /// Hands queued tasks, in order, to the workers with the most free slots (a task waiting
    /// for a worker other than the ones it timed out on lets the tasks behind it go first).
    fn dispatch(&mut self) {
        let mut waiting = VecDeque::new();
        while let Some(id) = self.queue.pop_front() {
            if !self.workers.values().any(|w| w.excluded.is_none() && w.free() > 0) {
                self.queue.push_front(id);
                break;
            }
            let Some(p) = self.tasks.get(&id) else { continue };
            let Some(worker) = self.choose(p) else {
                waiting.push_back(id);
                continue;
            };
            // Block, not zenoh's default Drop, which may lose a message under load: a lost task
            // stalls until `task_timeout_s`. A worker is sent no more tasks than its free slots,
            // so its queue never fills with them.
            let put = self
                .session
                .put(keys::task(&self.run, &worker), p.bytes.clone())
                .congestion_control(CongestionControl::Block);
            if let Err(e) = put.wait() {
                warn!(task = id, %worker, "cannot send the task: {e}");
                self.queue.push_front(id);
                break;
            }
            let len = p.bytes.len() as u64;
            self.count(|c| c.bytes_out += len);
            let p = self.tasks.get_mut(&id).unwrap();
            p.queued = false;
            p.sent_to.insert(worker.clone());
            self.workers.get_mut(&worker).unwrap().running.insert(id, Instant::now() + self.task_timeout);
        }
        while let Some(id) = waiting.pop_back() {
            self.queue.push_front(id);
        }
        if self.queue.is_empty() || self.workers.values().any(|w| w.excluded.is_none()) {
            self.idle_since = None;
            return;
        }
        // Said once per spell without usable workers, after a grace period for workers starting up.
        let since = *self.idle_since.get_or_insert_with(Instant::now);
        if !self.said_waiting && since.elapsed() > Duration::from_secs(3) {
            let aside: Vec<String> = self
                .workers
                .iter()
                .filter_map(|(name, w)| w.excluded.as_ref().map(|why| format!("{name} ({why})")))
                .collect();
            if aside.is_empty() {
                warn!("no workers: waiting for one to join (start one with `aerl-worker --connect ENDPOINT`)");
            } else {
                warn!(
                    "no usable workers: every connected worker is set aside ({}); waiting for one to join or restart",
                    aside.join("; ")
                );
            }
            self.said_waiting = true;
        }
    }
}
