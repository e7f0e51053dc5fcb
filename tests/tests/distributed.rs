//! The distributed runtime end to end: `aerl train` and `aerl-worker` processes on loopback.
//!
//! - the two-process run (learner + 1 worker) trains `aesac` on InvertedPendulum-v5 and improves;
//! - 1 and 3 workers give the same per-generation fitness and ranking (`es`, `aesac`), and the
//!   same as the in-process evaluator;
//! - a worker SIGKILLed mid-generation, a time with no worker at all, and workers joining
//!   mid-run leave the results identical to an undisturbed run's;
//! - bad messages injected from another Zenoh client change nothing and are counted.
//!
//! The attacks of hostile workers (well-formed but wrong answers, tasks never answered, floods)
//! are `hostile_clients.rs`'s.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aerl_proto::messages::{self, Outcome, TaskResult, TaskSpec, Transitions};
use aerl_tests::runs::{Remote, client, config, finish, learner, run_local, trusted};
use aerl_tests::{algorithm_rows, assets, free_port, metrics, scratch, signal, wait_for};
use zenoh::Wait;

#[test]
fn learner_and_one_worker_train_aesac_and_improve() {
    // The learning smoke test's network (64 wide) and warm-up (1,000 steps); InvertedPendulum's
    // best individual goes from ~10 to ~90 within 16 generations here (~30 s on 2 cores).
    let dir = scratch("two-process");
    let cfg = config(
        &dir,
        "aesac",
        "InvertedPendulum-v5",
        16,
        "hidden = 64\nstart_steps = 1000\nsac_updates_per_phase = 1000\nbatch_size = 256\ndirection_steps = 100\n",
    );
    let run = run_local(&dir, &cfg, "run", 1);
    let rows = metrics(&run);
    assert_eq!(rows.len(), 16);
    let best = |r: &serde_json::Map<String, serde_json::Value>| r["best_fitness"].as_f64().unwrap();
    let first = best(&rows[0]);
    let last: f64 = rows[13..].iter().map(best).sum::<f64>() / 3.0;
    assert!(rows.iter().all(|r| r["workers"] == 1), "the run did not see exactly one worker slot");
    assert!(rows.last().unwrap()["sac_updates"].as_u64().unwrap() > 0, "SAC never trained");
    assert!(
        last > 2.0 * first && last > 40.0,
        "no improvement: best {first} in generation 0, {last} over the last three"
    );
}

#[test]
fn one_and_three_workers_give_the_same_run_as_in_process() {
    let dir = scratch("reproducible");
    // aesac with the paper's network and batch on HalfCheetah: the update's big products, its
    // two lanes and the workers' rollouts all share the machine's cores.
    for (preset, env, extra) in
        [("es", "Hopper-v5", ""), ("aesac", "HalfCheetah-v5", "hidden = 256\nbatch_size = 256\n")]
    {
        let cfg = config(&dir, preset, env, 5, extra);
        let one = run_local(&dir, &cfg, &format!("{preset}-1"), 1);
        let three = run_local(&dir, &cfg, &format!("{preset}-3"), 3);
        let (a, b) = (algorithm_rows(&one), algorithm_rows(&three));
        assert_eq!(a.len(), 5);
        assert_eq!(a, b, "{preset}: 1 and 3 workers differ");
        assert!(metrics(&three).iter().all(|r| r["workers"] == 3));
        // The same as the in-process evaluator, through the library.
        let c = aerl_master::config::Config::from_file(&cfg).unwrap();
        let ev =
            aerl_master::runtime::evaluator::InProcess::new(c.env_id().unwrap(), c.layout().unwrap(), &assets(), 2)
                .unwrap();
        let local = dir.join(format!("{preset}-inprocess"));
        let mut t =
            aerl_master::trainer::Trainer::new(c, aerl_master::learner::prepare("cpu").unwrap(), ev, Some(&local))
                .unwrap();
        assert!(t.run(&aerl_node::signals::Stop::new(), |_| {}).unwrap());
        assert_eq!(algorithm_rows(&local), a, "{preset}: Zenoh workers and the in-process evaluator differ");
    }
}

#[test]
fn killed_and_joining_workers_and_no_workers_leave_the_run_unchanged() {
    let dir = scratch("faults");
    let cfg = config(&dir, "aesac", "Hopper-v5", 8, "");
    let reference = run_local(&dir, &cfg, "undisturbed", 1);

    let remote = Remote::new(&dir, 3);
    let run = dir.join("disturbed");
    let log = run.with_extension("log");
    let child = learner(&cfg, &run, &remote.args());
    let mut a = remote.worker(0, 3000, &dir.join("a.log"));
    assert!(wait_for(Duration::from_secs(60), || metrics(&run).len() >= 2), "no progress with worker a");
    // SIGKILL mid-generation: its task is lost and must be re-issued.
    signal(a.id(), libc::SIGKILL);
    a.wait().unwrap();
    // With no worker at all the learner waits.
    std::thread::sleep(Duration::from_secs(2));
    let stalled = metrics(&run).len();
    std::thread::sleep(Duration::from_millis(2500));
    assert_eq!(metrics(&run).len(), stalled, "generations finished with no worker connected");
    assert!(stalled < 8, "the run finished before the fault");
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("worker left"), "the learner did not notice the killed worker:\n{said}");
    assert!(said.contains("no workers: waiting"), "the learner did not say it waits for workers:\n{said}");
    // Workers join mid-run: one now, another a generation later.
    let mut b = remote.worker(1, 200, &dir.join("b.log"));
    assert!(wait_for(Duration::from_secs(60), || metrics(&run).len() > stalled), "no progress after worker b joined");
    let mut c = remote.worker(2, 200, &dir.join("c.log"));
    finish(child, &log, Duration::from_secs(240));
    for w in [&mut b, &mut c] {
        signal(w.id(), libc::SIGTERM);
        assert!(
            wait_for(Duration::from_secs(10), || w.try_wait().unwrap().is_some()),
            "a worker did not stop on SIGTERM"
        );
        assert!(w.wait().unwrap().success(), "a worker exited badly on SIGTERM");
    }
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "faults changed the run");
    let last = metrics(&run).pop().unwrap();
    assert!(last["reissued"].as_u64().unwrap() >= 1, "the killed worker's task was never re-issued: {last:?}");
    assert_eq!(last["workers"], 2);
}

/// Task messages the injector saw: (run, worker, spec).
type Seen = Arc<Mutex<Vec<(String, String, TaskSpec)>>>;

#[test]
fn bad_messages_from_another_client_change_nothing() {
    let dir = scratch("bad-input");
    let cfg = config(&dir, "aesac", "Hopper-v5", 6, "");
    let reference = run_local(&dir, &cfg, "clean", 1);

    // On a network trusted without credentials, so that the intruder gets in: the checks behind
    // the door are what is tested here (the door is `hostile_clients.rs`'s).
    let port = free_port();
    let run = dir.join("attacked");
    let log = run.with_extension("log");
    let (mut child, mut w) = trusted(&cfg, &run, port, 2000, &dir.join("worker.log"));

    // The intruder: a plain Zenoh client on the learner's router that watches the tasks.
    let z = client(port, None, 10_000).unwrap();
    let seen: Seen = Arc::default();
    let s = seen.clone();
    let _tasks = z
        .declare_subscriber("aerl/*/task/*")
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let parts: Vec<&str> = key.split('/').collect();
            if let Ok((run, spec)) = messages::decode::<TaskSpec>(&sample.payload().to_bytes(), 1 << 20, None) {
                s.lock().unwrap().push((run, parts[3].to_string(), spec));
            }
        })
        .wait()
        .unwrap();
    let _junk_token = z.liveliness().declare_token("aerl/workers/not-a-worker").wait().unwrap();

    let mut attacked = BTreeSet::new();
    let mut rounds = 0;
    while child.try_wait().unwrap().is_none() && rounds < 400 {
        std::thread::sleep(Duration::from_millis(50));
        let tasks = seen.lock().unwrap().clone();
        let Some((run_id, worker_id, _)) = tasks.last().cloned() else { continue };
        rounds += 1;
        let result_key = format!("aerl/{run_id}/result/{worker_id}");
        let put = |key: &str, bytes: Vec<u8>| z.put(key, bytes).wait().unwrap();
        let done = |task: u64, fitness: f64, transitions: Option<Transitions>| TaskResult {
            task,
            worker: worker_id.clone(),
            outcome: Outcome::Done { fitness, steps: 10, terminated: false, transitions, seconds: 0.5 },
        };
        // Garbage, and to the worker: garbage, a task of another protocol version, a task of
        // another environment set (it refuses them; the refusal is a result for a task this run never
        // issued).
        put(&result_key, (0..200u32).map(|i| (i * 37 + rounds) as u8).collect());
        let task_key = format!("aerl/{run_id}/task/{worker_id}");
        put(&task_key, vec![0xff; 64]);
        if rounds == 1 {
            let mut foreign = tasks[0].2.clone();
            foreign.id = u64::MAX / 3;
            put(&task_key, aerl_proto::codec::encode(&(aerl_proto::PROTOCOL_VERSION + 1, &run_id, &foreign)).unwrap());
            foreign.env_set ^= 1;
            put(&task_key, messages::encode(&run_id, &foreign).unwrap());
        }
        // Another protocol version; another run; an unknown task; a finished task; oversized.
        put(
            &result_key,
            aerl_proto::codec::encode(&(aerl_proto::PROTOCOL_VERSION + 1, &run_id, &done(0, 1.0, None))).unwrap(),
        );
        put(&result_key, messages::encode("rother", &done(tasks[0].2.id, 1e9, None)).unwrap());
        put(&result_key, messages::encode(&run_id, &done(u64::MAX / 2, 1e9, None)).unwrap());
        if !metrics(&run).is_empty() {
            // Task 0 belongs to generation 0, which is over once its row is written.
            put(&result_key, messages::encode(&run_id, &done(0, 1e9, None)).unwrap());
        }
        if rounds % 20 == 1 {
            put(&result_key, vec![0u8; messages::MAX_RESULT_BYTES + 1]);
        }
        // Results under a name no task went to (invalid answers from the worker a task runs on
        // are `hostile_clients.rs`'s liar).
        for (_, _, spec) in tasks.iter().rev().take(3) {
            if !attacked.insert(spec.id) {
                continue;
            }
            let forged = TaskResult { worker: "intruder".into(), ..done(spec.id, 1e9, None) };
            put(&format!("aerl/{run_id}/result/intruder"), messages::encode(&run_id, &forged).unwrap());
        }
    }
    finish(child, &log, Duration::from_secs(240));
    signal(w.id(), libc::SIGTERM);
    let _ = w.wait();
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "injected messages changed the run");
    let last = metrics(&run).pop().unwrap();
    for counter in
        ["rejected_malformed", "rejected_oversized", "rejected_version", "rejected_run", "rejected_unknown_task"]
    {
        assert!(last[counter].as_u64().unwrap() >= 1, "{counter} was never counted: {last:?}");
    }
    assert!(last["duplicates"].as_u64().unwrap() >= 1, "a result for a finished task was not ignored as such");
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("rejected"), "no log line for the rejected messages");
    let worker_said = std::fs::read_to_string(dir.join("worker.log")).unwrap();
    assert!(worker_said.contains("dropping a bad task message"), "the worker did not log the bad task:\n{worker_said}");
    assert!(
        worker_said.contains("refusing a task: protocol version"),
        "the worker did not refuse another version:\n{worker_said}"
    );
    assert!(
        worker_said.contains("refusing task: environment set"),
        "the worker did not refuse another environment set:\n{worker_said}"
    );
}

#[test]
fn a_stalled_worker_times_out_and_its_task_is_reissued() {
    let dir = scratch("stall");
    let cfg = config(&dir, "es", "Hopper-v5", 6, "task_timeout_s = 2.0\n");
    let reference = run_local(&dir, &cfg, "undisturbed", 1);
    let remote = Remote::new(&dir, 2);
    let run = dir.join("stalled");
    let log = run.with_extension("log");
    let child = learner(&cfg, &run, &remote.args());
    let mut a = remote.worker(0, 3000, &dir.join("a.log"));
    let mut b = remote.worker(1, 3000, &dir.join("b.log"));
    assert!(wait_for(Duration::from_secs(60), || !metrics(&run).is_empty()), "no progress");
    // SIGSTOP: the worker keeps its connection and its token, and answers nothing.
    signal(a.id(), libc::SIGSTOP);
    finish(child, &log, Duration::from_secs(240));
    signal(a.id(), libc::SIGCONT);
    for w in [&mut a, &mut b] {
        signal(w.id(), libc::SIGTERM);
        let _ = w.wait();
    }
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "a stalled worker changed the run");
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(said.contains("timed out"), "no time-out was logged:\n{said}");
    assert!(metrics(&run).pop().unwrap()["reissued"].as_u64().unwrap() >= 1);
}
