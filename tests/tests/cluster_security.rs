//! The cluster configs of `deploy/`: mutual TLS keeps out clients without a certificate of the
//! cluster's CA, access control keeps workers from publishing tasks, serving blobs or reading
//! other workers' results, and the real learner and worker run a training under both.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use aerl_tests::{bin, free_port, metrics, scratch, wait_for};
use zenoh::{Session, Wait};

fn deploy() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy")
}

/// `deploy/make-certs.sh` into `dir`.
fn make_certs(dir: &Path) {
    let out = Command::new("bash").arg(deploy().join("make-certs.sh")).arg(dir).output().unwrap();
    assert!(out.status.success(), "make-certs.sh failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// A deploy config with its certificate paths under `certs` and its port set to `port`.
fn deploy_config(name: &str, certs: &Path, port: u16, edit: impl Fn(String) -> String) -> String {
    let text = std::fs::read_to_string(deploy().join("zenoh").join(name)).unwrap();
    let text = text
        .replace("\"certs/", &format!("\"{}/", certs.display()))
        .replace("tls/0.0.0.0:7447", &format!("tls/127.0.0.1:{port}"))
        .replace("tls/localhost:7447", &format!("tls/localhost:{port}"));
    edit(text)
}

fn open(text: &str) -> zenoh::Result<Session> {
    zenoh::open(zenoh::Config::from_json5(text)?).wait()
}

/// A worker-side client that gives up after 3 s instead of retrying forever.
fn impatient(text: String) -> String {
    text.replace("timeout_ms: -1", "timeout_ms: 3000")
}

/// Collects what a subscriber receives.
fn listen(s: &Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<Vec<String>>>) {
    let got: Arc<Mutex<Vec<String>>> = Arc::default();
    let g = got.clone();
    let sub = s
        .declare_subscriber(key)
        .callback(move |sample| {
            g.lock().unwrap().push(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned())
        })
        .wait()
        .unwrap();
    (sub, got)
}

#[test]
fn tls_refuses_strangers_and_access_control_separates_learner_and_workers() {
    let dir = scratch("security");
    let certs = dir.join("certs");
    make_certs(&certs);
    make_certs(&dir.join("rogue"));
    let port = free_port();
    let learner =
        open(&deploy_config("learner.json5", &certs, port, |t| t)).expect("the learner's TLS router does not start");
    let worker_cfg = deploy_config("worker.json5", &certs, port, impatient);
    let w1 = open(&worker_cfg).expect("a worker with the cluster's certificate cannot connect");
    let w2 = open(&worker_cfg).unwrap();

    // Strangers: no client certificate, a certificate of another CA, plain TCP.
    let no_cert = deploy_config("worker.json5", &certs, port, |t| {
        impatient(
            t.lines()
                .filter(|l| !l.contains("connect_private_key") && !l.contains("connect_certificate"))
                .collect::<Vec<_>>()
                .join("\n"),
        )
    });
    assert!(open(&no_cert).is_err(), "a client without a certificate connected");
    let rogue = deploy_config("worker.json5", &certs, port, |t| {
        impatient(t.replace(&format!("{}/worker", certs.display()), &format!("{}/worker", dir.join("rogue").display())))
    });
    assert!(open(&rogue).is_err(), "a client with another CA's certificate connected");
    let plain = format!(
        "{{ mode: \"client\", connect: {{ endpoints: [\"tcp/127.0.0.1:{port}\"], timeout_ms: 3000 }}, scouting: {{ multicast: {{ enabled: false }} }} }}"
    );
    assert!(open(&plain).is_err(), "a plain TCP client connected to the TLS port");

    // Tasks: the learner's reach the worker, another worker's do not.
    let (_t, tasks) = listen(&w1, "aerl/r1/task/w1");
    std::thread::sleep(Duration::from_millis(500));
    w2.put("aerl/r1/task/w1", "forged by w2").wait().unwrap();
    learner.put("aerl/r1/task/w1", "from the learner").wait().unwrap();
    assert!(
        wait_for(Duration::from_secs(5), || !tasks.lock().unwrap().is_empty()),
        "the learner's task did not reach the worker"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(*tasks.lock().unwrap(), ["from the learner"], "a worker published a task");

    // Results: a worker's reach the learner, not the other workers.
    let (_r, at_learner) = listen(&learner, "aerl/r1/result/*");
    let (_s, at_w1) = listen(&w1, "aerl/r1/result/*");
    std::thread::sleep(Duration::from_millis(500));
    w2.put("aerl/r1/result/w2", "result of w2").wait().unwrap();
    assert!(
        wait_for(Duration::from_secs(5), || !at_learner.lock().unwrap().is_empty()),
        "a worker's result did not reach the learner"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert!(at_w1.lock().unwrap().is_empty(), "a worker read another worker's result");

    // Blobs: only the learner serves them.
    let _fake = w2
        .declare_queryable("aerl/r1/blob/*")
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), "forged blob").wait();
        })
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let fetch = |s: &Session| -> Vec<String> {
        let replies = s.get("aerl/r1/blob/b1").timeout(Duration::from_secs(2)).wait().unwrap();
        let mut out = Vec::new();
        while let Ok(r) = replies.recv() {
            if let Ok(sample) = r.result() {
                out.push(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
            }
        }
        out
    };
    assert!(fetch(&w1).is_empty(), "a worker served a blob");
    let _real = learner
        .declare_queryable("aerl/r1/blob/*")
        .callback(|q| {
            let _ = q.reply(q.key_expr().clone(), "blob").wait();
        })
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(fetch(&w1), ["blob"], "the learner's blob did not reach the worker");
}

#[test]
fn learner_and_worker_train_under_tls_and_access_control() {
    let dir = scratch("tls-run");
    let certs = dir.join("certs");
    make_certs(&certs);
    let port = free_port();
    let learner_cfg = dir.join("learner.json5");
    std::fs::write(&learner_cfg, deploy_config("learner.json5", &certs, port, |t| t)).unwrap();
    let worker_cfg = dir.join("worker.json5");
    std::fs::write(&worker_cfg, deploy_config("worker.json5", &certs, port, |t| t)).unwrap();
    let cfg = dir.join("es.toml");
    std::fs::write(&cfg, "preset = \"es\"\nenv = \"Swimmer-v5\"\ngenerations = 3\nhidden = 16\n").unwrap();
    let run = dir.join("run");
    let log = std::fs::File::create(dir.join("learner.log")).unwrap();
    let mut learner = aerl_tests::Process::spawn(
        Command::new(bin("aerl"))
            .args(["train", "--config"])
            .arg(&cfg)
            .arg("--run-dir")
            .arg(&run)
            .arg("--zenoh-config")
            .arg(&learner_cfg)
            .stderr(log)
            .stdout(Stdio::null()),
    );
    let wlog = std::fs::File::create(dir.join("worker.log")).unwrap();
    let mut worker = aerl_tests::Process::spawn(
        Command::new(bin("aerl-worker")).args(["--slots", "2", "--zenoh-config"]).arg(&worker_cfg).stderr(wlog),
    );
    let done = wait_for(Duration::from_secs(120), || learner.try_wait().unwrap().is_some());
    aerl_tests::signal(worker.id(), libc::SIGTERM);
    let _ = worker.wait();
    if !done {
        let _ = learner.kill();
    }
    let ok = learner.wait().unwrap().success();
    let said = std::fs::read_to_string(dir.join("learner.log")).unwrap()
        + &std::fs::read_to_string(dir.join("worker.log")).unwrap();
    assert!(done && ok, "the run under TLS and access control failed:\n{said}");
    let rows = metrics(&run);
    assert_eq!(rows.len(), 3);
    assert_eq!(rows[0]["workers"], 2);
}
