//! SAC update benchmark: updates/s of AERL's SAC (tch) against Stable-Baselines3's SAC
//! (`master/benches/sb3_sac.py`) on the same task shapes, networks (256, 256 unless `--hidden`), batch 256 and
//! threads (ours: `--threads` lanes of single-threaded torch, at most two; SB3: torch's threads), from a replay buffer of random transitions, in one run; prints the ratio.
//! Beside it, the floor: the update's matrix products alone (the same shapes, as many, on the
//! same threads, back to back into preallocated outputs), the update's time as a multiple of
//! that floor, and GFLOP/s against this machine's measured matrix throughput (a 1024-cube sgemm).
//! Each side runs in ten timed blocks and reports its median and best block, so that a machine
//! whose speed drifts within minutes still gives a ratio taken like for like.
//!
//! Run: `scripts/bench.sh sac [--env HalfCheetah-v5] [--updates 1000] [--threads 2] [--hidden 256] [--device cpu|cuda]`.

use std::process::Command;
use std::time::Instant;

use aerl_master::algo::replay::{Replay, Source};
use aerl_master::algo::sac::{Direction, Sac, SacParams};
use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_worker::{EnvId, Transitions};
use tch::Device;

fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).cloned().unwrap_or_else(|| default.to_string())
}

fn main() -> anyhow::Result<()> {
    let env: EnvId = arg("--env", "HalfCheetah-v5").parse()?;
    let updates: usize = arg("--updates", "1000").parse()?;
    let threads: i32 = arg("--threads", "2").parse()?;
    let device_name = arg("--device", "cpu");
    let learner = aerl_master::learner::prepare(&device_name)?;
    let device = learner.device();
    let hidden: usize = arg("--hidden", "256").parse()?;
    let layout = PolicyLayout { hidden: [hidden; 2], ..PolicyLayout::paper(env.obs_dim(), env.act_dim()) };
    let params =
        SacParams { lr: 3e-4, gamma: 0.99, tau: 0.005, direction: Direction::None, kappa: 0.0, squash_epsilon: 0.0 };
    let mut sac = Sac::new(layout, params, learner, 0)?;
    // The learner runs torch single-threaded and its own halves on up to two threads.
    sac.set_threads((threads as usize).clamp(1, 2));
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
    replay.push(&tr, Source::Exploration);
    for _ in 0..20 {
        let b = replay.sample(256, device);
        sac.update(&b, None);
    }
    // Blocks of updates, then of the products alone, then of the peer, then updates again: this
    // machine's speed can drift within minutes, so our blocks bracket the peer's (both runs
    // pooled), each side reports its median block and its best block, and the ratios are taken
    // block against block (best against best, median against median).
    let block = (updates / BLOCKS).max(1);
    let mut run_ours = || -> Vec<f64> {
        (0..BLOCKS)
            .map(|_| {
                let t0 = Instant::now();
                for _ in 0..block {
                    let b = replay.sample(256, device);
                    sac.update(&b, None);
                }
                block as f64 / t0.elapsed().as_secs_f64()
            })
            .collect()
    };
    let first = run_ours();
    println!(
        "{} on {device_name}, {threads} threads, batch 256, ({hidden}, {hidden}) networks, {BLOCKS} blocks of {block} updates",
        env.id()
    );
    let ours = Rates::of(first.iter().copied());
    println!("AERL SAC  {ours} (before the peer)");
    // The floor and the machine's throughput: torch's own threads, as many as the update had.
    tch::set_num_threads(threads);
    let products = update_products(&layout, 256);
    let flop: f64 = products.iter().map(|&(b, m, k, n)| 2.0 * (b * m * k * n) as f64).sum();
    let floor = Rates::of((0..BLOCKS).map(|_| 1.0 / time_products(&products, block, device)));
    let peak = machine_gflops(device);
    println!("floor     {floor}: its {} matrix products alone ({:.3} GFLOP)", products.len(), flop / 1e9);
    println!(
        "          the update takes {:.2}x the floor (median blocks), {:.2}x (best blocks)",
        floor.median / ours.median,
        floor.best / ours.best
    );
    println!(
        "GFLOP/s   update {:.1}, products alone {:.1} (best blocks), this machine's sgemm (1024^3) {:.1}: the update at {:.0}% of it",
        flop * ours.best / 1e9,
        flop * floor.best / 1e9,
        peak,
        100.0 * flop * ours.best / 1e9 / peak
    );
    let python = std::env::var_os("AERL_PYTHON").expect("AERL_PYTHON unset: run scripts/bench.sh sac");
    let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/sb3_sac.py");
    let out = Command::new(python)
        .args([
            peer,
            env.id(),
            &updates.to_string(),
            &threads.to_string(),
            &device_name,
            &BLOCKS.to_string(),
            &hidden.to_string(),
        ])
        .output()?;
    anyhow::ensure!(out.status.success(), "sb3_sac.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let sb3 = String::from_utf8_lossy(&out.stdout);
    let sb3 = Rates::of(sb3.split_whitespace().map(|r| r.parse::<f64>()).collect::<Result<Vec<_>, _>>()?);
    println!("SB3 SAC   {sb3}");
    // The learner's own setting again: torch single-threaded, the halves on the lanes.
    tch::set_num_threads(1);
    let second = run_ours();
    println!("AERL SAC  {} (after the peer)", Rates::of(second.iter().copied()));
    let ours = Rates::of(first.into_iter().chain(second));
    println!("AERL SAC  {ours} (both runs)");
    println!(
        "ratio     {:>8.2}x (median blocks), {:.2}x (best blocks)",
        ours.median / sb3.median,
        ours.best / sb3.best
    );
    Ok(())
}

/// Timed blocks per side.
const BLOCKS: usize = 10;

/// Per-block rates (updates/s): their median and their best.
struct Rates {
    median: f64,
    best: f64,
}

impl Rates {
    fn of(rates: impl IntoIterator<Item = f64>) -> Self {
        let mut r: Vec<f64> = rates.into_iter().collect();
        assert!(!r.is_empty(), "no timed blocks");
        r.sort_by(f64::total_cmp);
        Rates { median: r[r.len() / 2], best: r[r.len() - 1] }
    }
}

impl std::fmt::Display for Rates {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "{:>8.1} updates/s median block, {:.1} best ({:.2} / {:.2} ms/update)",
            self.median,
            self.best,
            1e3 / self.median,
            1e3 / self.best
        )
    }
}

/// The matrix products of one SAC update as `(batch, m, k, n)`: `batch` products of `[m, k] x
/// [k, n]`, in the update's order. `B` rows, the twin critic batched in pairs.
fn update_products(l: &PolicyLayout, b: usize) -> Vec<(usize, usize, usize, usize)> {
    let (o, a, h1, h2) = (l.obs_dim, l.act_dim, l.hidden[0], l.hidden[1]);
    let i = o + a;
    // Forward of the twin critic, and of the actor (trunk, mean and log-std heads).
    let critic = [(2, b, i, h1), (2, b, h1, h2), (2, b, h2, 1)];
    let actor = [(1, b, o, h1), (1, b, h1, h2), (1, b, h2, a), (1, b, h2, a)];
    let mut p = Vec::new();
    // Target: the actor on s', the target critic on (s', a').
    p.extend(actor);
    p.extend(critic);
    // Critic loss: forward, then the weight gradients of every layer and the input gradients of
    // the layers above the first.
    p.extend(critic);
    p.extend([(2, h2, b, 1), (2, b, 1, h2), (2, h1, b, h2), (2, b, h2, h1), (2, i, b, h1)]);
    // Actor loss: the actor on s, the critic on (s, a) as a constant, its input gradients down
    // to the action (each row through its minimum critic alone: half the rows each, on
    // average), then the actor's weight and input gradients.
    p.extend(actor);
    p.extend(critic);
    p.extend([(2, b / 2, h2, h1), (2, b / 2, h1, a)]);
    p.extend([
        (1, h2, b, a),
        (1, b, a, h2),
        (1, h2, b, a),
        (1, b, a, h2),
        (1, h1, b, h2),
        (1, b, h2, h1),
        (1, h1, b, o),
    ]);
    p
}

/// Seconds per update of `products` alone, run `updates` times into preallocated outputs.
fn time_products(products: &[(usize, usize, usize, usize)], updates: usize, device: Device) -> f64 {
    let t =
        |d: &[usize]| tch::Tensor::randn(d.iter().map(|&x| x as i64).collect::<Vec<_>>(), (tch::Kind::Float, device));
    let mut ops: Vec<(tch::Tensor, tch::Tensor, tch::Tensor)> = products
        .iter()
        .map(|&(bt, m, k, n)| {
            if bt == 1 {
                (t(&[m, k]), t(&[k, n]), t(&[m, n]))
            } else {
                (t(&[bt, m, k]), t(&[bt, k, n]), t(&[bt, m, n]))
            }
        })
        .collect();
    let mut run = |times: usize| {
        for _ in 0..times {
            for (x, y, out) in ops.iter_mut() {
                let _ = if x.dim() == 2 { x.mm_out(out, y) } else { x.bmm_out(out, y) };
            }
        }
        if device != Device::Cpu {
            tch::Cuda::synchronize(0);
        }
    };
    run(20);
    let t0 = Instant::now();
    run(updates);
    t0.elapsed().as_secs_f64() / updates as f64
}

/// This machine's single-precision matrix throughput in GFLOP/s: a 1024-cube product, repeated.
fn machine_gflops(device: Device) -> f64 {
    let (n, reps) = (1024i64, 30);
    let x = tch::Tensor::randn([n, n], (tch::Kind::Float, device));
    let out = tch::Tensor::zeros([n, n], (tch::Kind::Float, device));
    for _ in 0..3 {
        let _ = x.mm_out(&out, &x);
    }
    let t0 = Instant::now();
    for _ in 0..reps {
        let _ = x.mm_out(&out, &x);
    }
    if device != Device::Cpu {
        tch::Cuda::synchronize(0);
    }
    2.0 * (n * n * n) as f64 * reps as f64 / t0.elapsed().as_secs_f64() / 1e9
}
