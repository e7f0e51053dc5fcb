//! SAC update benchmark: updates/s of AERL's SAC (tch) against Stable-Baselines3's SAC
//! (`master/benches/sb3_sac.py`) on the same task shapes, networks (256, 256), batch 256 and
//! threads, from a replay buffer of random transitions, in one run; prints the ratio.
//! Target: >= 1.5x on CPU, >= 3x on a GPU.
//!
//! Run: `scripts/bench-sac.sh [--env HalfCheetah-v5] [--updates 1000] [--threads 2] [--device cpu|cuda]`.

use std::process::Command;
use std::time::Instant;

use aerl_master::algo::replay::Replay;
use aerl_master::algo::sac::{Direction, Sac, SacParams};
use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_worker::{Task, Transitions};
use tch::Device;

fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
}

fn main() -> anyhow::Result<()> {
    let task: Task = arg("--env", "HalfCheetah-v5").parse()?;
    let updates: usize = arg("--updates", "1000").parse()?;
    let threads: i32 = arg("--threads", "2").parse()?;
    let device_name = arg("--device", "cpu");
    let device = if device_name == "cuda" { Device::Cuda(0) } else { Device::Cpu };
    tch::set_num_threads(threads);
    let layout = PolicyLayout::paper(task.obs_dim(), task.act_dim());
    let params = SacParams { lr: 3e-4, gamma: 0.99, tau: 0.005, direction: Direction::None, kappa: 0.0 };
    let mut sac = Sac::new(layout, params, device, 0)?;
    let (o, a, n) = (layout.obs_dim, layout.act_dim, 10_000);
    let mut rng = NoiseRng::new(1);
    let mut normal = |k: usize| (0..k).map(|_| rng.standard_normal() as f32).collect::<Vec<f32>>();
    let tr = Transitions {
        obs_dim: o,
        act_dim: a,
        obs: normal(n * o),
        act: normal(n * a).into_iter().map(|v| v.tanh()).collect(),
        reward: normal(n),
        next_obs: normal(n * o),
        terminated: (0..n).map(|i| i % 100 == 99).collect(),
    };
    let mut replay = Replay::new(100_000, o, a, 2);
    replay.push(&tr);
    for _ in 0..20 {
        let b = replay.sample(256, device);
        sac.update(&b, None);
    }
    let t0 = Instant::now();
    for _ in 0..updates {
        let b = replay.sample(256, device);
        sac.update(&b, None);
    }
    let ours = updates as f64 / t0.elapsed().as_secs_f64();
    println!("{} on {device_name}, {threads} threads, batch 256, (256, 256) networks, {updates} updates", task.id());
    println!("AERL SAC  {ours:>8.1} updates/s  ({:.2} ms/update)", 1e3 / ours);
    let python = std::env::var_os("AERL_PYTHON").expect("AERL_PYTHON unset: run scripts/bench-sac.sh");
    let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/sb3_sac.py");
    let out = Command::new(python)
        .args([peer, task.id(), &updates.to_string(), &threads.to_string(), &device_name])
        .output()?;
    anyhow::ensure!(out.status.success(), "sb3_sac.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let sb3: f64 = String::from_utf8_lossy(&out.stdout).trim().parse()?;
    println!("SB3 SAC   {sb3:>8.1} updates/s  ({:.2} ms/update)", 1e3 / sb3);
    println!("ratio     {:>8.2}x", ours / sb3);
    Ok(())
}
