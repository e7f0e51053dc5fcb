//! Helpers of AERL's cross-language tests: calling the Python reference (Gymnasium, PyTorch)
//! from the set-up's environment, and comparing floats the way the parity tests promise.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};

use serde_json::Value;

/// The MJCF asset directory the set-up exported.
pub fn assets() -> PathBuf {
    std::env::var_os("AERL_ASSETS")
        .map(Into::into)
        .expect("AERL_ASSETS is not set: run the tests through scripts/test.sh (it sources scripts/setup.sh)")
}

/// Sends `request` to `tests/python/gym_reference.py` in the set-up's Python and returns its answer.
pub fn python(request: &Value) -> Value {
    let py = std::env::var_os("AERL_PYTHON")
        .expect("AERL_PYTHON is not set: run the tests through scripts/test.sh (it sources scripts/setup.sh)");
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("python/gym_reference.py");
    let mut child = Command::new(&py)
        .arg(&script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {py:?}: {e}; run scripts/setup.sh"));
    let body = serde_json::to_vec(request).unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || stdin.write_all(&body));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(out.status.success(), "gym_reference.py failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("gym_reference.py wrote invalid JSON")
}

/// A number of the reference's JSON (non-finite values come as strings).
pub fn num(v: &Value) -> f64 {
    match v {
        Value::Number(n) => n.as_f64().unwrap(),
        Value::String(s) if s == "nan" => f64::NAN,
        Value::String(s) if s == "inf" => f64::INFINITY,
        Value::String(s) if s == "-inf" => f64::NEG_INFINITY,
        other => panic!("expected a number, got {other}"),
    }
}

/// A JSON array of numbers.
pub fn nums(v: &Value) -> Vec<f64> {
    v.as_array().unwrap_or_else(|| panic!("expected an array, got {v}")).iter().map(num).collect()
}

/// `a` and `b` agree to `rel` relative, or `abs` absolute near zero (NaN agrees with NaN only).
pub fn close(a: f64, b: f64, rel: f64, abs: f64) -> bool {
    if a.is_nan() || b.is_nan() {
        return a.is_nan() && b.is_nan();
    }
    if a.is_infinite() || b.is_infinite() {
        return a == b;
    }
    (a - b).abs() <= abs.max(rel * a.abs().max(b.abs()))
}

/// A binary of the workspace (`aerl`, `aerl-worker`), next to the test executables' directory.
/// `cargo test --workspace` builds them.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let path = exe.parent().and_then(|deps| deps.parent()).unwrap().join(name);
    assert!(
        path.is_file(),
        "{} is not built: run the tests with `cargo test --workspace` (scripts/test.sh does)",
        path.display()
    );
    path
}

/// A TCP port on 127.0.0.1 that was free a moment ago.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A fresh scratch directory for one test.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("aerl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The metrics rows of a run directory.
pub fn metrics(run_dir: &std::path::Path) -> Vec<serde_json::Map<String, Value>> {
    let text = std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default();
    text.lines().map(|l| serde_json::from_str::<Value>(l).unwrap().as_object().unwrap().clone()).collect()
}

/// What a run computes, per generation: every field but the clock, the worker count and the wire
/// counters (which depend on who ran what, not on the algorithm).
pub fn algorithm_rows(run_dir: &std::path::Path) -> Vec<serde_json::Map<String, Value>> {
    metrics(run_dir)
        .into_iter()
        .map(|mut r| {
            for k in aerl_master::outputs::metrics::RUNTIME_FIELDS {
                r.remove(k);
            }
            r
        })
        .collect()
}

/// A process a test started: SIGKILLed and reaped when it goes out of scope, on every path (a
/// failed assertion unwinds through it too), so that no test leaves a learner or a worker behind.
pub struct Process(std::process::Child);

impl Process {
    /// Starts `cmd`.
    pub fn spawn(cmd: &mut std::process::Command) -> Process {
        Process(cmd.spawn().unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}")))
    }
}

impl std::ops::Deref for Process {
    type Target = std::process::Child;
    fn deref(&self) -> &std::process::Child {
        &self.0
    }
}

impl std::ops::DerefMut for Process {
    fn deref_mut(&mut self) -> &mut std::process::Child {
        &mut self.0
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

/// Sends `sig` (`libc::SIGKILL`, `libc::SIGTERM`, ...) to `pid`.
pub fn signal(pid: u32, sig: i32) {
    // SAFETY: signalling a child process of the test.
    unsafe { libc::kill(pid as i32, sig) };
}

/// Waits up to `limit` for `cond`, polling.
pub fn wait_for(limit: std::time::Duration, mut cond: impl FnMut() -> bool) -> bool {
    let end = std::time::Instant::now() + limit;
    while std::time::Instant::now() < end {
        if cond() {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    cond()
}

/// Small runs of the real `aerl` and `aerl-worker` binaries on loopback, for the tests of the
/// distributed runtime and of its defences.
pub mod runs {
    use std::path::{Path, PathBuf};
    use std::process::{Command, Stdio};
    use std::time::Duration;

    use super::{Process, bin, wait_for};

    /// A small run's config file.
    pub fn config(dir: &Path, preset: &str, env: &str, generations: u64, extra: &str) -> PathBuf {
        let path = dir.join(format!("{preset}.toml"));
        let mut keys: Vec<(String, String)> = [
            ("preset", format!("\"{preset}\"")),
            ("env", format!("\"{env}\"")),
            ("seed", "7".into()),
            ("generations", generations.to_string()),
            ("hidden", "16".into()),
            ("start_steps", "200".into()),
            ("batch_size", "32".into()),
            ("sac_updates_per_phase", "20".into()),
            ("direction_steps", "5".into()),
            ("checkpoint_every", "0".into()),
        ]
        .into_iter()
        // Only the keys the preset's mode reads (the others are refused): es runs no SAC, sac
        // no population (whose best the direction steps towards).
        .filter(|(k, _)| match preset {
            "es" => !["start_steps", "batch_size", "sac_updates_per_phase", "direction_steps"].contains(k),
            "sac" => *k != "direction_steps",
            _ => true,
        })
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        // `extra` overrides: "key = value" lines.
        for line in extra.lines().filter(|l| !l.trim().is_empty()) {
            let (k, v) = line.split_once('=').unwrap();
            keys.retain(|(key, _)| key != k.trim());
            keys.push((k.trim().to_string(), v.trim().to_string()));
        }
        let text: String = keys.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
        std::fs::write(&path, text).unwrap();
        path
    }

    /// `aerl train` with `cfg` into `run_dir`, with extra arguments; stderr goes to `run_dir.log`.
    pub fn learner<S: AsRef<std::ffi::OsStr>>(cfg: &Path, run_dir: &Path, args: &[S]) -> Process {
        let log = std::fs::File::create(run_dir.with_extension("log")).unwrap();
        Process::spawn(
            Command::new(bin("aerl"))
                .arg("train")
                .arg("--config")
                .arg(cfg)
                .arg("--run-dir")
                .arg(run_dir)
                .args(args)
                .stdout(Stdio::null())
                .stderr(log),
        )
    }

    /// An `aerl-worker` connected to `port`, slowed by `sleep_us` per step, presenting
    /// `credential` (a file of [`Remote::new`]'s), if any.
    pub fn worker(port: u16, credential: Option<&Path>, sleep_us: u64, log: &Path) -> Process {
        let log = std::fs::File::create(log).unwrap();
        let mut cmd = Command::new(bin("aerl-worker"));
        cmd.args([
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--slots",
            "1",
            "--step-sleep-us",
            &sleep_us.to_string(),
        ]);
        if let Some(c) = credential {
            cmd.arg("--credentials").arg(c);
        }
        Process::spawn(cmd.stdout(Stdio::null()).stderr(log))
    }

    /// A learner on `port` that trusts the network (`--trust-network-without-auth`) and one worker
    /// without a credential, slowed by `sleep_us` per step: for the checks behind the door.
    pub fn trusted(cfg: &Path, run_dir: &Path, port: u16, sleep_us: u64, worker_log: &Path) -> (Process, Process) {
        let listen = format!("tcp/127.0.0.1:{port}");
        let learner =
            learner(cfg, run_dir, &["--local-workers", "0", "--listen", &listen, "--trust-network-without-auth"]);
        (learner, worker(port, None, sleep_us, worker_log))
    }

    /// A plain Zenoh client of the router on `port` (loopback), presenting `credential` if any;
    /// it gives up after `timeout_ms`.
    pub fn client(
        port: u16,
        credential: Option<&aerl_node::credentials::Credential>,
        timeout_ms: u64,
    ) -> zenoh::Result<zenoh::Session> {
        use zenoh::Wait;
        let mut zc = zenoh::Config::default();
        zc.insert_json5("mode", "\"client\"")?;
        zc.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))?;
        zc.insert_json5("connect/timeout_ms", &timeout_ms.to_string())?;
        zc.insert_json5("scouting/multicast/enabled", "false")?;
        if let Some(c) = credential {
            c.present(&mut zc).map_err(|e| e.to_string())?;
        }
        zenoh::open(zc).wait()
    }

    /// [`client`], tried again until it gets in or `within` has passed (a learner just started
    /// opens its router after loading torch, seconds on a loaded machine); the last error.
    pub fn client_within(
        port: u16,
        credential: Option<&aerl_node::credentials::Credential>,
        within: std::time::Duration,
    ) -> zenoh::Result<zenoh::Session> {
        let deadline = std::time::Instant::now() + within;
        loop {
            match client(port, credential, 3000) {
                Ok(z) => return Ok(z),
                Err(e) if std::time::Instant::now() >= deadline => return Err(e),
                Err(_) => std::thread::sleep(std::time::Duration::from_millis(200)),
            }
        }
    }

    /// A learner open to remote workers on loopback: its port and the credentials of its workers
    /// (`aerl credentials`).
    pub struct Remote {
        pub port: u16,
        /// The learner's dictionary.
        pub dictionary: PathBuf,
        /// One credential file per worker identity: `worker0`, `worker1`, ...
        pub workers: Vec<PathBuf>,
    }

    impl Remote {
        /// A free port and the credentials of `n` worker identities, made in `dir/credentials`.
        pub fn new(dir: &Path, n: usize) -> Remote {
            let creds = dir.join("credentials");
            let out = Command::new(bin("aerl"))
                .arg("credentials")
                .arg(&creds)
                .args(["--workers", &n.to_string()])
                .output()
                .unwrap();
            assert!(out.status.success(), "aerl credentials failed: {}", String::from_utf8_lossy(&out.stderr));
            Remote {
                port: super::free_port(),
                dictionary: creds.join("learner.dict"),
                workers: (0..n).map(|k| creds.join(format!("worker{k}.cred"))).collect(),
            }
        }

        /// `aerl train`'s arguments for it: no local worker, its port, its dictionary.
        pub fn args(&self) -> Vec<String> {
            let listen = format!("tcp/127.0.0.1:{}", self.port);
            let dict = self.dictionary.display().to_string();
            ["--local-workers", "0", "--listen", &listen, "--credentials", &dict].map(String::from).to_vec()
        }

        /// A worker presenting credential `k`, slowed by `sleep_us` per step.
        pub fn worker(&self, k: usize, sleep_us: u64, log: &Path) -> Process {
            worker(self.port, Some(&self.workers[k]), sleep_us, log)
        }
    }

    /// Waits for `child` (up to `limit`) and asserts it succeeded, showing its log if not.
    pub fn finish(mut child: Process, log: &Path, limit: Duration) {
        let done = wait_for(limit, || child.try_wait().unwrap().is_some());
        if !done {
            let _ = child.kill();
        }
        let status = child.wait().unwrap();
        let text = std::fs::read_to_string(log).unwrap_or_default();
        assert!(done && status.success(), "process failed ({status}):\n{}", &text[text.len().saturating_sub(4000)..]);
    }

    /// A run with `--local-workers n`, to completion.
    pub fn run_local(dir: &Path, cfg: &Path, name: &str, n: usize) -> PathBuf {
        let run = dir.join(name);
        let child = learner(cfg, &run, &["--local-workers", &n.to_string()]);
        finish(child, &run.with_extension("log"), Duration::from_secs(240));
        run
    }
}
