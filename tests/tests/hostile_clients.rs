//! Attacks on a run by clients that speak the protocol, each checked against the one checker that
//! matters: the attacked run's algorithm rows equal an undisturbed run's.
//!
//! - strangers (no credential, a wrong password, another cluster's credential) are refused at the
//!   door of the embedded default, and a --listen open to other hosts without credentials is
//!   refused before anything starts;
//! - a client holding one worker's credential cannot answer another worker's tasks (with results
//!   that pass every content check), forge its refusals, read its tasks or take its name; the
//!   workers it may run under its own identity, one answering every task with an invalid
//!   result and one advertising 1024 slots and answering nothing, are set aside and named;
//! - oversized messages to the learner and to a worker are dropped before they are copied (and
//!   counted), and neither process's memory grows with them.

use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aerl_node::credentials::Credential;
use aerl_proto::PROTOCOL_VERSION;
use aerl_proto::keys::WorkerAd;
use aerl_proto::messages::{self, Outcome, TaskResult, TaskSpec, Transitions};
use aerl_tests::runs::{Remote, client, client_within, config, finish, learner, run_local, trusted};
use aerl_tests::{algorithm_rows, bin, free_port, metrics, scratch, signal, wait_for};
use aerl_worker::envs::env_set_id;
use zenoh::Wait;
use zenoh::qos::CongestionControl;

/// The liveliness token of a worker named `name` with `slots`, of this release.
fn token(name: &str, slots: usize) -> String {
    WorkerAd { worker: name.into(), version: PROTOCOL_VERSION, env_set: env_set_id(), slots }.key()
}

/// What `log` says, or nothing.
fn read(log: &Path) -> String {
    std::fs::read_to_string(log).unwrap_or_default()
}

#[test]
fn strangers_are_refused_at_the_door_of_the_embedded_default() {
    let dir = scratch("door");
    let cfg = config(&dir, "aesac", "Hopper-v5", 5, "");
    let reference = run_local(&dir, &cfg, "clean", 1);

    let port = free_port();
    let run = dir.join("knocked");
    let log = run.with_extension("log");
    let listen = format!("tcp/127.0.0.1:{port}");
    let child = learner(&cfg, &run, &["--local-workers", "1", "--listen", &listen]);
    assert!(wait_for(Duration::from_secs(60), || !metrics(&run).is_empty()), "no progress:\n{}", read(&log));
    assert!(client(port, None, 3000).is_err(), "a client without a credential got in");
    let guess = Credential::generate("local0").unwrap();
    let path = dir.join("guess.cred");
    aerl_node::credentials::write_private(&path, &guess.line()).unwrap();
    assert!(client(port, Some(&Credential::read(&path).unwrap()), 3000).is_err(), "a guessed password got in");
    let other = Remote::new(&dir.join("other-cluster"), 1);
    let foreign = Credential::read(&other.workers[0]).unwrap();
    assert!(client(port, Some(&foreign), 3000).is_err(), "another cluster's credential got in");
    finish(child, &log, Duration::from_secs(240));
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "knocking at the door changed the run");

    // Open to other hosts with no credentials: refused before anything starts.
    let open = dir.join("open");
    let out = Command::new(bin("aerl"))
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(&open)
        .args(["--local-workers", "0", "--listen", "tcp/0.0.0.0:0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("aerl credentials") && err.contains("--trust-network-without-auth"), "{err}");
    assert!(!open.exists(), "a refused run created its directory");
}

/// The id of the worker whose log is `log` (its "worker ready" line), once it is there.
fn worker_id(log: &Path) -> Option<String> {
    let text = read(log);
    let line = text.lines().find(|l| l.contains("worker ready"))?;
    let at = line.find("worker=")? + "worker=".len();
    Some(line[at..].chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '-').collect())
}

#[test]
fn a_client_with_one_workers_credential_can_neither_answer_for_another_nor_stall_the_run() {
    let dir = scratch("hostile-workers");
    let cfg = config(&dir, "aesac", "Hopper-v5", 6, "task_timeout_s = 3.0\n");
    let reference = run_local(&dir, &cfg, "clean", 1);

    let remote = Remote::new(&dir, 2);
    let run = dir.join("attacked");
    let log = run.with_extension("log");
    let child = learner(&cfg, &run, &remote.args());
    let wlog = dir.join("worker.log");
    // The attacker holds worker1's credential, and is in before the honest worker (a short run
    // could otherwise end before it connects).
    let cred = Credential::read(&remote.workers[1]).unwrap();
    let z = client_within(remote.port, Some(&cred), Duration::from_secs(60)).expect("worker1 is refused");
    let (liar, sink) = ("worker1-aaaaaaaaaaaa", "worker1-bbbbbbbbbbbb");

    // Its liar answers every task at once with a well-formed result that fails its content check.
    let run_id: Arc<Mutex<Option<String>>> = Arc::default();
    let told: Arc<Mutex<u32>> = Arc::default();
    let (z2, seen_run, counter) = (z.clone(), run_id.clone(), told.clone());
    let _liar_tasks = z
        .declare_subscriber(format!("aerl/*/task/{liar}"))
        .callback(move |sample| {
            let Ok((run, spec)) = messages::decode::<TaskSpec>(&sample.payload().to_bytes(), 1 << 20, None) else {
                return;
            };
            *seen_run.lock().unwrap() = Some(run.clone());
            let outcome =
                Outcome::Done { fitness: f64::NAN, steps: 10, terminated: false, transitions: None, seconds: 0.1 };
            let lie = TaskResult { task: spec.id, worker: liar.into(), outcome };
            let _ = z2.put(format!("aerl/{run}/result/{liar}"), messages::encode(&run, &lie).unwrap()).wait();
            *counter.lock().unwrap() += 1;
        })
        .wait()
        .unwrap();
    let _liar = z.liveliness().declare_token(token(liar, 4)).wait().unwrap();
    // Its sink claims 1024 slots and answers nothing.
    let _sink = z.liveliness().declare_token(token(sink, 1024)).wait().unwrap();
    // Beyond its identity: another worker's name, and everyone's tasks.
    let _impostor = z.liveliness().declare_token(token("worker0-cccccccccccc", 1024)).wait();
    let others: Arc<Mutex<u32>> = Arc::default();
    let o = others.clone();
    let _snoop = z
        .declare_subscriber("aerl/*/task/*")
        .callback(move |sample| {
            if !sample.key_expr().as_str().contains("/task/worker1-") {
                *o.lock().unwrap() += 1;
            }
        })
        .wait();
    let mut w = remote.worker(0, 0, &wlog);

    // Results for every task the run may issue, under the real worker's name, that pass every
    // content check (with and without transitions of Hopper's shapes), and its refusals.
    let forged = |id: u64, worker: &str, record: bool| {
        let t = record.then(|| Transitions {
            obs_dim: 11,
            act_dim: 3,
            obs: vec![0.0; 5 * 11],
            act: vec![0.0; 5 * 3],
            reward: vec![1.0; 5],
            next_obs: vec![0.0; 5 * 11],
            terminated: vec![false; 5],
        });
        let outcome = Outcome::Done { fitness: 1e6, steps: 5, terminated: false, transitions: t, seconds: 0.1 };
        TaskResult { task: id, worker: worker.into(), outcome }
    };
    let mut rounds = 0;
    while metrics(&run).len() < 6 && rounds < 2000 {
        rounds += 1;
        std::thread::sleep(Duration::from_millis(300));
        let (Some(run_id), Some(real)) = (run_id.lock().unwrap().clone(), worker_id(&wlog)) else { continue };
        for id in 0..300u64 {
            for record in [false, true] {
                let key = format!("aerl/{run_id}/result/{real}");
                let _ = z.put(&key, messages::encode(&run_id, &forged(id, &real, record)).unwrap()).wait();
            }
            let refusal = |worker: &str| TaskResult {
                task: id,
                worker: worker.into(),
                outcome: Outcome::Refused { reason: "forged".into() },
            };
            let _ = z
                .put(format!("aerl/{run_id}/result/{real}"), messages::encode(&run_id, &refusal(&real)).unwrap())
                .wait();
        }
    }
    finish(child, &log, Duration::from_secs(240));
    signal(w.id(), libc::SIGTERM);
    let _ = w.wait();
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "a client with a worker's credential changed the run");
    let said = read(&log);
    for (name, why) in [(liar, "invalid result"), (sink, "timed out")] {
        assert!(
            said.lines().any(|l| l.contains("no longer using this worker") && l.contains(name) && l.contains(why)),
            "the learner did not set {name} aside for its {why}:\n{said}"
        );
    }
    assert!(!said.contains("worker0-cccccccccccc"), "the attacker's token under another worker's name got in:\n{said}");
    assert_eq!(*others.lock().unwrap(), 0, "the attacker read another worker's tasks");
    assert!(*told.lock().unwrap() >= 3, "the liar was never given a task, so nothing was tested");
    let last = metrics(&run).pop().unwrap();
    assert!(last["rejected_invalid"].as_u64().unwrap() >= 3, "the lies were not counted: {last:?}");
}

/// Peak resident memory of process `pid` so far, in bytes (`VmHWM`).
fn peak_rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("no VmHWM in /proc/PID/status");
    kb << 10
}

#[test]
fn oversized_messages_are_dropped_before_they_are_copied() {
    let dir = scratch("oversized");
    let cfg = config(&dir, "aesac", "Hopper-v5", 8, "");
    let reference = run_local(&dir, &cfg, "clean", 1);

    let port = free_port();
    let run = dir.join("flooded");
    let log = run.with_extension("log");
    // On a network trusted without credentials, so that the flood reaches the worker too (behind
    // the door, only the learner may send a worker anything).
    let wlog = dir.join("worker.log");
    // Slow episodes: the run outlasts the flood.
    let (child, mut w) = trusted(&cfg, &run, port, 20_000, &wlog);
    let z = client_within(port, None, Duration::from_secs(60)).unwrap();
    let seen: Arc<Mutex<Option<(String, String)>>> = Arc::default();
    let s = seen.clone();
    let _tasks = z
        .declare_subscriber("aerl/*/task/*")
        .callback(move |sample| {
            let parts: Vec<String> = sample.key_expr().as_str().split('/').map(String::from).collect();
            *s.lock().unwrap() = Some((parts[1].clone(), parts[3].clone()));
        })
        .wait()
        .unwrap();
    assert!(wait_for(Duration::from_secs(60), || !metrics(&run).is_empty()), "no progress");
    let (run_id, worker_id) = seen.lock().unwrap().clone().expect("no task was seen");
    let (learner_before, worker_before) = (peak_rss(child.id()), peak_rss(w.id()));

    // Blocking puts, so that Zenoh's congestion control does not drop the flood on the way.
    let put = |key: String, bytes: Vec<u8>| z.put(key, bytes).congestion_control(CongestionControl::Block).wait();
    // Just past the protocol's limits: Zenoh delivers them, AERL drops them unread and counts them.
    for _ in 0..5 {
        put(format!("aerl/{run_id}/result/{worker_id}"), vec![7u8; messages::MAX_RESULT_BYTES + 1]).unwrap();
        put(format!("aerl/{run_id}/task/{worker_id}"), vec![7u8; 64 << 10]).unwrap();
    }
    // Far past them: Zenoh itself drops each before reassembling it (its default would take 1 GiB).
    for _ in 0..3 {
        let _ = put(format!("aerl/{run_id}/result/{worker_id}"), vec![9u8; 200 << 20]);
        let _ = put(format!("aerl/{run_id}/task/{worker_id}"), vec![9u8; 200 << 20]);
    }
    std::thread::sleep(Duration::from_secs(2));
    let grew = |before: u64, pid: u32| peak_rss(pid).saturating_sub(before);
    let (learner_grew, worker_grew) = (grew(learner_before, child.id()), grew(worker_before, w.id()));
    eprintln!("peak memory under the flood: learner +{} MiB, worker +{} MiB", learner_grew >> 20, worker_grew >> 20);

    finish(child, &log, Duration::from_secs(240));
    signal(w.id(), libc::SIGTERM);
    let _ = w.wait();
    assert!(learner_grew < 100 << 20, "the learner's peak memory grew by {} MiB under the flood", learner_grew >> 20);
    assert!(worker_grew < 100 << 20, "the worker's peak memory grew by {} MiB under the flood", worker_grew >> 20);
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "the flood changed the run");
    let last = metrics(&run).pop().unwrap();
    assert!(last["rejected_oversized"].as_u64().unwrap() >= 5, "the oversized results were not counted: {last:?}");
    assert!(
        read(&wlog).contains("dropping a task message: oversized"),
        "the worker did not drop the oversized tasks:\n{}",
        read(&wlog)
    );
}

#[test]
fn under_verification_a_worker_giving_wrong_valid_results_is_caught_named_and_changes_nothing() {
    let dir = scratch("verify");
    let reference = run_local(&dir, &config(&dir, "aesac", "Hopper-v5", 6, ""), "clean", 1);
    let dir = dir.join("verified");
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = config(&dir, "aesac", "Hopper-v5", 6, "verify_fraction = 0.25\ntask_timeout_s = 30.0\n");
    let remote = Remote::new(&dir, 3);
    let run = dir.join("run");
    let log = run.with_extension("log");
    let child = learner(&cfg, &run, &remote.args());
    // The liar, under worker2's credential: every task answered at once with a result that passes
    // every content check (a plausible return, steps, transitions of Hopper's shapes), and is wrong.
    let cred = Credential::read(&remote.workers[2]).unwrap();
    let z = client_within(remote.port, Some(&cred), Duration::from_secs(60)).unwrap();
    let liar = "worker2-dddddddddddd";
    let (z2, told) = (z.clone(), Arc::new(Mutex::new(0u32)));
    let counter = told.clone();
    let _tasks = z
        .declare_subscriber(format!("aerl/*/task/{liar}"))
        .callback(move |sample| {
            let Ok((run, spec)) = messages::decode::<TaskSpec>(&sample.payload().to_bytes(), 1 << 20, None) else {
                return;
            };
            let (o, a, n) = (spec.layout.obs_dim, spec.layout.act_dim, 7);
            let transitions = spec.episode.record.then(|| Transitions {
                obs_dim: o,
                act_dim: a,
                obs: vec![0.0; n * o],
                act: vec![0.0; n * a],
                reward: vec![1.0; n],
                next_obs: vec![0.0; n * o],
                terminated: vec![false; n],
            });
            let outcome = Outcome::Done { fitness: 7.0, steps: n as u32, terminated: false, transitions, seconds: 0.1 };
            let lie = TaskResult { task: spec.id, worker: liar.into(), outcome };
            let _ = z2.put(format!("aerl/{run}/result/{liar}"), messages::encode(&run, &lie).unwrap()).wait();
            *counter.lock().unwrap() += 1;
        })
        .wait()
        .unwrap();
    let _token = z.liveliness().declare_token(token(liar, 2)).wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let mut honest = [remote.worker(0, 0, &dir.join("w0.log")), remote.worker(1, 0, &dir.join("w1.log"))];
    finish(child, &log, Duration::from_secs(240));
    for w in &mut honest {
        signal(w.id(), libc::SIGTERM);
        let _ = w.wait();
    }
    assert!(*told.lock().unwrap() >= 1, "the liar was never given a task, so nothing was tested");
    assert_eq!(algorithm_rows(&run), algorithm_rows(&reference), "the liar's results changed the run");
    let said = read(&log);
    assert!(
        said.lines().any(|l| l.contains("caught a worker giving wrong results") && l.contains(liar)),
        "the learner did not name the liar:\n{said}"
    );
    let rows = metrics(&run);
    let last = rows.last().unwrap();
    assert_eq!(last["workers_caught"], 1, "{last:?}");
    assert_eq!(last["caught_workers"], serde_json::json!([liar]), "{last:?}");
    let episodes: u64 = rows.iter().map(|r| r["fitness"].as_array().unwrap().len() as u64).sum();
    eprintln!(
        "verify_fraction 0.25: {} episodes run again to verify, beside {episodes} population episodes",
        last["verified"]
    );
    assert!(last["verified"].as_u64().unwrap() >= 1);
}
