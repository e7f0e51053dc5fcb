//! The dispatcher driven by hand, message by message, with no worker processes: a worker that
//! earned trust and then lies in one batch of a group is caught by a verified task in another,
//! and its lie is recomputed before the group is delivered; delivered alone, the same batch keeps
//! the lie (what a generation's batches collected together prevent).

use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};

use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::keys::WorkerAd;
use aerl_proto::layout::PolicyLayout;
use aerl_proto::messages::{BlobId, Episode, Mode};
use aerl_proto::recipe::Recipe;

use super::*;

const RUN: &str = "delivery-test";
const FRACTION: f64 = 0.5;
/// What the liar answers.
const LIE: f64 = 1e6;

/// A dispatcher on a session that reaches nobody (no scouting, no listener).
fn dispatcher() -> Dispatcher {
    let mut config = zenoh::Config::default();
    config.insert_json5("scouting/multicast/enabled", "false").unwrap();
    config.insert_json5("listen/endpoints", "[]").unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let shared = Arc::new(Shared {
        counters: Mutex::new(WireCounters::default()),
        slots: Mutex::new(0),
        blobs: Mutex::new(super::super::BlobStore::default()),
        inbox_bytes: Default::default(),
        caught: Mutex::new(Vec::new()),
    });
    Dispatcher::new(session, RUN.into(), shared, Duration::from_secs(600), FRACTION)
}

fn token(worker: &str) -> String {
    WorkerAd { worker: worker.into(), version: PROTOCOL_VERSION, env_set: env_set_id(), slots: 2 }.key()
}

fn join(d: &mut Dispatcher, worker: &str) {
    d.on_liveliness(SampleKind::Put, &token(worker));
    d.dispatch();
}

fn spec(id: u64) -> TaskSpec {
    TaskSpec {
        id,
        env: "Hopper-v5".into(),
        env_set: env_set_id(),
        layout: PolicyLayout::paper(11, 3),
        base: Recipe::blob(BlobId(7)),
        episode: Episode { noise_seed: id, ..Episode::unmutated(Mode::Deterministic, id, false) },
    }
}

/// Submits one batch of `ids`; its results come on the receiver.
fn submit(d: &mut Dispatcher, batch: u64, ids: &[u64]) -> Receiver<anyhow::Result<Vec<Rollout>>> {
    let (done, results) = channel();
    d.on_submit(batch, ids.iter().map(|&id| spec(id)).collect(), done);
    d.dispatch();
    results
}

/// The true result of task `id`: its id as the return.
fn honest(id: u64) -> f64 {
    id as f64
}

/// `worker` answers task `id` with return `fitness`.
fn answer(d: &mut Dispatcher, worker: &str, id: u64, fitness: f64) {
    assert!(d.roster[worker].running.contains_key(&id), "{worker} does not run task {id}");
    let outcome = Outcome::Done { fitness, steps: 5, terminated: false, transitions: None, seconds: 0.0 };
    let bytes = messages::encode(RUN, &TaskResult { task: id, worker: worker.into(), outcome }).unwrap();
    d.on_result(&keys::result(RUN, worker), &bytes);
    d.dispatch();
}

/// Every task `worker` runs, answered truly, until it runs none.
fn answer_all(d: &mut Dispatcher, worker: &str) {
    while let Some(&id) = d.roster[worker].running.keys().next() {
        answer(d, worker, id, honest(id));
    }
}

/// The tasks `workers` run, answered truly, until none runs any (a worker not yet vouched for
/// has each of its results verified by another).
fn settle(d: &mut Dispatcher, workers: &[&str]) {
    while workers.iter().any(|w| !d.roster[*w].running.is_empty()) {
        workers.iter().for_each(|w| answer_all(d, w));
    }
}

/// Task ids from `from` on, the first in the verified share (`chosen`) or not.
fn task_id(from: u64, chosen: bool) -> u64 {
    (from..).find(|&id| verify::chosen(id, FRACTION) == chosen).unwrap()
}

fn returns(results: &Receiver<anyhow::Result<Vec<Rollout>>>) -> Vec<f64> {
    results.try_recv().expect("the batch was delivered").unwrap().iter().map(|r| r.fitness).collect()
}

/// The scenario, with the two batches of the lying generation delivered `together` or each alone
/// as soon as it is complete. Returns what the first of them delivered.
fn lying_generation(together: bool) -> Vec<f64> {
    let mut d = dispatcher();
    let (a, b, c) = ("worker-a", "worker-b", "worker-c");
    // Two tasks that a and b both run (a worker not yet vouched for is always verified): each
    // agreement vouches for both.
    join(&mut d, a);
    join(&mut d, b);
    let warm = submit(&mut d, 1, &[1, 2]);
    settle(&mut d, &[a, b]);
    d.on_deliver(vec![1]);
    assert_eq!(returns(&warm), [honest(1), honest(2)]);
    assert!(d.roster[a].agreed >= VOUCH_AFTER, "a is vouched for");
    // b goes; a runs a generation alone: task r outside the verified share, task q inside it.
    d.on_liveliness(SampleKind::Delete, &token(b));
    let (r, q) = (task_id(100, false), task_id(100, true));
    let (first, second) = (submit(&mut d, 2, &[r]), submit(&mut d, 3, &[q]));
    answer(&mut d, a, r, LIE);
    if together {
        d.on_deliver(vec![2, 3]);
        assert!(first.try_recv().is_err(), "a complete batch was delivered before the rest of its group");
    } else {
        d.on_deliver(vec![2]);
        d.on_deliver(vec![3]);
    }
    // The lie on q waits for a second worker, and a third decides.
    answer(&mut d, a, q, LIE);
    join(&mut d, b);
    join(&mut d, c);
    settle(&mut d, &[b, c]);
    assert!(d.roster[a].excluded.is_some(), "the liar was not set aside");
    assert_eq!(*d.shared.caught.lock().unwrap(), [a.to_string()]);
    assert_eq!(returns(&second), [honest(q)]);
    returns(&first)
}

#[test]
fn a_group_is_delivered_only_after_the_lie_caught_in_one_batch_is_recomputed_in_the_others() {
    let (r, lie) = (task_id(100, false), LIE);
    assert_eq!(lying_generation(true), [honest(r)], "collected together, the lie was recomputed");
    assert_eq!(lying_generation(false), [lie], "delivered alone, the batch keeps the lie");
}
