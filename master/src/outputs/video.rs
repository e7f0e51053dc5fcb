//! A video of one episode of a policy: the episode runs here, exactly as a worker runs it, and
//! its `qpos` after the reset and after every step goes to MuJoCo's own offscreen renderer (its
//! Python bindings, on EGL: no display) through `render_episode.py`, which writes a GIF.

use std::path::Path;
use std::process::Command;

use aerl_proto::messages::Mode;
use aerl_proto::rollout::RolloutRequest;
use aerl_worker::{Env, EnvId, Roller};
use anyhow::Context;

use crate::outputs::policy_file::PolicyFile;

/// The renderer, run by the Python of `AERL_PYTHON` (which `scripts/setup.sh` sets).
const RENDER: &str = include_str!("render_episode.py");

/// One deterministic episode's states: `qpos` after the reset and after every step.
pub struct Trajectory {
    pub env: EnvId,
    /// Seconds of simulated time per step (`timestep x frame_skip`).
    pub dt: f64,
    pub qpos: Vec<Vec<f64>>,
    /// The episode's return.
    pub fitness: f64,
}

/// The deterministic episode of `policy` on reset seed `seed`, recorded.
pub fn record(policy: &PolicyFile, seed: u64, assets: &Path) -> anyhow::Result<Trajectory> {
    let env = Env::new(policy.env, assets)?;
    let dt = env.dt();
    let mut roller = Roller::new(env, policy.layout);
    let req = RolloutRequest::unmutated(policy.individual.as_slice(), Mode::Deterministic, seed, false);
    roller.prepare(&req)?;
    let mut qpos = Vec::new();
    let out = roller.episode_observed(Mode::Deterministic, seed, false, |env| qpos.push(env.qpos().to_vec()))?;
    Ok(Trajectory { env: policy.env, dt, qpos, fitness: out.fitness })
}

/// How a video is drawn: its size in pixels, its frame rate, its length.
#[derive(Clone, Copy, Debug)]
pub struct Look {
    pub width: u32,
    pub height: u32,
    /// At most this many frames a second (steps are skipped to keep it; real time is kept).
    pub fps: f64,
    /// At most this many seconds of the episode, from its start.
    pub seconds: f64,
}

/// Renders `trajectory` into the GIF `out`; returns the frames written.
pub fn render(trajectory: &Trajectory, assets: &Path, out: &Path, look: Look) -> anyhow::Result<usize> {
    anyhow::ensure!(
        out.extension().is_some_and(|e| e.eq_ignore_ascii_case("gif")),
        "--video {}: the video is a GIF; name the file *.gif",
        out.display()
    );
    anyhow::ensure!(look.width >= 16 && look.height >= 16, "a video needs at least 16 x 16 pixels");
    anyhow::ensure!(look.fps > 0.0 && look.seconds > 0.0, "a video needs a positive frame rate and length");
    let stride = ((1.0 / trajectory.dt) / look.fps).ceil().max(1.0) as usize;
    let frames = ((look.seconds / trajectory.dt).floor() as usize + 1).min(trajectory.qpos.len());
    let states: Vec<&Vec<f64>> = trajectory.qpos[..frames].iter().step_by(stride).collect();
    let job = serde_json::json!({
        "xml": assets.join(trajectory.env.xml_file()),
        "qpos": states,
        "fps": 1.0 / (trajectory.dt * stride as f64),
        "width": look.width,
        "height": look.height,
        "out": out,
        "track_body": track_body(trajectory.env),
    });
    let job_file = tempfile(out)?;
    std::fs::write(&job_file, job.to_string())?;
    let python = std::env::var("AERL_PYTHON").unwrap_or_else(|_| "python3".into());
    let result = Command::new(&python)
        .arg("-c")
        .arg(RENDER)
        .arg(&job_file)
        .env("MUJOCO_GL", std::env::var("MUJOCO_GL").unwrap_or_else(|_| "egl".into()))
        .output()
        .with_context(|| {
            format!("cannot run {python} to render the video (set AERL_PYTHON, or run through scripts/aerl)")
        });
    let _ = std::fs::remove_file(&job_file);
    let result = result?;
    anyhow::ensure!(
        result.status.success(),
        "rendering {} failed ({}): {}",
        out.display(),
        result.status,
        String::from_utf8_lossy(&result.stderr).trim()
    );
    Ok(states.len())
}

/// The body the camera follows: the torso of the walkers and the swimmer, the cart of the pendulum.
fn track_body(env: EnvId) -> usize {
    match env {
        EnvId::InvertedPendulum => 0,
        _ => 1,
    }
}

/// A file for the render job beside `out`.
fn tempfile(out: &Path) -> anyhow::Result<std::path::PathBuf> {
    let dir = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    anyhow::ensure!(dir.is_dir(), "--video {}: no directory {}", out.display(), dir.display());
    Ok(dir.join(format!(".{}.render-{}.json", out.file_name().unwrap().to_string_lossy(), std::process::id())))
}
