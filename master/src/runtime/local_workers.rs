//! The embedded default: `aerl-worker` processes started by the learner on this machine,
//! connected to the learner's own router over loopback. They die with the learner (SIGTERM
//! when it exits, and the kernel's parent-death signal if it is killed).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;

use aerl_node::credentials::Credential;

/// The `aerl-worker` binary: `$AERL_WORKER_BIN`, or the one next to this executable.
pub fn worker_binary() -> anyhow::Result<PathBuf> {
    if let Some(p) = std::env::var_os("AERL_WORKER_BIN") {
        return Ok(PathBuf::from(p));
    }
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let path = exe.with_file_name("aerl-worker");
    anyhow::ensure!(
        path.is_file(),
        "cannot find the aerl-worker binary at {} (build it with `cargo build --release --bins`, or set AERL_WORKER_BIN)",
        path.display()
    );
    Ok(path)
}

/// How many local workers fit this machine next to the learner: one per core but one.
pub fn fitting() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get()).saturating_sub(1).max(1)
}

/// Worker processes owned by the learner.
pub struct LocalWorkers {
    children: Vec<Child>,
}

impl LocalWorkers {
    /// Starts `n` workers of one slot each, connected to `endpoint`, logging to
    /// `log_dir/worker-K.log`; worker K presents `credentials[K]` (handed on its standard input,
    /// never on disk), if there are credentials.
    pub fn spawn(
        n: usize,
        endpoint: &str,
        assets: &Path,
        log_dir: &Path,
        extra_args: &[String],
        credentials: &[Credential],
    ) -> anyhow::Result<Self> {
        let bin = worker_binary()?;
        std::fs::create_dir_all(log_dir).with_context(|| format!("cannot create {}", log_dir.display()))?;
        anyhow::ensure!(
            credentials.is_empty() || credentials.len() == n,
            "{} credentials for {n} local workers",
            credentials.len()
        );
        let mut workers = LocalWorkers { children: Vec::with_capacity(n) };
        for k in 0..n {
            let log_path = log_dir.join(format!("worker-{k}.log"));
            let log = File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
            let mut cmd = Command::new(&bin);
            cmd.args(["--connect", endpoint, "--slots", "1", "--assets"])
                .arg(assets)
                .args(extra_args)
                .args(credentials.get(k).map(|_| ["--credentials", "-"]).into_iter().flatten())
                .stdin(if credentials.is_empty() { Stdio::null() } else { Stdio::piped() })
                .stdout(log.try_clone()?)
                .stderr(log);
            // SAFETY: prctl is async-signal-safe; it only asks for SIGTERM when the parent dies.
            unsafe {
                use std::os::unix::process::CommandExt;
                cmd.pre_exec(|| {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                    Ok(())
                });
            }
            let mut child = cmd.spawn().with_context(|| format!("cannot start {}", bin.display()))?;
            if let (Some(c), Some(mut stdin)) = (credentials.get(k), child.stdin.take()) {
                // The worker reads to the end: dropping the pipe here closes it.
                use std::io::Write;
                stdin
                    .write_all(format!("{}\n", c.line()).as_bytes())
                    .context("cannot hand a local worker its credential")?;
            }
            workers.children.push(child);
        }
        Ok(workers)
    }

    /// Process ids of the workers (tests kill them).
    pub fn pids(&self) -> Vec<u32> {
        self.children.iter().map(Child::id).collect()
    }
}

impl Drop for LocalWorkers {
    /// SIGTERM to every worker, then up to 5 s for them to finish their episode, then SIGKILL.
    fn drop(&mut self) {
        for c in &self.children {
            // SAFETY: signalling our own child by pid.
            unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for c in &mut self.children {
            while Instant::now() < deadline && matches!(c.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}
