//! What an orchestrator sees of a worker: it waits for its router and says so, stops on SIGTERM
//! even then, logs when it connects, loses and regains the router, and exits 0 (stopped), 1
//! (failed while serving) or 2 (refused to start).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use aerl_tests::runs::{Remote, worker};
use aerl_tests::{Process, bin, free_port, scratch, signal, wait_for};

/// A learner open to `remote`'s workers, running long enough for the test.
fn learner(dir: &Path, remote: &Remote, name: &str) -> Process {
    Process::spawn(
        Command::new(bin("aerl"))
            .args(["train", "--preset", "es", "--env", "Swimmer-v5", "--generations", "100000", "--set", "hidden=8"])
            .args(remote.args())
            .arg("--run-dir")
            .arg(dir.join(name))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join(format!("{name}.log"))).unwrap()),
    )
}

fn log(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

#[test]
fn a_worker_waits_for_its_router_and_still_stops_on_sigterm() {
    let dir = scratch("fleet-wait");
    let path = dir.join("worker.log");
    let mut w = worker(free_port(), None, 0, &path);
    assert!(
        wait_for(Duration::from_secs(15), || log(&path).contains("no answer from the router after")),
        "the worker did not say it is waiting:\n{}",
        log(&path)
    );
    assert!(log(&path).contains("waiting until the learner's router answers"), "{}", log(&path));
    signal(w.id(), libc::SIGTERM);
    assert!(
        wait_for(Duration::from_secs(5), || w.try_wait().unwrap().is_some()),
        "a connecting worker ignored SIGTERM"
    );
    assert_eq!(w.wait().unwrap().code(), Some(0), "{}", log(&path));
}

#[test]
fn a_worker_logs_when_it_connects_loses_and_regains_its_router() {
    let dir = scratch("fleet-link");
    let remote = Remote::new(&dir, 1);
    let path = dir.join("worker.log");
    let mut w = remote.worker(0, 0, &path);
    let mut first = learner(&dir, &remote, "first");
    assert!(wait_for(Duration::from_secs(30), || log(&path).contains("connected to the router")), "{}", log(&path));
    signal(first.id(), libc::SIGKILL);
    first.wait().unwrap();
    assert!(
        wait_for(Duration::from_secs(30), || log(&path).contains("lost the router")),
        "the worker did not notice:\n{}",
        log(&path)
    );
    let mut second = learner(&dir, &remote, "second");
    assert!(
        wait_for(Duration::from_secs(40), || log(&path).contains("reconnected to the router")),
        "the worker did not say it is back:\n{}",
        log(&path)
    );
    // And it serves the new learner.
    assert!(
        wait_for(Duration::from_secs(30), || std::fs::read_to_string(dir.join("second/metrics.jsonl"))
            .is_ok_and(|m| m.lines().count() >= 2)),
        "the second learner got no results:\n{}",
        log(&dir.join("second.log"))
    );
    signal(w.id(), libc::SIGTERM);
    assert!(wait_for(Duration::from_secs(10), || w.try_wait().unwrap().is_some()));
    assert_eq!(w.wait().unwrap().code(), Some(0));
    signal(second.id(), libc::SIGKILL);
    second.wait().unwrap();
}

#[test]
fn a_worker_refuses_bad_input_with_exit_status_2() {
    for args in [
        vec!["--connect", "tcp/127.0.0.1:1", "--assets", "/nonexistent-aerl-assets"],
        vec![],
        vec!["--connect", "tcp/127.0.0.1:1", "--slots", "0"],
    ] {
        let out = Command::new(bin("aerl-worker")).args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "aerl-worker {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        assert!(!out.stderr.is_empty(), "aerl-worker {args:?} said nothing");
    }
}

/// Waits up to 5 s for `p` to exit after its stop signal; its exit code (`None`: a signal ended it).
fn exit_within_5_s(p: &mut Process, what: &str, log: &Path) -> Option<i32> {
    let t = std::time::Instant::now();
    assert!(
        wait_for(Duration::from_secs(5), || p.try_wait().unwrap().is_some()),
        "{what} did not exit within 5 s of SIGTERM:\n{}",
        self::log(log)
    );
    let code = p.wait().unwrap().code();
    assert!(t.elapsed() < Duration::from_secs(5));
    code
}

/// A worker connecting to a router that is not there, with backtraces on (capturing one holds a
/// lock that an exit from a signal handler would wait for), stops on SIGTERM at any moment of its
/// retries, every time: 50 workers, each signalled a few milliseconds later than the one before;
/// every other one gets a second SIGTERM at once, which ends it with 130 if the first had not.
#[test]
fn sigterm_stops_a_connecting_worker_every_time() {
    let dir = scratch("fleet-sigterm");
    let port = free_port();
    for k in 0..50u64 {
        let path = dir.join(format!("worker-{k}.log"));
        let mut w = Process::spawn(
            Command::new(bin("aerl-worker"))
                .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--slots", "1"])
                .env("RUST_BACKTRACE", "1")
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(&path).unwrap()),
        );
        assert!(
            wait_for(Duration::from_secs(10), || log(&path).contains("connecting")),
            "worker {k} did not start:\n{}",
            log(&path)
        );
        std::thread::sleep(Duration::from_millis(6 * k));
        signal(w.id(), libc::SIGTERM);
        if k % 2 == 1 {
            signal(w.id(), libc::SIGTERM);
        }
        let code = exit_within_5_s(&mut w, &format!("worker {k}"), &path);
        let allowed: &[i32] = if k % 2 == 1 { &[0, 130] } else { &[0] };
        assert!(
            code.is_some_and(|c| allowed.contains(&c)),
            "worker {k} exited with {code:?}, expected {allowed:?}:\n{}",
            log(&path)
        );
    }
}

/// A learner waiting for workers that never come, backtraces on, stops on SIGTERM: it runs the
/// generation's episodes itself, checkpoints and exits 0, within 5 s, every time.
#[test]
fn sigterm_stops_a_learner_waiting_for_workers() {
    let dir = scratch("fleet-learner-sigterm");
    for k in 0..5u64 {
        let name = format!("run-{k}");
        let path = dir.join(format!("{name}.log"));
        let mut l = Process::spawn(
            Command::new(bin("aerl"))
                // Short episodes: the learner runs the generation's episodes itself on the way out.
                .args([
                    "train",
                    "--preset",
                    "es",
                    "--env",
                    "InvertedPendulum-v5",
                    "--generations",
                    "100",
                    "--set",
                    "hidden=8",
                ])
                .args(["--local-workers", "0", "--listen", &format!("tcp/127.0.0.1:{}", free_port()), "--run-dir"])
                .arg(dir.join(&name))
                .env("RUST_BACKTRACE", "1")
                .stdout(Stdio::null())
                .stderr(std::fs::File::create(&path).unwrap()),
        );
        assert!(
            wait_for(Duration::from_secs(20), || log(&path).contains("waiting for workers")),
            "learner {k} did not start:\n{}",
            log(&path)
        );
        std::thread::sleep(Duration::from_millis(100 * k));
        signal(l.id(), libc::SIGTERM);
        assert_eq!(exit_within_5_s(&mut l, &format!("learner {k}"), &path), Some(0), "{}", log(&path));
        assert!(
            dir.join(&name).join("checkpoint-00000001.ckpt").is_file(),
            "learner {k} stopped without its checkpoint:\n{}",
            log(&path)
        );
    }
}
