//! The Zenoh evaluator: rollouts on worker processes, wherever they are.
//!
//! The learner's session learns the worker set from liveliness tokens, serves the blobs that the
//! batches in flight read (content-addressed, fetched once per worker; crossover children go
//! out as recipes over them, see [`aerl_proto::recipe`]), and one dispatcher thread
//! hands tasks to free worker slots, re-issues a task whose worker vanished, timed out or
//! refused it, and counts each result once. Every received message is checked
//! ([`aerl_proto::messages`]); whatever fails a check is rejected with a log line and a counter,
//! so a bad worker or a stray client can slow a run down but never change it.
//!
//! Results depend only on their task, and batches come back in task order, so a run is the same
//! whatever the number of workers and the order in which results arrive.

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::codec::CodecError;
use aerl_proto::keys::{self, WorkerAd};
use aerl_proto::layout::PolicyLayout;
use aerl_proto::messages::{self, Blob, BlobId, Outcome, TaskResult, TaskSpec, WireError};
use aerl_worker::{EnvId, Rollout, envs::env_set_id};
use anyhow::Context;
use tracing::{debug, info, warn};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::runtime::evaluator::{Batch, EvalTask, Evaluator, WireCounters};

/// How long a learner told to stop waits for a worker to come back before it runs the episodes
/// in flight itself.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// A task refused this many times fails its batch (and the run, with the workers' reasons).
const MAX_TRIES: u32 = 5;
/// A worker that refuses this many tasks in a row is no longer used.
const MAX_REFUSALS_IN_ROW: u32 = 3;

/// What the dispatcher reacts to.
enum Event {
    /// A liveliness token appeared (`Put`) or vanished (`Delete`).
    Liveliness(SampleKind, String),
    /// A message on the run's result keys.
    Result(String, Vec<u8>),
    Submit {
        batch: u64,
        specs: Vec<TaskSpec>,
        done: Sender<anyhow::Result<Vec<Rollout>>>,
    },
    /// The learner ran the batch itself: forget its tasks.
    Cancel(u64),
    Stop,
}

/// State shared between the evaluator, the dispatcher and the blob server.
struct Shared {
    counters: Mutex<WireCounters>,
    /// Rollout slots of the usable workers.
    slots: Mutex<usize>,
    blobs: Mutex<BlobStore>,
}

/// Encoded blobs of the tasks in flight, with the number of unfinished tasks reading each; the
/// last [`BlobStore::RETIRED`] blobs no task reads any more stay served too, because the next
/// generation's recipes read them again (its elites were built on them) and a worker that has
/// not cached them must still find them.
#[derive(Default)]
struct BlobStore {
    held: HashMap<BlobId, (Arc<Vec<u8>>, usize)>,
    /// Blobs with no task reading them, oldest first.
    retired: VecDeque<BlobId>,
}

impl BlobStore {
    /// Blobs of finished tasks kept served: the means and actors of the five generations a
    /// recipe may reach back (see `aerl_proto::recipe::MAX_RECIPE_STEPS`).
    const RETIRED: usize = 10;

    fn get(&self, id: &BlobId) -> Option<Arc<Vec<u8>>> {
        self.held.get(id).map(|(b, _)| b.clone())
    }

    /// One more task reads blob `id`; `encode` makes its message if it is not held.
    fn hold(&mut self, id: BlobId, encode: impl FnOnce() -> anyhow::Result<Vec<u8>>) -> anyhow::Result<()> {
        match self.held.get_mut(&id) {
            Some((_, refs)) => {
                if *refs == 0 {
                    self.retired.retain(|r| *r != id);
                }
                *refs += 1;
            }
            None => {
                self.held.insert(id, (Arc::new(encode()?), 1));
            }
        }
        Ok(())
    }

    /// One task reading blob `id` is done.
    fn release(&mut self, id: BlobId) {
        let Some((_, refs)) = self.held.get_mut(&id) else { return };
        *refs -= 1;
        if *refs == 0 {
            self.retired.push_back(id);
            while self.retired.len() > Self::RETIRED {
                let old = self.retired.pop_front().unwrap();
                self.held.remove(&old);
            }
        }
    }
}

/// The Zenoh evaluator.
pub struct Cluster {
    session: Session,
    run: String,
    env: EnvId,
    layout: PolicyLayout,
    events: Sender<Event>,
    shared: Arc<Shared>,
    dispatcher: Option<JoinHandle<()>>,
    _blob_server: zenoh::query::Queryable<()>,
    /// Whether dropping this evaluator closes the session.
    owns_session: bool,
    /// The MJCF assets, for the episodes the learner runs itself when it stops with no worker.
    assets: Option<PathBuf>,
    /// Submitted batches: where their results come, and their tasks.
    waiting: HashMap<u64, Waiting>,
    next_batch: u64,
    next_task: u64,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// A submitted batch: where its results come, and its tasks.
type Waiting = (Receiver<anyhow::Result<Vec<Rollout>>>, Vec<EvalTask>);

impl Cluster {
    /// Opens the learner's session with `zenoh` and starts serving; rollouts are of `env` with
    /// policies of `layout`; a task unanswered after `task_timeout` goes to another worker.
    pub fn new(
        zenoh: zenoh::Config,
        env: EnvId,
        layout: PolicyLayout,
        task_timeout: Duration,
        assets: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let session = open(zenoh)?;
        let mut c = Cluster::on_session(&session, env, layout, task_timeout, assets)?;
        c.owns_session = true;
        Ok(c)
    }

    /// An evaluator of its own run on an open `session` (several runs may share one session and
    /// its workers: an experiment grid). With `assets`, a learner told to stop while no worker is
    /// connected finishes the generation in flight on its own cores (see [`Evaluator::collect`]).
    pub fn on_session(
        session: &Session,
        env: EnvId,
        layout: PolicyLayout,
        task_timeout: Duration,
        assets: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let session = session.clone();
        let run = aerl_worker::session::fresh_id('r');
        let shared = Arc::new(Shared { counters: Mutex::default(), slots: Mutex::new(0), blobs: Mutex::default() });
        let (tx, rx) = channel();
        let zerr = |what: &str, e: zenoh::Error| anyhow::anyhow!("cannot declare the {what}: {e}");
        let t = Mutex::new(tx.clone());
        let live = session
            .liveliness()
            .declare_subscriber(keys::all_workers())
            .history(true)
            .callback(move |s| {
                let _ = t.lock().unwrap().send(Event::Liveliness(s.kind(), s.key_expr().as_str().to_string()));
            })
            .wait()
            .map_err(|e| zerr("worker liveliness subscriber", e))?;
        let t = Mutex::new(tx.clone());
        let results = session
            .declare_subscriber(keys::results(&run))
            .callback(move |s| {
                let _ = t
                    .lock()
                    .unwrap()
                    .send(Event::Result(s.key_expr().as_str().to_string(), s.payload().to_bytes().into_owned()));
            })
            .wait()
            .map_err(|e| zerr("result subscriber", e))?;
        let blob_server = {
            let (shared, run) = (shared.clone(), run.clone());
            session
                .declare_queryable(keys::blobs(&run))
                .callback(move |q| {
                    let id = q.key_expr().as_str().rsplit('/').next().and_then(|s| s.parse::<BlobId>().ok());
                    let found = id.and_then(|id| shared.blobs.lock().unwrap().get(&id));
                    match found {
                        Some(bytes) => {
                            shared.counters.lock().unwrap().bytes_out += bytes.len() as u64;
                            let _ = q.reply(q.key_expr().clone(), bytes.as_ref().clone()).wait();
                        }
                        None => {
                            debug!(key = q.key_expr().as_str(), "no such blob (its tasks are done)");
                            let _ = q.reply_err(format!("run {run} holds no blob at {}", q.key_expr())).wait();
                        }
                    }
                })
                .wait()
                .map_err(|e| zerr("blob queryable", e))?
        };
        let dispatcher = Dispatcher {
            session: session.clone(),
            run: run.clone(),
            shared: shared.clone(),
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
        };
        let dispatcher = std::thread::Builder::new().name("dispatcher".into()).spawn(move || dispatcher.run(rx))?;
        info!(run = %run, "learner session open; waiting for workers");
        Ok(Cluster {
            session,
            run,
            env,
            layout,
            events: tx,
            shared,
            dispatcher: Some(dispatcher),
            _blob_server: blob_server,
            owns_session: false,
            assets,
            waiting: HashMap::new(),
            next_batch: 0,
            next_task: 0,
            _subscribers: vec![live, results],
        })
    }

    /// This learner's run id (the namespace of its keys).
    pub fn run_id(&self) -> &str {
        &self.run
    }

    /// The endpoints the learner's session listens on (what workers `--connect` to).
    pub fn locators(&self) -> Vec<String> {
        locators(&self.session)
    }

    /// Registers the blob of `values` for one more task; returns its address.
    fn hold_blob(&self, values: &[f32]) -> anyhow::Result<BlobId> {
        let id = BlobId::of(values);
        self.shared.blobs.lock().unwrap().hold(id, || {
            let bytes =
                messages::encode(&self.run, &Blob { id, values: values.to_vec() }).context("cannot encode a blob")?;
            anyhow::ensure!(
                bytes.len() <= messages::MAX_BLOB_BYTES,
                "a blob of {} bytes exceeds the protocol's limit",
                bytes.len()
            );
            Ok(bytes)
        })?;
        Ok(id)
    }
}

impl Evaluator for Cluster {
    fn submit(&mut self, tasks: Vec<EvalTask>) -> anyhow::Result<Batch> {
        // Hash each distinct blob once: tasks and recipes share their blobs' allocations.
        let mut ids: Vec<(*const f32, BlobId)> = Vec::new();
        let mut specs = Vec::with_capacity(tasks.len());
        for t in &tasks {
            let base = t.blob.recipe.try_map(|values| {
                let ptr = values.as_ptr();
                match ids.iter().find(|(p, _)| *p == ptr) {
                    Some(&(_, id)) => {
                        self.shared
                            .blobs
                            .lock()
                            .unwrap()
                            .hold(id, || anyhow::bail!("blob {id} was held for this batch and is gone"))?;
                        Ok(id)
                    }
                    None => {
                        let id = self.hold_blob(values)?;
                        ids.push((ptr, id));
                        Ok::<_, anyhow::Error>(id)
                    }
                }
            })?;
            specs.push(TaskSpec {
                id: self.next_task,
                env: self.env.id().to_string(),
                env_set: env_set_id(),
                layout: self.layout,
                base,
                noise_seed: t.noise_seed,
                sign: t.sign,
                lambda: t.lambda,
                mode: t.mode,
                env_seed: t.env_seed,
                record: t.record,
            });
            self.next_task += 1;
        }
        self.next_batch += 1;
        let (done, wait) = channel();
        self.events
            .send(Event::Submit { batch: self.next_batch, specs, done })
            .map_err(|_| anyhow::anyhow!("the dispatcher thread has stopped"))?;
        self.waiting.insert(self.next_batch, (wait, tasks));
        Ok(Batch(self.next_batch))
    }

    /// Waits for the batch's results. When the learner is told to stop (SIGTERM) while no worker
    /// is connected (an orchestrator stopping the workers first), it runs the batch's episodes on
    /// its own cores after [`STOP_GRACE`], so that the generation ends and the run checkpoints:
    /// results depend only on their task, so the run is the same.
    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>> {
        let (wait, tasks) =
            self.waiting.remove(&batch.0).with_context(|| format!("batch {} was never submitted", batch.0))?;
        let mut alone_since: Option<Instant> = None;
        loop {
            match wait.recv_timeout(Duration::from_millis(100)) {
                Ok(result) => return result,
                Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the dispatcher thread has stopped"),
                Err(RecvTimeoutError::Timeout) => {}
            }
            let alone = aerl_worker::signals::stop_requested() && self.slots() == 0;
            let Some(assets) = self.assets.as_ref().filter(|_| alone) else {
                alone_since = None;
                continue;
            };
            if alone_since.get_or_insert_with(Instant::now).elapsed() < STOP_GRACE {
                continue;
            }
            warn!(
                episodes = tasks.len(),
                "stopping with no worker connected: the learner runs this generation's last episodes itself, then checkpoints"
            );
            let _ = self.events.send(Event::Cancel(batch.0));
            let mut here = crate::runtime::evaluator::InProcess::new(self.env, self.layout, assets, 0)?;
            return here.evaluate(tasks);
        }
    }

    fn slots(&self) -> usize {
        *self.shared.slots.lock().unwrap()
    }

    fn counters(&self) -> WireCounters {
        *self.shared.counters.lock().unwrap()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.events.send(Event::Stop);
        if let Some(d) = self.dispatcher.take() {
            let _ = d.join();
        }
        self._subscribers.clear();
        if self.owns_session {
            let _ = self.session.close().wait();
        }
    }
}

/// Opens the learner's session.
pub fn open(zenoh: zenoh::Config) -> anyhow::Result<Session> {
    zenoh::open(zenoh).wait().map_err(|e| anyhow::anyhow!("cannot open the learner's Zenoh session: {e}"))
}

/// The endpoints `session` listens on (what workers `--connect` to).
pub fn locators(session: &Session) -> Vec<String> {
    session.info().locators().wait().into_iter().map(|l| l.to_string()).collect()
}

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
struct Dispatcher {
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
    fn run(mut self, events: Receiver<Event>) {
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
