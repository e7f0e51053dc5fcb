//! The worker process: a Zenoh client that advertises its rollout slots with a liveliness token,
//! takes tasks from any learner on its router, fetches (and caches) the blobs they name,
//! builds each task's base from its recipe and its individual from its seed, runs the episode
//! and puts the result back.
//!
//! A worker holds no state a learner needs: killed at any moment, its tasks are re-issued. On
//! SIGTERM it withdraws its token, finishes the episodes it is running, answers them and exits.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TrySendError, channel, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::keys::{self, WorkerAd};
use aerl_proto::layout::PolicyLayout;
use aerl_proto::messages::{self, Blob, BlobId, Outcome, TaskResult, TaskSpec, WireError};
use aerl_proto::recipe::Recipe;
use anyhow::Context;
use tracing::{debug, info, warn};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::Env;
use crate::envs::{EnvId, env_set_id};
use crate::rollout::{Roller, RolloutRequest};
use aerl_node::signals::Stop;

/// How a worker runs.
pub struct Options {
    /// Zenoh configuration (client mode, the router's endpoint).
    pub zenoh: zenoh::Config,
    /// The router, as the logs name it (its endpoints).
    pub router: String,
    /// Rollouts run at once (one thread each).
    pub slots: usize,
    /// Directory of the MJCF assets.
    pub assets: PathBuf,
    /// Benchmarks only: sleep this long per environment step, to stand in for a slow simulator.
    pub step_sleep: Duration,
    /// The user of the credential the Zenoh config presents (its ids are made from it), if any.
    pub user: Option<String>,
    /// When set, the worker withdraws, finishes its running episodes and returns.
    pub stop: Stop,
}

/// Blobs and built bases kept per worker: a generation adds its mean, its actor and its
/// crossover children, and recipes read blobs of up to five generations back.
const CACHE_BLOBS: usize = 32;
/// How long a blob fetch may take before the task is refused (and re-issued by the learner).
const FETCH_TIMEOUT: Duration = Duration::from_secs(30);
/// Task messages waiting for a slot at most, per slot: a learner sends a worker no more tasks
/// than its slots, so only a flood fills it (what it drops times out and goes out again).
const INBOX_PER_SLOT: usize = 16;

/// Runs a worker until its `stop` is asked for.
pub fn serve(opts: Options) -> anyhow::Result<()> {
    anyhow::ensure!(opts.slots >= 1, "a worker needs at least one slot");
    let id = match &opts.user {
        Some(user) => aerl_node::credentials::worker_id(user),
        None => aerl_node::session::fresh_id('w'),
    };
    info!(worker = %id, router = %opts.router, slots = opts.slots, "connecting; waiting until the learner's router answers");
    let Some(session) = connect(opts.zenoh, &opts.router, &opts.stop)? else {
        info!(worker = %id, "stopped before the router answered");
        return Ok(());
    };
    let mut link = RouterLink::new(&session);
    info!(worker = %id, router = %opts.router, "connected to the router");
    let (tx, rx) = sync_channel::<(String, Vec<u8>)>(INBOX_PER_SLOT * opts.slots);
    let dropped = AtomicU64::new(0);
    let subscriber = session
        .declare_subscriber(keys::tasks_of(&id))
        .callback(move |s| {
            // The size is checked before anything is copied, and the inbox is bounded.
            let len = s.payload().len();
            let why = if len > messages::MAX_TASK_BYTES {
                "oversized"
            } else {
                match tx.try_send((s.key_expr().as_str().to_string(), s.payload().to_bytes().into_owned())) {
                    Ok(()) | Err(TrySendError::Disconnected(_)) => return,
                    Err(TrySendError::Full(_)) => "the inbox is full",
                }
            };
            let n = dropped.fetch_add(1, Ordering::Relaxed) + 1;
            if n.is_power_of_two() {
                warn!(key = s.key_expr().as_str(), len, dropped = n, "dropping a task message: {why}");
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to tasks: {e}"))?;
    let ad = WorkerAd { worker: id.clone(), version: PROTOCOL_VERSION, env_set: env_set_id(), slots: opts.slots };
    let token = session
        .liveliness()
        .declare_token(ad.key())
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare liveliness: {e}"))?;
    info!(worker = %id, slots = opts.slots, "worker ready; waiting for tasks");

    let shared = Arc::new(Slots {
        id: id.clone(),
        session: session.clone(),
        inbox: Mutex::new(rx),
        cache: Mutex::new(Cache::default()),
        assets: opts.assets,
        step_sleep: opts.step_sleep,
        stop: opts.stop.clone(),
    });
    let threads: Vec<_> = (0..opts.slots)
        .map(|k| {
            let s = shared.clone();
            std::thread::Builder::new()
                .name(format!("slot-{k}"))
                .spawn(move || s.run_slot())
                .context("cannot start a slot thread")
        })
        .collect::<anyhow::Result<_>>()?;
    while !opts.stop.requested() {
        std::thread::sleep(Duration::from_millis(50));
        link.watch(&session, &id, &opts.router);
    }
    info!(worker = %id, "stopping: withdrawing from the learner, finishing the running episodes");
    let _ = token.undeclare().wait();
    let _ = subscriber.undeclare().wait();
    for t in threads {
        let _ = t.join();
    }
    let _ = session.close().wait();
    info!(worker = %id, "stopped");
    Ok(())
}

/// Opens the session in a thread of its own, so that the worker still stops on SIGTERM and says
/// every [`STILL_CONNECTING`] that it is waiting while the router does not answer (Zenoh retries
/// with the config's periods). `None`: stopped before the router answered.
fn connect(config: zenoh::Config, router: &str, stop: &Stop) -> anyhow::Result<Option<Session>> {
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("connect".into())
        .spawn(move || {
            let _ = tx.send(zenoh::open(config).wait());
        })
        .context("cannot start the connecting thread")?;
    let started = std::time::Instant::now();
    let mut said = started;
    loop {
        match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(opened) => return opened.map(Some).map_err(|e| anyhow::anyhow!("cannot open the Zenoh session: {e}")),
            Err(RecvTimeoutError::Disconnected) => anyhow::bail!("the connecting thread stopped without a session"),
            Err(RecvTimeoutError::Timeout) => {}
        }
        if stop.requested() {
            return Ok(None);
        }
        if said.elapsed() >= STILL_CONNECTING {
            said = std::time::Instant::now();
            warn!(
                router,
                "no answer from the router after {:.0} s; still trying (is the learner up, is the endpoint right, and, with TLS, \
                 are this worker's certificates of the cluster's CA, or its --credentials in the learner's dictionary?)",
                started.elapsed().as_secs_f64()
            );
        }
    }
}

/// How often a worker still connecting says so.
const STILL_CONNECTING: Duration = Duration::from_secs(5);

/// Whether the session has its router, checked about once a second, so that the logs say when
/// the worker loses it and when it is back (Zenoh reconnects by itself, with the config's retry
/// periods; the learner re-issues whatever this worker was running meanwhile).
struct RouterLink {
    connected: bool,
    since: std::time::Instant,
    checked: std::time::Instant,
}

impl RouterLink {
    const EVERY: Duration = Duration::from_secs(1);

    fn new(session: &Session) -> Self {
        let now = std::time::Instant::now();
        RouterLink { connected: Self::has_router(session), since: now, checked: now }
    }

    fn has_router(session: &Session) -> bool {
        session.info().routers_zid().wait().next().is_some()
    }

    /// Logs a change since the last check.
    fn watch(&mut self, session: &Session, id: &str, router: &str) {
        if self.checked.elapsed() < Self::EVERY {
            return;
        }
        self.checked = std::time::Instant::now();
        let now = Self::has_router(session);
        if now != self.connected {
            let secs = self.since.elapsed().as_secs_f64();
            if now {
                info!(worker = %id, router, "reconnected to the router after {secs:.0} s without it");
            } else {
                warn!(worker = %id, router, "lost the router (connected for {secs:.0} s); reconnecting (the learner re-issues this worker's tasks)");
            }
            self.connected = now;
            self.since = self.checked;
        }
    }
}

/// Bounded cache of blobs and built bases, oldest out first.
#[derive(Default)]
struct Cache {
    blobs: HashMap<BlobId, Arc<[f32]>>,
    order: VecDeque<BlobId>,
}

impl Cache {
    fn insert(&mut self, id: BlobId, values: Arc<[f32]>) {
        if self.blobs.insert(id, values).is_none() {
            self.order.push_back(id);
        }
        while self.order.len() > CACHE_BLOBS {
            let old = self.order.pop_front().unwrap();
            self.blobs.remove(&old);
        }
    }
}

/// What the slot threads share.
struct Slots {
    id: String,
    session: Session,
    inbox: Mutex<Receiver<(String, Vec<u8>)>>,
    cache: Mutex<Cache>,
    assets: PathBuf,
    step_sleep: Duration,
    stop: Stop,
}

impl Slots {
    /// One slot: takes tasks until a stop is asked for; the running episode is finished first.
    fn run_slot(&self) {
        let mut rollers: HashMap<(EnvId, PolicyLayout), Roller> = HashMap::new();
        while !self.stop.requested() {
            let next = self.inbox.lock().unwrap().recv_timeout(Duration::from_millis(100));
            match next {
                Ok((key, bytes)) => self.handle(&key, &bytes, &mut rollers),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
        }
    }

    fn handle(&self, key: &str, bytes: &[u8], rollers: &mut HashMap<(EnvId, PolicyLayout), Roller>) {
        let Some(run) = keys::run_of(key) else {
            warn!(key, "dropping a message on a key that names no run");
            return;
        };
        let spec: TaskSpec = match messages::decode(bytes, messages::MAX_TASK_BYTES, Some(run)) {
            Ok((_, spec)) => spec,
            Err(e @ WireError::Version { .. }) => {
                warn!(run, "refusing a task: {e}; run learner and workers of the same release");
                return;
            }
            Err(e) => {
                warn!(run, kind = e.kind(), "dropping a bad task message: {e}");
                return;
            }
        };
        let started = std::time::Instant::now();
        let outcome = match self.run_task(run, &spec, rollers, started) {
            Ok(o) => o,
            Err(reason) => {
                warn!(run, task = spec.id, "refusing task: {reason}");
                Outcome::Refused { reason }
            }
        };
        let result = TaskResult { task: spec.id, worker: self.id.clone(), outcome };
        match messages::encode(run, &result) {
            Ok(payload) => {
                // Block, not zenoh's default Drop: under load Drop loses large messages (a
                // result with transitions is hundreds of kB), and a lost result stalls its task
                // until `task_timeout_s`.
                let put =
                    self.session.put(keys::result(run, &self.id), payload).congestion_control(CongestionControl::Block);
                if let Err(e) = put.wait() {
                    warn!(run, task = spec.id, "cannot send the result: {e}");
                }
            }
            Err(e) => warn!(run, task = spec.id, "cannot encode the result: {e}"),
        }
    }

    /// Runs one task; `Err` is the reason it is refused.
    fn run_task(
        &self,
        run: &str,
        spec: &TaskSpec,
        rollers: &mut HashMap<(EnvId, PolicyLayout), Roller>,
        started: std::time::Instant,
    ) -> Result<Outcome, String> {
        spec.check().map_err(|e| e.to_string())?;
        let id = EnvId::from_str(&spec.env).map_err(|e| e.to_string())?;
        if spec.env_set != env_set_id() {
            return Err(format!(
                "environment set {:016x} expected, this worker implements {:016x}; run learner and workers of the same release",
                spec.env_set,
                env_set_id()
            ));
        }
        let l = spec.layout;
        if (l.obs_dim, l.act_dim) != (id.obs_dim(), id.act_dim()) {
            return Err(format!("layout {l:?} does not fit {id} ({} obs, {} act)", id.obs_dim(), id.act_dim()));
        }
        let blob = self.base(run, &spec.base, &l)?;
        if !spec.base_fits(blob.len()) {
            return Err(format!(
                "a base of {} values does not fit layout {l:?} in mode {:?}",
                blob.len(),
                spec.episode.mode
            ));
        }
        let roller = match rollers.entry((id, l)) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => {
                let env = Env::new(id, &self.assets).map_err(|e| format!("cannot load {id}: {e}"))?;
                v.insert(Roller::new(env, l))
            }
        };
        let req = RolloutRequest { blob: &blob[..], episode: spec.episode };
        let r = roller.run(&req).map_err(|e| e.to_string())?;
        if !self.step_sleep.is_zero() {
            std::thread::sleep(self.step_sleep * r.steps);
        }
        debug!(run, task = spec.id, fitness = r.fitness, steps = r.steps, "task done");
        let seconds = started.elapsed().as_secs_f32();
        Ok(Outcome::Done {
            fitness: r.fitness,
            steps: r.steps,
            terminated: r.terminated,
            transitions: r.transitions,
            seconds,
        })
    }

    /// The base a recipe makes, from the cache or built from its blobs (a pair of mirrored
    /// tasks shares one base, so the second finds it built).
    fn base(&self, run: &str, recipe: &Recipe<BlobId>, layout: &PolicyLayout) -> Result<Arc<[f32]>, String> {
        if let Some(&id) = recipe.as_blob() {
            return self.blob(run, id);
        }
        // A built base is cached under the hash of its recipe and layout.
        let key = BlobId::of_recipe(recipe, layout).map_err(|e| e.to_string())?;
        if let Some(b) = self.cached(key) {
            return Ok(b);
        }
        let blobs = recipe.try_map(|&id| self.blob(run, id))?;
        let built: Arc<[f32]> = blobs.build(layout).map_err(|e| e.to_string())?.into_owned().into();
        self.cache.lock().unwrap().insert(key, built.clone());
        Ok(built)
    }

    fn cached(&self, id: BlobId) -> Option<Arc<[f32]>> {
        self.cache.lock().unwrap().blobs.get(&id).cloned()
    }

    /// The blob `id` of `run`, from the cache or fetched from the learner (and checked against
    /// its address).
    fn blob(&self, run: &str, id: BlobId) -> Result<Arc<[f32]>, String> {
        if let Some(b) = self.cached(id) {
            return Ok(b);
        }
        let replies = self
            .session
            .get(keys::blob(run, id))
            .timeout(FETCH_TIMEOUT)
            .wait()
            .map_err(|e| format!("cannot ask for blob {id}: {e}"))?;
        let mut last = format!("no learner answered for blob {id}");
        while let Ok(reply) = replies.recv() {
            let sample = match reply.result() {
                Ok(s) => s,
                Err(e) => {
                    last =
                        format!("blob {id}: the learner answered {}", String::from_utf8_lossy(&e.payload().to_bytes()));
                    continue;
                }
            };
            match messages::decode::<Blob>(&sample.payload().to_bytes(), messages::MAX_BLOB_BYTES, Some(run)) {
                Ok((_, b)) if b.id == id && BlobId::of(&b.values) == id => {
                    let values: Arc<[f32]> = b.values.into();
                    self.cache.lock().unwrap().insert(id, values.clone());
                    return Ok(values);
                }
                Ok(_) => last = format!("blob {id}: the reply does not hash to its address"),
                Err(e) => last = format!("blob {id}: {e}"),
            }
        }
        Err(last)
    }
}
