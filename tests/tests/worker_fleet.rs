//! What an orchestrator sees of a worker: it waits for its router and says so, stops on SIGTERM
//! even then, logs when it connects, loses and regains the router, and exits 0 (stopped), 1
//! (failed while serving) or 2 (refused to start).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use aerl_tests::{bin, free_port, scratch, signal, wait_for};

fn worker(port: u16, log: &Path) -> Child {
    Command::new(bin("aerl-worker"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--slots", "1"])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap()
}

/// A learner on `port` with no local worker, running long enough for the test.
fn learner(dir: &Path, port: u16, name: &str) -> Child {
    Command::new(bin("aerl"))
        .args(["train", "--preset", "es", "--env", "Swimmer-v5", "--generations", "100000", "--set", "hidden=8"])
        .args(["--local-workers", "0", "--listen", &format!("tcp/127.0.0.1:{port}"), "--run-dir"])
        .arg(dir.join(name))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join(format!("{name}.log"))).unwrap())
        .spawn()
        .unwrap()
}

fn log(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

#[test]
fn a_worker_waits_for_its_router_and_still_stops_on_sigterm() {
    let dir = scratch("fleet-wait");
    let path = dir.join("worker.log");
    let mut w = worker(free_port(), &path);
    assert!(
        wait_for(Duration::from_secs(15), || log(&path).contains("no answer from the router after")),
        "the worker did not say it is waiting:\n{}",
        log(&path)
    );
    assert!(log(&path).contains("waiting until the learner's router answers"), "{}", log(&path));
    signal(w.id(), 15);
    assert!(wait_for(Duration::from_secs(5), || w.try_wait().unwrap().is_some()), "a connecting worker ignored SIGTERM");
    assert_eq!(w.wait().unwrap().code(), Some(0), "{}", log(&path));
}

#[test]
fn a_worker_logs_when_it_connects_loses_and_regains_its_router() {
    let dir = scratch("fleet-link");
    let port = free_port();
    let path = dir.join("worker.log");
    let mut w = worker(port, &path);
    let mut first = learner(&dir, port, "first");
    assert!(wait_for(Duration::from_secs(30), || log(&path).contains("connected to the router")), "{}", log(&path));
    signal(first.id(), 9);
    first.wait().unwrap();
    assert!(wait_for(Duration::from_secs(30), || log(&path).contains("lost the router")), "the worker did not notice:\n{}", log(&path));
    let mut second = learner(&dir, port, "second");
    assert!(
        wait_for(Duration::from_secs(40), || log(&path).contains("reconnected to the router")),
        "the worker did not say it is back:\n{}",
        log(&path)
    );
    // And it serves the new learner.
    assert!(
        wait_for(Duration::from_secs(30), || std::fs::read_to_string(dir.join("second/metrics.jsonl")).is_ok_and(|m| m.lines().count() >= 2)),
        "the second learner got no results:\n{}",
        log(&dir.join("second.log"))
    );
    signal(w.id(), 15);
    assert!(wait_for(Duration::from_secs(10), || w.try_wait().unwrap().is_some()));
    assert_eq!(w.wait().unwrap().code(), Some(0));
    signal(second.id(), 9);
    second.wait().unwrap();
}

#[test]
fn a_worker_refuses_bad_input_with_exit_status_2() {
    for args in [vec!["--connect", "tcp/127.0.0.1:1", "--assets", "/nonexistent-aerl-assets"], vec![], vec!["--connect", "tcp/127.0.0.1:1", "--slots", "0"]] {
        let out = Command::new(bin("aerl-worker")).args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "aerl-worker {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(!out.stderr.is_empty(), "aerl-worker {args:?} said nothing");
    }
}
