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
