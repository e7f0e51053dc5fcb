//! MuJoCo's warnings reach `tracing` and no `MUJOCO_LOG.TXT` appears in the working directory.
//! (Its own test binary: it changes the process's working directory.)

use std::io::Write;
use std::sync::{Arc, Mutex};

use aerl_worker::{Env, EnvId};

#[derive(Clone, Default)]
struct Capture(Arc<Mutex<Vec<u8>>>);

impl Write for Capture {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

#[test]
fn mujoco_warnings_go_to_tracing_not_to_a_log_file() {
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("run through scripts/test.sh"));
    let capture = Capture::default();
    let sink = capture.clone();
    tracing_subscriber::fmt().with_writer(move || sink.clone()).with_ansi(false).init();
    let dir = std::env::temp_dir().join(format!("aerl-mjlog-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::env::set_current_dir(&dir).unwrap();

    let mut env = Env::new(EnvId::HalfCheetah, &assets).unwrap();
    env.reset(Some(0));
    // A NaN control makes MuJoCo warn (mjWARN_BADCTRL); Env::step would refuse it, so go under it.
    env.set_ctrl_unchecked(&[f64::NAN; 6]);
    env.simulate(1);

    let logged = String::from_utf8(capture.0.lock().unwrap().clone()).unwrap();
    assert!(
        logged.contains("WARN") && logged.to_lowercase().contains("ctrl"),
        "no MuJoCo warning in tracing: {logged:?}"
    );
    assert!(!dir.join("MUJOCO_LOG.TXT").exists(), "MuJoCo wrote MUJOCO_LOG.TXT");
    std::fs::remove_dir_all(&dir).unwrap();
}
