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

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use aerl_node::signals::Stop;
use aerl_proto::keys;
use aerl_proto::layout::PolicyLayout;
use aerl_proto::messages::{self, Blob, BlobId, TaskSpec};
use aerl_proto::rollout::Rollout;
use aerl_worker::{EnvId, envs::env_set_id};
use anyhow::Context;
use tracing::{debug, info, warn};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::runtime::evaluator::{Batch, EvalTask, Evaluator, WireCounters};

mod dispatcher;
mod verify;

use self::dispatcher::Dispatcher;

/// How long a learner told to stop waits for a worker to come back before it runs the episodes
/// in flight itself.
const STOP_GRACE: Duration = Duration::from_secs(2);

/// A task refused by (or answered invalidly by) this many distinct workers fails its batch (and
/// the run, with the workers' reasons).
const MAX_TRIES: usize = 3;
/// A worker that refuses or answers invalidly this many tasks in a row is set aside.
const MAX_STRIKES_IN_ROW: u32 = 3;
/// A worker on which this many tasks in a row time out is set aside.
const MAX_TIMEOUTS_IN_ROW: u32 = 3;

/// Result bytes waiting for the dispatcher at most (each message counts at least
/// [`INBOX_MIN_COST`]); a result past it is dropped and counted (`dropped_inbox`), and its task
/// goes out again when it times out. A generation's results with transitions take a few MiB.
const INBOX_BYTES: usize = 64 << 20;
/// What an empty or tiny message costs in the inbox's budget, so that a flood of them is bounded too.
const INBOX_MIN_COST: usize = 1 << 10;

/// What the dispatcher reacts to.
enum Event {
    /// A liveliness token appeared (`Put`) or vanished (`Delete`).
    Liveliness(SampleKind, String),
    /// A message on the run's result keys, with what it costs in the inbox's budget.
    Result(String, Vec<u8>, usize),
    Submit {
        batch: u64,
        specs: Vec<TaskSpec>,
        done: Sender<anyhow::Result<Vec<Rollout>>>,
    },
    /// The learner ran the batch itself: forget its tasks.
    Cancel(u64),
    /// The learner collects these batches together: deliver them once every one is complete.
    Deliver(Vec<u64>),
    Stop,
}

/// State shared between the evaluator, the dispatcher and the blob server.
struct Shared {
    counters: Mutex<WireCounters>,
    /// Rollout slots of the usable workers.
    slots: Mutex<usize>,
    blobs: Mutex<BlobStore>,
    /// Bytes of the results waiting in the dispatcher's inbox (see [`INBOX_BYTES`]).
    inbox_bytes: std::sync::atomic::AtomicUsize,
    /// Workers caught giving wrong results, in the order they were caught.
    caught: Mutex<Vec<String>>,
}

/// One of the wire counters of a rejected or dropped message.
type Counter = fn(&mut WireCounters) -> &mut u64;

impl Shared {
    /// Counts one rejected (or dropped) message of `len` bytes on `counter`; returns the count
    /// where the message is to be logged: the 1st, 2nd, 4th, 8th, ... of its kind, so that a
    /// client flooding the learner cannot flood its log (the metrics count every one).
    fn reject(&self, counter: Counter, len: usize) -> Option<u64> {
        let mut c = self.counters.lock().unwrap();
        c.bytes_in += len as u64;
        let n = counter(&mut c);
        *n += 1;
        n.is_power_of_two().then_some(*n)
    }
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
    /// How the learner finishes a generation itself when it stops with no worker.
    alone: Option<FinishAlone>,
    /// Since when the learner has been told to stop with no worker connected.
    alone_since: Option<Instant>,
    /// Submitted batches: where their results come, and their tasks.
    waiting: HashMap<u64, Waiting>,
    next_batch: u64,
    next_task: u64,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// When the run's `stop` is asked for while no worker is connected, the learner runs the
/// generation in flight on its own cores, with the MJCF `assets`, so that it can checkpoint.
#[derive(Clone, Debug)]
pub struct FinishAlone {
    pub assets: PathBuf,
    pub stop: Stop,
}

/// A submitted batch: where its results come, and its tasks.
type Waiting = (Receiver<anyhow::Result<Vec<Rollout>>>, Vec<EvalTask>);

impl Cluster {
    /// An evaluator of its own run on an open `session` (several runs may share one session and
    /// its workers: an experiment grid). With `alone`, a learner told to stop while no worker is
    /// connected finishes the generation in flight on its own cores (see [`FinishAlone`]).
    /// Rollouts are of `env` with policies of `layout`; a task unanswered after `task_timeout`
    /// goes to another worker; a share `verify_fraction` of the tasks is verified on a second
    /// worker (see the dispatcher).
    pub fn on_session(
        session: &Session,
        env: EnvId,
        layout: PolicyLayout,
        task_timeout: Duration,
        verify_fraction: f64,
        alone: Option<FinishAlone>,
    ) -> anyhow::Result<Self> {
        let session = session.clone();
        let run = aerl_node::session::fresh_id('r');
        let shared = Arc::new(Shared {
            counters: Mutex::default(),
            slots: Mutex::new(0),
            blobs: Mutex::default(),
            inbox_bytes: Default::default(),
            caught: Mutex::default(),
        });
        let (tx, rx) = channel();
        let live = liveliness_subscriber(&session, &tx)?;
        let results = result_subscriber(&session, &run, &shared, &tx)?;
        let blob_server = blob_server(&session, &run, &shared)?;
        let dispatcher = Dispatcher::new(session.clone(), run.clone(), shared.clone(), task_timeout, verify_fraction);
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
            alone,
            alone_since: None,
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
                episode: t.episode,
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
    /// its own cores after `STOP_GRACE`, so that the generation ends and the run checkpoints:
    /// results depend only on their task, so the run is the same.
    fn collect(&mut self, batch: Batch) -> anyhow::Result<Vec<Rollout>> {
        Ok(self.collect_all(vec![batch])?.pop().expect("one batch"))
    }

    /// Waits for the batches together: the dispatcher delivers none before every one is
    /// complete, so that a worker caught giving a wrong result in any of them has its results in
    /// all of them recomputed first.
    fn collect_all(&mut self, batches: Vec<Batch>) -> anyhow::Result<Vec<Vec<Rollout>>> {
        let ids: Vec<u64> = batches.iter().map(|b| b.0).collect();
        let mut waits = Vec::with_capacity(ids.len());
        for &id in &ids {
            waits.push((id, self.waiting.remove(&id).with_context(|| format!("batch {id} was never submitted"))?));
        }
        self.events.send(Event::Deliver(ids)).map_err(|_| anyhow::anyhow!("the dispatcher thread has stopped"))?;
        waits.into_iter().map(|(id, (wait, tasks))| self.wait(id, wait, tasks)).collect()
    }

    fn slots(&self) -> usize {
        *self.shared.slots.lock().unwrap()
    }

    fn counters(&self) -> WireCounters {
        *self.shared.counters.lock().unwrap()
    }

    fn caught(&self) -> Vec<String> {
        self.shared.caught.lock().unwrap().clone()
    }
}

impl Cluster {
    /// Waits for the results of batch `id` on `wait`; alone after a stop, runs `tasks` here.
    fn wait(
        &mut self,
        id: u64,
        wait: Receiver<anyhow::Result<Vec<Rollout>>>,
        tasks: Vec<EvalTask>,
    ) -> anyhow::Result<Vec<Rollout>> {
        loop {
            match wait.recv_timeout(Duration::from_millis(100)) {
                Ok(result) => return result,
                Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the dispatcher thread has stopped"),
                Err(RecvTimeoutError::Timeout) => {}
            }
            let stopped_alone = |a: &FinishAlone| a.stop.requested() && self.slots() == 0;
            let Some(assets) = self.alone.as_ref().filter(|a| stopped_alone(a)).map(|a| a.assets.clone()) else {
                self.alone_since = None;
                continue;
            };
            // One grace per stop: the generation's later batches (the ES mean's episode) follow at once.
            if self.alone_since.get_or_insert_with(Instant::now).elapsed() < STOP_GRACE {
                continue;
            }
            warn!(
                episodes = tasks.len(),
                "stopping with no worker connected: the learner runs this generation's last episodes itself, then checkpoints"
            );
            let _ = self.events.send(Event::Cancel(id));
            let mut here = crate::runtime::evaluator::InProcess::new(self.env, self.layout, &assets, 0)?;
            return here.evaluate(tasks);
        }
    }
}

/// An error declaring `what` on the session.
fn declare_error(what: &str, e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("cannot declare the {what}: {e}")
}

/// Workers' liveliness tokens (those there already, then each change) as events for the dispatcher.
fn liveliness_subscriber(session: &Session, tx: &Sender<Event>) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    let t = Mutex::new(tx.clone());
    session
        .liveliness()
        .declare_subscriber(keys::all_workers())
        .history(true)
        .callback(move |s| {
            let _ = t.lock().unwrap().send(Event::Liveliness(s.kind(), s.key_expr().as_str().to_string()));
        })
        .wait()
        .map_err(|e| declare_error("worker liveliness subscriber", e))
}

/// The results of `run` as events for the dispatcher. Sizes are checked before anything is
/// copied, and the inbox holds a bounded number of bytes, whatever a client sends.
fn result_subscriber(
    session: &Session,
    run: &str,
    shared: &Arc<Shared>,
    tx: &Sender<Event>,
) -> anyhow::Result<zenoh::pubsub::Subscriber<()>> {
    let (t, sh) = (Mutex::new(tx.clone()), shared.clone());
    session
        .declare_subscriber(keys::results(run))
        .callback(move |s| {
            let len = s.payload().len();
            if len > messages::MAX_RESULT_BYTES {
                if let Some(n) = sh.reject(|c| &mut c.rejected_oversized, len) {
                    warn!(key = s.key_expr().as_str(), len, of_this_kind = n, "rejected an oversized result message");
                }
                return;
            }
            let cost = len.max(INBOX_MIN_COST);
            let queued = sh.inbox_bytes.fetch_add(cost, std::sync::atomic::Ordering::AcqRel);
            if queued + cost > INBOX_BYTES {
                sh.inbox_bytes.fetch_sub(cost, std::sync::atomic::Ordering::AcqRel);
                if let Some(n) = sh.reject(|c| &mut c.dropped_inbox, len) {
                    warn!(
                        dropped = n,
                        "the result inbox is full: dropping results (their tasks time out and go out again)"
                    );
                }
                return;
            }
            let key = s.key_expr().as_str().to_string();
            let _ = t.lock().unwrap().send(Event::Result(key, s.payload().to_bytes().into_owned(), cost));
        })
        .wait()
        .map_err(|e| declare_error("result subscriber", e))
}

/// Serves the blobs of `run` that live tasks still read.
fn blob_server(session: &Session, run: &str, shared: &Arc<Shared>) -> anyhow::Result<zenoh::query::Queryable<()>> {
    let (shared, run) = (shared.clone(), run.to_string());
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
        .map_err(|e| declare_error("blob queryable", e))
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = self.events.send(Event::Stop);
        if let Some(d) = self.dispatcher.take() {
            let _ = d.join();
        }
        self._subscribers.clear();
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
