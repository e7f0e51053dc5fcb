//! The dispatcher thread of the Zenoh evaluator: it hands tasks to free worker slots, follows
//! the worker set (liveliness), re-issues a task whose worker vanished, timed out or refused it,
//! checks every result and counts each once, and delivers batches when the learner collects
//! them and their last results are in (a group of batches all at once).
//!
//! No single client can stall or kill a run through it: a refusal or an invalid answer counts
//! only from the worker the task is running on, once per dispatch, and a batch fails only when
//! [`MAX_TRIES`] distinct workers refused one of its tasks; a task that timed out goes to another
//! worker where one has a free slot; a worker that keeps refusing, answering invalid results or
//! timing out is set aside, with a log line that says why; a second token for a known worker
//! keeps its running tasks and never raises its slots.
//!
//! With `verify_fraction` above 0 it also verifies results ([`super::verify`]): a verified task
//! goes to a second worker, and a third where the two disagree; the worker whose result the
//! other two contradict is set aside, named, and its results in the batches not yet delivered
//! are recomputed elsewhere. The learner collects a generation's ranked batches together
//! ([`crate::runtime::evaluator::Evaluator::collect_all`]), so none of them is delivered while a
//! worker could still be caught in another.

use std::collections::{BTreeSet, HashMap, VecDeque};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use aerl_proto::codec::CodecError;
use aerl_proto::keys;
use aerl_proto::messages::{self, Outcome, TaskResult, TaskSpec, WireError};
use aerl_proto::rollout::Rollout;
use aerl_worker::envs::env_set_id;
use tracing::{debug, info, warn};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::runtime::evaluator::WireCounters;

use self::roster::{Change, Roster};
use super::verify::{self, VOUCH_AFTER, Verdict};
use super::{Counter, Event, MAX_TRIES, Shared};

mod roster;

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
    /// In the verified share (see [`verify::chosen`]).
    verify: bool,
    /// Results of workers still to be checked against another worker's, in arrival order.
    answers: Vec<(String, Rollout)>,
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
    task_timeout: Duration,
    /// Share of the tasks verified on a second worker (0: none, and no other result either).
    verify_fraction: f64,
    roster: Roster,
    tasks: HashMap<u64, Pending>,
    queue: VecDeque<u64>,
    batches: HashMap<u64, BatchState>,
    /// Tasks of the batches not yet delivered whose result is in, with the worker it came from
    /// (so that a worker caught giving wrong results has its results recomputed).
    accepted: HashMap<u64, (String, Pending)>,
    /// Every task id below this was submitted (so an unknown id below it is a finished task).
    finished_below: u64,
    /// Since when tasks wait with no usable worker, and whether that was said.
    idle_since: Option<Instant>,
    said_waiting: bool,
    /// Whether a task waiting for a second worker to verify it was said.
    said_verify_waiting: bool,
    /// Groups of batches the learner collects together, each delivered once all are complete.
    wanted: Vec<Vec<u64>>,
}

impl Dispatcher {
    /// The dispatcher of `run` on `session`: no worker yet, nothing to do.
    pub(super) fn new(
        session: Session,
        run: String,
        shared: Arc<Shared>,
        task_timeout: Duration,
        verify_fraction: f64,
    ) -> Self {
        Dispatcher {
            session,
            run,
            roster: Roster::new(shared.clone(), env_set_id()),
            shared,
            task_timeout,
            verify_fraction,
            accepted: HashMap::new(),
            tasks: HashMap::new(),
            queue: VecDeque::new(),
            batches: HashMap::new(),
            finished_below: 0,
            idle_since: None,
            said_waiting: false,
            said_verify_waiting: false,
            wanted: Vec::new(),
        }
    }

    pub(super) fn run(mut self, events: Receiver<Event>) {
        loop {
            let now = Instant::now();
            let next_deadline = self.roster.next_deadline();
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
                Ok(Event::Deliver(group)) => self.on_deliver(group),
                Err(RecvTimeoutError::Timeout) => {}
            }
            self.expire(Instant::now());
            self.dispatch();
        }
    }

    fn count(&self, f: impl FnOnce(&mut WireCounters)) {
        f(&mut self.shared.counters.lock().unwrap());
    }

    /// Counts one rejected message on `counter` (see [`Shared::reject`]; its bytes are counted
    /// on receipt).
    fn reject(&self, counter: Counter) -> Option<u64> {
        self.shared.reject(counter, 0)
    }

    fn on_liveliness(&mut self, kind: SampleKind, key: &str) {
        match self.roster.on_liveliness(kind, key) {
            Change::None => {}
            Change::Joined => {
                self.said_waiting = false;
                self.idle_since = None;
            }
            Change::Left { worker, running } => {
                let mut reissued = 0;
                for t in running.iter().rev() {
                    if self.release(*t, &worker) {
                        reissued += 1;
                    }
                }
                self.count(|c| c.reissued += reissued);
                info!(%worker, reissued, workers = self.roster.len(), "worker left");
            }
        }
    }

    /// `worker` no longer runs `task`; if nobody else does, the task goes back to the front of
    /// the queue. Returns whether it was re-queued.
    fn release(&mut self, task: u64, worker: &str) -> bool {
        self.roster.stop_running(worker, task);
        let Some(p) = self.tasks.get_mut(&task) else { return false };
        let still_running = self.roster.runs(task);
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
            let spec_id = spec.id;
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
                    verify: self.verify_fraction > 0.0 && verify::chosen(spec_id, self.verify_fraction),
                    answers: Vec::new(),
                },
            );
        }
        self.batches.insert(batch, BatchState { results: vec![None; n], left: n, done });
    }

    /// The learner waits for `group`: deliver it once all its batches are complete.
    fn on_deliver(&mut self, group: Vec<u64>) {
        self.wanted.push(group);
        self.deliver();
    }

    /// Forgets the tasks of `batch` (their late results count as duplicates).
    fn on_cancel(&mut self, batch: u64) {
        self.forget(batch);
        // Its group no longer waits for it.
        self.deliver();
    }

    /// Forgets `batch`: its tasks, pending or answered, no longer read their blobs nor hold a
    /// worker's slot. Returns its state, if it was still collected.
    fn forget(&mut self, batch: u64) -> Option<BatchState> {
        let ids: Vec<u64> = self.tasks.iter().filter(|(_, p)| p.batch == batch).map(|(&id, _)| id).collect();
        for id in ids {
            let p = self.tasks.remove(&id).unwrap();
            self.release_blobs(&p.spec);
            self.roster.forget_task(id);
        }
        let done: Vec<u64> = self.accepted.iter().filter(|(_, (_, p))| p.batch == batch).map(|(&id, _)| id).collect();
        for id in done {
            let (_, p) = self.accepted.remove(&id).unwrap();
            self.release_blobs(&p.spec);
        }
        self.batches.remove(&batch)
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
            self.roster.stop_running(&worker, id);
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
        let running_here = self.roster.get(&worker).is_some_and(|w| w.running.contains_key(&id));
        if let Err(e) = result.outcome.check(&p.spec) {
            if let Some(n) = self.reject(|c| &mut c.rejected_invalid) {
                warn!(task = id, %worker, of_this_kind = n, "rejected an invalid result: {e}");
            }
            if running_here {
                self.roster.strike(&worker, format!("invalid result: {e}"));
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
                self.roster.strike(&worker, format!("refusal: {reason}"));
                self.failed(id, &worker, format!("refused by worker {worker}: {reason}"));
            }
            Outcome::Done { fitness, steps, terminated, transitions, seconds } => {
                self.count(|c| c.worker_busy_s += seconds as f64);
                // Another worker may still run a re-issued copy: its slot frees on its answer.
                if let Some(w) = self.roster.get_mut(&worker) {
                    w.strikes_in_row = 0;
                    w.timeouts_in_row = 0;
                    w.running.remove(&id);
                }
                self.answer(id, worker, Rollout { fitness, steps, terminated, transitions });
            }
        }
    }

    /// `worker`'s valid result `r` of task `id`: accepted, or, where it is to be verified, checked
    /// against another worker's.
    fn answer(&mut self, id: u64, worker: String, r: Rollout) {
        let vouched = self.roster.get(&worker).is_some_and(|w| w.agreed >= VOUCH_AFTER);
        let p = self.tasks.get_mut(&id).expect("the caller looked it up");
        if self.verify_fraction == 0.0 || (p.answers.is_empty() && vouched && !p.verify) {
            return self.accept(id, worker, r);
        }
        if p.answers.iter().any(|(w, _)| *w == worker) {
            return; // its own answer again (a copy it was sent after a time-out)
        }
        let verifying = !p.answers.is_empty();
        p.answers.push((worker.clone(), r));
        if verifying {
            self.count(|c| c.verified += 1);
        }
        let p = self.tasks.get_mut(&id).unwrap();
        match p.answers.len() {
            1 => {}
            2 if verify::same(&p.answers[0].1, &p.answers[1].1) => {
                let (first, r) = p.answers.swap_remove(0);
                p.answers.clear();
                self.roster.agreed(&[&first, &worker]);
                return self.accept(id, first, r);
            }
            2 => {
                let (a, b) = (&p.answers[0].0, &p.answers[1].0);
                warn!(task = id, %a, %b, "two workers' results of one task differ; a third decides");
            }
            _ => {
                let (third, r3) = p.answers.pop().expect("three answers");
                let (names, results): (Vec<String>, Vec<Rollout>) = p.answers.drain(..).unzip();
                match verify::decide(&results[0], &results[1], &r3) {
                    Verdict::Wrong(k) => {
                        let (liar, honest) = (&names[k], &names[1 - k]);
                        self.roster.agreed(&[honest, &third]);
                        let why = format!("its result of task {id} differs from those of {honest} and {third}");
                        self.catch(liar, why);
                        return self.accept(id, third, r3);
                    }
                    Verdict::NoMajority => {
                        let batch = p.batch;
                        let msg = format!(
                            "task {id}: workers {}, {} and {third} gave three different results (two wrong workers, \
                             or a result that is not a function of its task)",
                            names[0], names[1]
                        );
                        return self.fail_batch(batch, msg);
                    }
                }
            }
        }
        // Another worker's result is wanted: the task goes out again unless a copy runs elsewhere.
        if self.release(id, &worker) {
            self.count(|c| c.reissued += 1);
        }
    }

    /// `worker` gave a wrong result: it is set aside and named, and its results in the batches
    /// not yet delivered, and its unchecked answers, are dropped (those tasks go out again).
    fn catch(&mut self, worker: &str, why: String) {
        self.count(|c| c.workers_caught += 1);
        self.shared.caught.lock().unwrap().push(worker.to_string());
        warn!(%worker, "caught a worker giving wrong results ({why}): recomputing its results of the batches in flight");
        self.roster.set_aside(worker, format!("it gave a wrong result ({why})"));
        let theirs: Vec<u64> = self.accepted.iter().filter(|(_, (w, _))| w == worker).map(|(&id, _)| id).collect();
        for id in theirs {
            let (_, mut p) = self.accepted.remove(&id).unwrap();
            if let Some(b) = self.batches.get_mut(&p.batch) {
                b.results[p.index] = None;
                b.left += 1;
            }
            p.refused_by.insert(worker.to_string());
            p.queued = false;
            self.tasks.insert(id, p);
        }
        let ids: Vec<u64> = self.tasks.keys().copied().collect();
        for id in ids {
            self.tasks.get_mut(&id).unwrap().answers.retain(|(w, _)| w != worker);
            if self.release(id, worker) {
                self.count(|c| c.reissued += 1);
            }
        }
    }

    /// Task `id`'s result `r`, from `worker`, is in; its batch is delivered once its last is.
    fn accept(&mut self, id: u64, worker: String, r: Rollout) {
        let p = self.tasks.remove(&id).expect("the caller looked it up");
        let Some(b) = self.batches.get_mut(&p.batch) else {
            self.release_blobs(&p.spec);
            return;
        };
        b.results[p.index] = Some(r);
        b.left -= 1;
        let done = b.left == 0;
        self.accepted.insert(id, (worker, p));
        if done {
            self.deliver();
        }
    }

    /// Delivers each group the learner waits for whose batches are all complete. A complete
    /// batch is kept, its results open to [`Dispatcher::catch`], until its whole group is: so a
    /// worker caught in one batch of a generation has its results in the others recomputed too.
    fn deliver(&mut self) {
        let batches = &self.batches;
        let (ready, waiting): (Vec<_>, Vec<_>) = std::mem::take(&mut self.wanted)
            .into_iter()
            .partition(|group| group.iter().all(|id| batches.get(id).is_none_or(|b| b.left == 0)));
        self.wanted = waiting;
        for id in ready.into_iter().flatten() {
            // A batch no longer here failed or was cancelled, and said so on its channel.
            if let Some(b) = self.forget(id) {
                let _ = b.done.send(Ok(b.results.into_iter().map(|r| r.expect("every result is in")).collect()));
            }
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
        self.fail_batch(batch, format!("task {task} failed on {MAX_TRIES} different workers; last: {why}"));
    }

    /// Fails `batch` with `msg` (and the run with it), forgetting its tasks.
    fn fail_batch(&mut self, batch: u64, msg: String) {
        if let Some(b) = self.forget(batch) {
            let _ = b.done.send(Err(anyhow::anyhow!(msg)));
        }
        self.deliver();
    }

    /// The task `spec` no longer reads its blobs.
    fn release_blobs(&self, spec: &TaskSpec) {
        let mut blobs = self.shared.blobs.lock().unwrap();
        spec.base.blobs().for_each(|&id| blobs.release(id));
    }

    /// Tasks past their deadline go to another worker (the late answer, if any, still counts
    /// once); a worker whose tasks keep timing out is set aside.
    fn expire(&mut self, now: Instant) {
        for (w, t) in self.roster.late(now) {
            if let Some(p) = self.tasks.get_mut(&t) {
                p.timed_out_on.insert(w.clone());
            }
            if self.release(t, &w) {
                self.count(|c| c.reissued += 1);
                warn!(task = t, worker = %w, "task timed out after {:?}; re-issuing it", self.task_timeout);
            }
            self.roster.timed_out(&w);
        }
    }

    /// The worker that may run `p` now ([`Roster::choose`]); a worker whose answer awaits
    /// another's never gets the task again.
    fn choose(&self, p: &Pending) -> Option<String> {
        let answered: Vec<&str> = p.answers.iter().map(|(w, _)| w.as_str()).collect();
        self.roster.choose(p.spec.id, &answered, &[&p.timed_out_on, &p.refused_by])
    }

    /// Hands queued tasks, in order, to the workers with the most free slots (a task waiting
    /// for a worker other than the ones it timed out on lets the tasks behind it go first).
    fn dispatch(&mut self) {
        let mut waiting = VecDeque::new();
        while let Some(id) = self.queue.pop_front() {
            if !self.roster.any_free() {
                self.queue.push_front(id);
                break;
            }
            let Some(p) = self.tasks.get(&id) else { continue };
            let Some(worker) = self.choose(p) else {
                let answered: Vec<&str> = p.answers.iter().map(|(w, _)| w.as_str()).collect();
                let other = self.roster.iter().any(|(n, w)| w.excluded.is_none() && !answered.contains(&n.as_str()));
                if !answered.is_empty() && !other && !self.said_verify_waiting {
                    warn!(
                        task = id,
                        "the task waits for a worker other than {}: verifying a result takes two workers, settling a \
                         disagreement three",
                        answered.join(", ")
                    );
                    self.said_verify_waiting = true;
                }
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
            self.roster.get_mut(&worker).unwrap().running.insert(id, Instant::now() + self.task_timeout);
        }
        while let Some(id) = waiting.pop_back() {
            self.queue.push_front(id);
        }
        if self.queue.is_empty() || self.roster.any_usable() {
            self.idle_since = None;
            return;
        }
        // Said once per spell without usable workers, after a grace period for workers starting up.
        let since = *self.idle_since.get_or_insert_with(Instant::now);
        if !self.said_waiting && since.elapsed() > Duration::from_secs(3) {
            let aside: Vec<String> = self
                .roster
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

#[cfg(test)]
mod delivery_tests;
