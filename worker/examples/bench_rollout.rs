//! Rollout benchmark: per task, env steps/s of a worker rollout (policy forward, observation,
//! reward, transitions recorded; the policy built once), of a bare `mj_step` loop replaying the same episodes' actions
//! with the same frame skip and resets in the same process, and of Gymnasium + a NumPy MLP
//! policy (`worker/benches/gym_numpy.py`), with the ratios. Target: rollout >= 0.85 x bare.
//! `rebuild ms` is the per-rollout cost of rebuilding a mutated individual from its seed.
//!
//! Run: `scripts/bench-rollout.sh [STEPS]` (sources the set-up, builds in release, runs this).

use std::process::Command;
use std::time::Instant;

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_worker::{Env, Mode, Roller, RolloutRequest, Task};

fn main() {
    let steps: usize = std::env::args().nth(1).map(|s| s.parse().expect("STEPS must be a number")).unwrap_or(20_000);
    let assets = std::path::PathBuf::from(std::env::var_os("AERL_ASSETS").expect("AERL_ASSETS unset: run scripts/bench-rollout.sh"));
    let python = std::env::var_os("AERL_PYTHON").expect("AERL_PYTHON unset: run scripts/bench-rollout.sh");
    let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/gym_numpy.py");
    println!("{steps} env steps per measurement, one thread; best of 3 for the Rust loops\n");
    println!(
        "{:<20} {:>12} {:>12} {:>8} {:>12} {:>9} {:>12}",
        "task", "rollout/s", "bare/s", "ratio", "gym+np/s", "vs gym", "rebuild ms"
    );
    for task in Task::ALL {
        let mut roller = Roller::new(Env::new(task, &assets).unwrap(), PolicyLayout::paper(task.obs_dim(), task.act_dim()));
        let layout = roller.layout();
        let mut blob = vec![0f32; layout.individual_len()];
        let mut rng = NoiseRng::new(1);
        for (_, shape, off) in layout.tensors(false) {
            let bound = 1.0 / (*shape.last().unwrap() as f64).sqrt();
            let n: usize = shape.iter().product();
            blob[off..off + n].iter_mut().for_each(|p| *p = rng.uniform_in(-bound, bound) as f32);
        }
        // The episodes to time: rollouts of one policy (built once; rebuilding is timed apart)
        // until `steps` steps are reached.
        let req = RolloutRequest::unmutated(&blob[..], Mode::Deterministic, 0, true);
        roller.prepare(&req).unwrap();
        let run_rollouts = |roller: &mut Roller| -> (f64, Vec<(u64, Vec<Vec<f32>>)>) {
            let (mut done, mut seed, mut episodes) = (0usize, 0u64, Vec::new());
            let t0 = Instant::now();
            while done < steps {
                let out = roller.episode(Mode::Deterministic, seed, true).unwrap();
                done += out.steps as usize;
                let tr = out.transitions.unwrap();
                episodes.push((seed, tr.act.chunks(layout.act_dim).map(|c| c.to_vec()).collect()));
                seed += 1;
            }
            (done as f64 / t0.elapsed().as_secs_f64(), episodes)
        };
        let mut best_rollout = 0.0f64;
        let mut episodes = Vec::new();
        for _ in 0..3 {
            let (rate, eps) = run_rollouts(&mut roller);
            best_rollout = best_rollout.max(rate);
            episodes = eps;
        }
        // Bare physics: same resets, same (scaled) actions, frame_skip mj_steps, nothing else.
        let env = roller.env_mut();
        let (low, high) = (env.action_low().to_vec(), env.action_high().to_vec());
        let ctrls: Vec<Vec<Vec<f64>>> = episodes
            .iter()
            .map(|(_, acts)| acts.iter().map(|a| a.iter().enumerate().map(|(i, &t)| aerl_proto::layout::scale_action(t, low[i], high[i]) as f64).collect()).collect())
            .collect();
        let mut best_bare = 0.0f64;
        for _ in 0..3 {
            let mut n = 0usize;
            let t0 = Instant::now();
            for ((seed, _), ctrl) in episodes.iter().zip(&ctrls) {
                env.reset(Some(*seed));
                for c in ctrl {
                    env.set_ctrl_unchecked(c);
                    env.simulate(task.frame_skip());
                }
                n += ctrl.len();
            }
            best_bare = best_bare.max(n as f64 / t0.elapsed().as_secs_f64());
        }
        // Rebuilding a mutated individual from its seed (once per rollout in a generation).
        let t0 = Instant::now();
        for s in 0..20 {
            roller.prepare(&RolloutRequest { noise_seed: s, lambda: 0.05, ..req }).unwrap();
        }
        let rebuild_ms = t0.elapsed().as_secs_f64() * 1e3 / 20.0;
        let out = Command::new(&python)
            .args([peer, task.id(), &steps.to_string()])
            .env_remove("OPENBLAS_CORETYPE")
            .env_remove("OPENBLAS_L2_SIZE")
            .env("OMP_NUM_THREADS", "1")
            .env("OPENBLAS_NUM_THREADS", "1")
            .output()
            .expect("cannot run the Gymnasium peer");
        assert!(out.status.success(), "gym_numpy.py failed: {}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        let gym: f64 = text.split(':').nth(1).and_then(|v| v.trim().trim_end_matches('}').trim().parse().ok()).expect("peer output");
        println!(
            "{:<20} {:>12.0} {:>12.0} {:>7.3}x {:>12.0} {:>8.1}x {:>12.2}",
            task.id(),
            best_rollout,
            best_bare,
            best_rollout / best_bare,
            gym,
            best_rollout / gym,
            rebuild_ms
        );
    }
}
