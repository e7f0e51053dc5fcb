//! The deployment for real: images built from this build's binaries (`deploy/build-images.sh`,
//! cached by their inputs), `docker compose` with the repository's `docker-compose.yml`, the
//! learner and the workers as containers on a private compose network, and faults across them:
//!
//! - `up` with 3 workers trains a short `aesac` to its end, and its `metrics.jsonl` equals the
//!   same config run in-process, field for field (runtime fields aside);
//! - a worker container `docker kill`ed mid-generation, a worker cut off the network until the
//!   learner drops it (past `task_timeout_s` and Zenoh's lease) and reconnected, workers scaled
//!   from 1 to 4 mid-run, the learner killed with SIGKILL and the run continued with
//!   `docker compose run learner resume`: each leaves the algorithm's fields bit-identical,
//!   and the counters show that it happened;
//! - `docker compose stop` checkpoints (the learner ends its generation even with the workers
//!   gone) and the run continues;
//! - the TLS variant trains, and a worker holding a certificate of another CA is refused, which
//!   both sides log; the published variant trains with credentialed workers and refuses a host
//!   client without a credential or with a guessed one; by default nothing is published;
//! - a worker container limited to one CPU takes one slot by default.
//!
//! Each scenario is its own compose project. They need a Docker daemon and a compose tool, so
//! they are ignored by default; `scripts/test.sh` runs them where a daemon answers, and counts
//! them as skipped where none does. Run by hand without one, they fail and say why.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::Duration;

use aerl_tests::{algorithm_rows, assets, bin, metrics, scratch, wait_for};
use serde_json::{Map, Value};

/// The repository root.
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// The compose tool as a user runs it: `deploy/compose.sh`, which picks `docker compose` (v2) or
/// `docker-compose` (1.x); `None` without a daemon or either tool.
fn compose_tool() -> Option<Vec<String>> {
    let ok = |cmd: &[&str]| Command::new(cmd[0]).args(&cmd[1..]).output().is_ok_and(|o| o.status.success());
    let script = repo().join("deploy/compose.sh").to_str().unwrap().to_string();
    (ok(&["docker", "info"]) && ok(&[&script, "version"])).then(|| vec![script])
}

/// Builds the images once per test binary; panics, saying why, where there is no Docker daemon
/// or compose tool. Scenarios may run side by side: each has its own project, network and port,
/// and its workers mostly sleep (the episodes are slowed down), so they hardly compete for the CPU.
fn setup() {
    static IMAGES: OnceLock<Option<Vec<String>>> = OnceLock::new();
    let tool = IMAGES.get_or_init(|| {
        let tool = compose_tool()?;
        // The images of exactly the binaries under test (reused when nothing changed).
        let bins = bin("aerl").parent().unwrap().to_path_buf();
        let out = Command::new("bash")
            .arg(repo().join("deploy/build-images.sh"))
            .args(["--tag", TAG, "--bin-dir"])
            .arg(&bins)
            .output()
            .unwrap();
        assert!(out.status.success(), "deploy/build-images.sh failed:\n{}", String::from_utf8_lossy(&out.stderr));
        Some(tool)
    });
    assert!(
        tool.is_some(),
        "no Docker daemon or compose tool here: these tests need both (scripts/test.sh skips them where none runs)"
    );
}

/// The image tag the tests build and use (never a user's `latest`).
const TAG: &str = "aerl-test";

/// The short run every scenario trains: aesac on HalfCheetah (1,000-step episodes, slowed to about
/// a second each by the workers), a small network, a checkpoint every generation.
const CONFIG: &str = "preset = \"aesac\"\nenv = \"HalfCheetah-v5\"\nseed = 5\ngenerations = 10\nhidden = 32\nstart_steps = 1000\n\
                      batch_size = 32\nsac_updates_per_phase = 20\ndirection_steps = 5\ncheckpoint_every = 1\ntask_timeout_s = 4.0\n";

/// The same config in-process: the reference every scenario must equal.
fn reference() -> &'static Vec<Map<String, Value>> {
    static REF: OnceLock<Vec<Map<String, Value>>> = OnceLock::new();
    REF.get_or_init(|| {
        let dir = scratch("compose-reference");
        std::fs::write(dir.join("small.toml"), CONFIG).unwrap();
        let cfg = aerl_master::config::Config::from_file(&dir.join("small.toml")).unwrap();
        let ev =
            aerl_master::runtime::evaluator::InProcess::new(cfg.env_id().unwrap(), cfg.layout().unwrap(), &assets(), 2)
                .unwrap();
        let run = dir.join("run");
        let mut t =
            aerl_master::trainer::Trainer::new(cfg, aerl_master::learner::prepare("cpu").unwrap(), ev, Some(&run))
                .unwrap();
        assert!(t.run(&aerl_node::signals::Stop::new(), |_| {}).unwrap());
        algorithm_rows(&run)
    })
}

/// One compose project: its files, run directory and containers, taken down when dropped.
struct Project {
    tool: Vec<String>,
    name: String,
    files: Vec<PathBuf>,
    dir: PathBuf,
    env: Vec<(String, String)>,
}

impl Project {
    /// A project `name` with the repository's compose file, `extra` compose files and an
    /// override that trains [`CONFIG`] into `/runs/run` with slowed-down workers.
    fn new(name: &str, extra: &[&str], worker_args: &str, more_yaml: &str) -> Project {
        let dir = scratch(&format!("compose-{name}"));
        let runs = dir.join("runs");
        std::fs::create_dir_all(&runs).unwrap();
        std::fs::write(runs.join("small.toml"), CONFIG).unwrap();
        let override_file = dir.join("override.yml");
        std::fs::write(
            &override_file,
            format!(
                "services:\n  learner:\n    command: [\"train\", \"--config\", \"/runs/small.toml\", \"--run-dir\", \"/runs/run\"]\n  \
                 worker:\n    command: [{worker_args}]\n{more_yaml}"
            ),
        )
        .unwrap();
        let mut files = vec![repo().join("docker-compose.yml")];
        files.extend(extra.iter().map(|f| repo().join(f)));
        files.push(override_file);
        let env = vec![
            ("AERL_TAG".to_string(), TAG.to_string()),
            ("AERL_RUNS".to_string(), runs.to_str().unwrap().to_string()),
            ("AERL_CERTS".to_string(), dir.join("certs").to_str().unwrap().to_string()),
        ];
        let tool = compose_tool().unwrap();
        let p = Project { tool, name: format!("aerlt{}{name}", std::process::id()), files, dir, env };
        p.compose(&["down", "-v", "--remove-orphans"]);
        p
    }

    fn compose(&self, args: &[&str]) -> Output {
        let mut c = Command::new(&self.tool[0]);
        c.args(&self.tool[1..]).args(["-p", &self.name]);
        for f in &self.files {
            c.arg("-f").arg(f);
        }
        c.args(args).current_dir(repo()).envs(self.env.iter().map(|(k, v)| (k, v)));
        c.output().unwrap()
    }

    /// `compose args`, which must succeed.
    fn ok(&self, args: &[&str]) -> String {
        let out = self.compose(args);
        assert!(
            out.status.success(),
            "compose {args:?} failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn run_dir(&self) -> PathBuf {
        self.dir.join("runs/run")
    }

    fn rows(&self) -> usize {
        metrics(&self.run_dir()).len()
    }

    /// The ids of `service`'s containers (running or not; not those of `compose run`).
    fn containers(&self, service: &str) -> Vec<String> {
        let project = format!("label=com.docker.compose.project={}", self.name);
        let service = format!("label=com.docker.compose.service={service}");
        let out = docker(&[
            "ps",
            "-a",
            "-q",
            "--filter",
            &project,
            "--filter",
            &service,
            "--filter",
            "label=com.docker.compose.oneoff=False",
        ]);
        out.lines().map(str::to_string).filter(|l| !l.is_empty()).collect()
    }

    /// Everything the project's containers logged.
    fn logs(&self, service: &str) -> String {
        let out = self.compose(&["logs", "--no-color", service]);
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
    }

    /// Waits for the learner container to exit; its exit code.
    fn learner_exit(&self, limit: Duration) -> i64 {
        let id = self.containers("learner").pop().expect("a learner container");
        let state = || docker(&["inspect", "-f", "{{.State.Status}} {{.State.ExitCode}}", &id]);
        let done = wait_for(limit, || state().starts_with("exited"));
        assert!(done, "the learner did not finish in {limit:?}:\n{}", tail(&self.logs("learner")));
        state().split_whitespace().nth(1).unwrap().parse().unwrap()
    }

    /// Waits until the run has `n` rows, then `after` more.
    fn wait_rows(&self, n: usize, after: Duration) {
        assert!(
            wait_for(Duration::from_secs(180), || self.rows() >= n),
            "the run did not reach {n} generations:\n{}",
            tail(&self.logs("learner"))
        );
        std::thread::sleep(after);
    }

    /// The run equals the in-process reference in every algorithm field.
    fn assert_same_as_reference(&self, what: &str) {
        let got = algorithm_rows(&self.run_dir());
        assert_eq!(got.len(), reference().len(), "{what}: the run has {} generations", got.len());
        for (g, (a, b)) in got.iter().zip(reference()).enumerate() {
            assert_eq!(a, b, "{what}: generation {g} differs from the in-process run");
        }
    }

    /// The compose network of the project.
    fn network(&self) -> String {
        format!("{}_default", self.name)
    }
}

impl Drop for Project {
    fn drop(&mut self) {
        let _ = self.compose(&["down", "-v", "--remove-orphans", "-t", "5"]);
    }
}

fn docker(args: &[&str]) -> String {
    let out = Command::new("docker").args(args).output().unwrap();
    assert!(out.status.success(), "docker {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).trim().to_string()
}

/// What a container wrote to stdout and stderr.
fn container_logs(id: &str) -> String {
    let o = Command::new("docker").args(["logs", id]).output().unwrap();
    String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr)
}

fn tail(s: &str) -> &str {
    &s[s.len().saturating_sub(6000)..]
}

/// A worker container's command: plain TCP to the learner, one slot, episodes slowed to ~1 s.
const WORKER: &str = "\"--connect\", \"tcp/learner:7447\", \"--slots\", \"1\", \"--step-sleep-us\", \"1000\"";

fn last(p: &Project, key: &str) -> u64 {
    metrics(&p.run_dir()).last().unwrap()[key].as_u64().unwrap()
}

fn workers_per_row(p: &Project) -> Vec<u64> {
    metrics(&p.run_dir()).iter().map(|r| r["workers"].as_u64().unwrap()).collect()
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn compose_up_with_three_workers_trains_like_in_process() {
    setup();
    let p = Project::new("up", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=3"]);
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("compose up, 3 workers");
    assert!(workers_per_row(&p).iter().skip(1).all(|&w| w == 3), "workers per generation: {:?}", workers_per_row(&p));
    // Nothing is published on the host: only the project's network reaches the router.
    let bindings = |id: &str| docker(&["inspect", "-f", "{{json .HostConfig.PortBindings}}", id]);
    for c in p.containers("learner").into_iter().chain(p.containers("worker")) {
        assert!(matches!(bindings(&c).as_str(), "{}" | "null"), "a container publishes a port: {}", bindings(&c));
    }
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn a_killed_worker_container_changes_nothing() {
    setup();
    let p = Project::new("kill", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=3"]);
    // Half a second into generation 3's episodes.
    p.wait_rows(3, Duration::from_millis(500));
    let victim = p.containers("worker").pop().unwrap();
    docker(&["kill", &victim]);
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("a worker killed");
    assert!(last(&p, "reissued") >= 1, "the killed worker's task was never re-issued");
    assert_eq!(*workers_per_row(&p).last().unwrap(), 2);
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn a_worker_cut_off_longer_than_the_task_timeout_and_reconnected_changes_nothing() {
    setup();
    let p = Project::new("partition", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=2"]);
    p.wait_rows(2, Duration::from_millis(300));
    let cut = p.containers("worker").pop().unwrap();
    docker(&["network", "disconnect", &p.network(), &cut]);
    // task_timeout_s is 4: its task goes to the other worker long before it is back. It stays
    // cut until Zenoh's lease (10 s) has ended its session and the learner has dropped it, so
    // that it comes back as it would after any real outage: a cut that ends just inside the
    // lease keeps the session, and on a loaded machine the third task in a row times out and
    // the learner sets the worker aside, as it should a worker that keeps timing out.
    let left = wait_for(Duration::from_secs(60), || p.logs("learner").contains("worker left"));
    assert!(left, "the learner never dropped the cut-off worker:\n{}", tail(&p.logs("learner")));
    docker(&["network", "connect", &p.network(), &cut]);
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("a worker cut off and reconnected");
    let (reissued, duplicates) = (last(&p, "reissued"), last(&p, "duplicates"));
    assert!(reissued >= 1, "no task was re-issued while a worker was cut off (duplicates {duplicates})");
    // Back in service by the end, over a new session.
    let w = workers_per_row(&p);
    assert_eq!(*w.last().unwrap(), 2, "workers per generation: {w:?}\n{}", tail(&container_logs(&cut)));
    eprintln!("partition: reissued {reissued}, duplicates {duplicates}, workers per generation {w:?}");
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn scaling_workers_from_one_to_four_mid_run_changes_nothing() {
    setup();
    let p = Project::new("scale", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=1"]);
    p.wait_rows(2, Duration::ZERO);
    p.ok(&["up", "-d", "--no-recreate", "--scale", "worker=4"]);
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("workers scaled from 1 to 4");
    let w = workers_per_row(&p);
    assert!(w[0] == 1 && *w.last().unwrap() == 4, "workers per generation: {w:?}");
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn a_learner_killed_with_sigkill_resumes_with_compose_run() {
    setup();
    let p = Project::new("resume", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=2"]);
    p.wait_rows(4, Duration::from_millis(500));
    let learner = p.containers("learner").pop().unwrap();
    docker(&["kill", "-s", "KILL", &learner]);
    assert_eq!(docker(&["inspect", "-f", "{{.State.ExitCode}}", &learner]), "137");
    let cut_at = p.rows();
    assert!(cut_at < 10, "the run ended before the kill");
    // The same service, with the compose workers (still running) serving it.
    let out = p.compose(&["run", "--rm", "--use-aliases", "learner", "resume", "/runs/run"]);
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "resume failed:\n{}", tail(&said));
    assert!(said.contains("aerl resume: /runs/run from generation"), "{}", tail(&said));
    p.assert_same_as_reference("the learner killed and resumed");
    assert!(workers_per_row(&p).iter().all(|&w| w == 2));
}

/// `docker compose stop` stops the workers first; the learner, told to stop with no worker left,
/// finishes its generation itself, checkpoints and exits 0, and the run continues later.
#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn compose_stop_checkpoints_and_the_run_continues() {
    setup();
    let p = Project::new("stop", &[], WORKER, "");
    p.ok(&["up", "-d", "--scale", "worker=2"]);
    p.wait_rows(3, Duration::from_millis(300));
    p.ok(&["stop"]);
    let learner = p.containers("learner").pop().unwrap();
    assert_eq!(docker(&["inspect", "-f", "{{.State.ExitCode}}", &learner]), "0", "{}", tail(&container_logs(&learner)));
    let said = container_logs(&learner);
    assert!(said.contains("stopped by signal after a checkpoint"), "{}", tail(&said));
    let stopped_at = p.rows();
    assert!(stopped_at < 10, "the run ended before the stop");
    let newest = aerl_master::outputs::checkpoint::list(&p.run_dir());
    assert!(
        newest[0].ends_with(aerl_master::outputs::checkpoint::file_name(stopped_at as u64)),
        "{newest:?} after {stopped_at} rows"
    );
    p.ok(&["up", "-d", "--no-deps", "--scale", "worker=2", "worker"]);
    let out = p.compose(&["run", "--rm", "--use-aliases", "learner", "resume", "/runs/run"]);
    assert!(out.status.success(), "resume failed:\n{}", tail(&String::from_utf8_lossy(&out.stderr)));
    p.assert_same_as_reference("stopped and continued");
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn the_tls_variant_trains_and_refuses_a_worker_of_another_ca() {
    setup();
    let tls_worker = "\"--zenoh-config\", \"deploy/zenoh/worker.json5\", \"--connect\", \"tls/learner:7447\", \"--slots\", \"1\", \"--step-sleep-us\", \"1000\"";
    let make = |dir: &Path| {
        let out =
            Command::new("bash").arg(repo().join("deploy/make-certs.sh")).arg(dir).arg("learner").output().unwrap();
        assert!(out.status.success(), "make-certs.sh: {}", String::from_utf8_lossy(&out.stderr));
    };
    // A worker with a whole certificate set of another cluster's CA.
    let rogue = format!(
        "  rogue:\n    image: aerl-worker:{TAG}\n    command: [{tls_worker}]\n    volumes:\n      - \"ROGUE:/work/certs:ro\"\n      \
         - \"{}:/work/deploy/zenoh:ro\"\n    depends_on: [learner]\n",
        repo().join("deploy/zenoh").display()
    );
    let p = Project::new("tls", &["deploy/compose/tls.yml"], tls_worker, &rogue);
    make(&p.dir.join("certs"));
    let other = p.dir.join("other-ca");
    make(&other);
    // The rogue runs as the containers' user, like every service here (deploy/compose.sh gives
    // the project's own keys to that user; the rogue's operator does the same for its key).
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        std::os::unix::fs::chown(other.join("worker.key"), Some(10001), Some(10001)).unwrap();
    }
    let yml = p.dir.join("override.yml");
    std::fs::write(&yml, std::fs::read_to_string(&yml).unwrap().replace("ROGUE", other.to_str().unwrap())).unwrap();
    p.ok(&["up", "-d", "--scale", "worker=2"]);
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("over TLS");
    assert!(workers_per_row(&p).iter().all(|&w| w == 2), "the rogue worker took part: {:?}", workers_per_row(&p));
    let learner = p.logs("learner");
    assert!(
        ["DecryptError", "BadSignature", "UnknownIssuer", "invalid peer certificate"]
            .iter()
            .any(|m| learner.contains(m)),
        "the learner did not log the refused certificate:\n{}",
        tail(&learner)
    );
    let rogue = container_logs(&p.containers("rogue")[0]);
    assert!(
        rogue.contains("no answer from the router after"),
        "the rogue worker did not log that it is refused:\n{}",
        tail(&rogue)
    );
    assert!(!rogue.contains("connected to the router"), "{}", tail(&rogue));
}

/// The published variant: the router on a host port, and every worker presents a credential at
/// the learner's door; a client on the host without one, or with a guessed one, is refused.
#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn the_published_variant_lets_in_only_workers_with_credentials() {
    setup();
    let mut p = Project::new("publish", &["deploy/compose/publish.yml"], WORKER, "");
    let creds = p.dir.join("credentials");
    let out = Command::new(bin("aerl")).arg("credentials").arg(&creds).args(["--workers", "1"]).output().unwrap();
    assert!(out.status.success(), "aerl credentials: {}", String::from_utf8_lossy(&out.stderr));
    let port = aerl_tests::free_port();
    p.env.push(("AERL_CREDENTIALS".into(), creds.to_str().unwrap().into()));
    p.env.push(("AERL_PUBLISH".into(), format!("127.0.0.1:{port}")));
    p.ok(&["up", "-d", "--scale", "worker=2"]);
    let open = |credential: Option<&Path>| {
        let c = credential.map(|c| aerl_node::credentials::Credential::read(c).unwrap());
        aerl_tests::runs::client(port, c.as_ref(), 5000)
    };
    p.wait_rows(1, Duration::from_millis(300));
    assert!(open(None).is_err(), "a client without a credential got in through the published port");
    let guess = p.dir.join("guess.cred");
    let made = aerl_node::credentials::Credential::generate("worker0").unwrap();
    aerl_node::credentials::write_private(&guess, &made.line()).unwrap();
    assert!(open(Some(&guess)).is_err(), "a guessed password got in");
    assert!(open(Some(&creds.join("worker0.cred"))).is_ok(), "the workers' own credential was refused");
    assert_eq!(p.learner_exit(Duration::from_secs(300)), 0, "{}", tail(&p.logs("learner")));
    p.assert_same_as_reference("published, with credentials");
}

#[test]
#[ignore = "needs a Docker daemon and docker compose; scripts/test.sh runs it where a daemon answers"]
fn a_worker_container_limited_to_one_cpu_takes_one_slot() {
    setup();
    // It waits for a router that never answers; it says its slots while it connects.
    let name = format!("aerlt{}-cpus", std::process::id());
    docker(&[
        "run",
        "-d",
        "--network",
        "none",
        "--name",
        &name,
        "--cpus",
        "1",
        &format!("aerl-worker:{TAG}"),
        "--connect",
        "tcp/127.0.0.1:1",
    ]);
    let said = wait_for(Duration::from_secs(20), || container_logs(&name).contains("slots="));
    let text = container_logs(&name);
    let _ = Command::new("docker").args(["rm", "-f", &name]).output();
    assert!(said, "the worker never said its slots:\n{text}");
    assert!(text.contains("slots=1"), "a worker limited to one CPU took more slots:\n{text}");
}
