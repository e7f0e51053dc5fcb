//! Rollout benchmark: per task, env steps/s of a worker rollout (policy forward, observation,
//! reward, transitions recorded; the policy built once), of a bare `mj_step` loop replaying the same episodes' actions
//! with the same frame skip and resets in the same process, and of Gymnasium + a NumPy MLP
//! policy (`worker/benches/gym_numpy.py`), with the ratios. Target: rollout >= 0.85 x bare.
//! The rollout is timed on the vector unit workers use (AVX2 where present) and, where the CPU
//! has it, on AVX-512 (all give the same bits), so the two can be compared in one run.
//! `rebuild ms` is the per-rollout cost of rebuilding a mutated individual from its seed;
//! `fwd us` one forward pass alone, `read us` one read of as many bytes as the network's
//! parameters from cache (a sum, the forward's memory traffic without its arithmetic), `step us`
//! the bare physics of one env step, and `limit` the ratio a forward costing only that read would
//! give, `step / (step + read)`: the forward reads every weight once per step, so no rollout of
//! this network in f32 gets past it on this core.
//!
//! Run: `scripts/bench.sh rollout [STEPS]` (sources the set-up, builds in release, runs this).

use std::process::Command;
use std::time::Instant;

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_worker::{Env, EnvId, Episode, Mode, Roller, RolloutRequest};

/// Rounds of (rollout, bare) measurements; the best of each is reported.
const ROUNDS: usize = 5;

/// An episode to replay through bare physics: its reset seed and its actions.
type Replayed = (u64, Vec<Vec<f32>>);

fn main() {
    let steps: usize = std::env::args().nth(1).map(|s| s.parse().expect("STEPS must be a number")).unwrap_or(20_000);
    let assets = std::path::PathBuf::from(
        std::env::var_os("AERL_ASSETS").expect("AERL_ASSETS unset: run scripts/bench.sh rollout"),
    );
    let python = std::env::var_os("AERL_PYTHON").expect("AERL_PYTHON unset: run scripts/bench.sh rollout");
    let peer = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/gym_numpy.py");
    println!("{steps} env steps per measurement, one thread; the Rust loops best of {ROUNDS}, taken in turns\n");
    println!(
        "{:<20} {:>12} {:>12} {:>8} {:>12} {:>9} {:>12} {:>11} {:>8} {:>8} {:>8} {:>8}",
        "task",
        "rollout/s",
        "bare/s",
        "ratio",
        "gym+np/s",
        "vs gym",
        "rebuild ms",
        "avx512",
        "fwd us",
        "read us",
        "step us",
        "limit"
    );
    println!("(rollout/s on {:?}, what workers use here; avx512: the ratio on AVX-512)", aerl_worker::Simd::detect());
    for id in EnvId::ALL {
        let mut roller = Roller::new(Env::new(id, &assets).unwrap(), PolicyLayout::paper(id.obs_dim(), id.act_dim()));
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
        let run_rollouts = |roller: &mut Roller| -> (f64, Vec<Replayed>) {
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
        // The episodes once, for the bare loop to replay.
        let (_, episodes) = run_rollouts(&mut roller);
        let (low, high) = (roller.env_mut().action_low().to_vec(), roller.env_mut().action_high().to_vec());
        let ctrls: Vec<Vec<Vec<f64>>> = episodes
            .iter()
            .map(|(_, acts)| {
                acts.iter()
                    .map(|a| {
                        a.iter()
                            .enumerate()
                            .map(|(i, &t)| aerl_proto::layout::scale_action(t, low[i], high[i]) as f64)
                            .collect()
                    })
                    .collect()
            })
            .collect();
        // Bare physics: same resets, same (scaled) actions, frame_skip mj_steps, nothing else.
        let bare = |roller: &mut Roller| -> f64 {
            let env = roller.env_mut();
            let mut n = 0usize;
            let t0 = Instant::now();
            for ((seed, _), ctrl) in episodes.iter().zip(&ctrls) {
                env.reset(Some(*seed));
                for c in ctrl {
                    env.set_ctrl_unchecked(c);
                    env.simulate(id.frame_skip());
                }
                n += ctrl.len();
            }
            n as f64 / t0.elapsed().as_secs_f64()
        };
        // Rollouts (the vector unit workers use, then AVX-512 where there is one) and bare physics, taken in
        // turns so that a machine whose speed drifts affects all three alike; the best of each.
        let used = aerl_worker::Simd::detect();
        let simds = if aerl_worker::Simd::available().contains(&aerl_worker::Simd::Avx512) {
            vec![used, aerl_worker::Simd::Avx512]
        } else {
            vec![used]
        };
        let (mut best, mut best_bare) = (vec![0.0f64; simds.len()], 0.0f64);
        for _ in 0..ROUNDS {
            for (k, &simd) in simds.iter().enumerate() {
                roller.set_simd(simd);
                roller.prepare(&req).unwrap();
                best[k] = best[k].max(run_rollouts(&mut roller).0);
            }
            best_bare = best_bare.max(bare(&mut roller));
        }
        roller.set_simd(aerl_worker::Simd::detect());
        roller.prepare(&req).unwrap();
        let best_rollout = best[0];
        let avx512 = (simds.len() > 1).then(|| best[1]);
        // Rebuilding a mutated individual from its seed (once per rollout in a generation).
        let t0 = Instant::now();
        for s in 0..20 {
            roller
                .prepare(&RolloutRequest { episode: Episode { noise_seed: s, lambda: 0.05, ..req.episode }, ..req })
                .unwrap();
        }
        let rebuild_ms = t0.elapsed().as_secs_f64() * 1e3 / 20.0;
        // The forward alone, one observation after another, beside the physics of one env step.
        let mut policy = aerl_worker::Policy::new(layout, &blob).unwrap();
        let mut obs = vec![0.1f64; layout.obs_dim];
        let t0 = Instant::now();
        for i in 0..20_000 {
            obs[i % layout.obs_dim] = policy.mean(&obs)[0] as f64;
        }
        let forward_us = t0.elapsed().as_secs_f64() * 1e6 / 20_000.0;
        let read_us = read_us(&blob);
        let out = Command::new(&python)
            .args([peer, id.id(), &steps.to_string()])
            .env_remove("OPENBLAS_CORETYPE")
            .env_remove("OPENBLAS_L2_SIZE")
            .env("OMP_NUM_THREADS", "1")
            .env("OPENBLAS_NUM_THREADS", "1")
            .output()
            .expect("cannot run the Gymnasium peer");
        assert!(out.status.success(), "gym_numpy.py failed: {}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        let gym: f64 = text
            .split(':')
            .nth(1)
            .and_then(|v| v.trim().trim_end_matches('}').trim().parse().ok())
            .expect("peer output");
        println!(
            "{:<20} {:>12.0} {:>12.0} {:>7.3}x {:>12.0} {:>8.1}x {:>12.2} {:>10} {:>8.2} {:>8.2} {:>8.2} {:>7.3}x",
            id.id(),
            best_rollout,
            best_bare,
            best_rollout / best_bare,
            gym,
            best_rollout / gym,
            rebuild_ms,
            avx512.map_or("-".to_string(), |a| format!("{:.3}x", a / best_bare)),
            forward_us,
            read_us,
            1e6 / best_bare,
            (1e6 / best_bare) / (1e6 / best_bare + read_us)
        );
    }
}

/// Microseconds to read `values` once, on average over 20,000 reads back to back (as the forward
/// is timed): a sum in 64 independent lanes, vectorised at the width workers use.
fn read_us(values: &[f32]) -> f64 {
    let t0 = Instant::now();
    let mut sink = 0f32;
    for _ in 0..20_000 {
        sink += sum(std::hint::black_box(values));
    }
    std::hint::black_box(sink);
    t0.elapsed().as_secs_f64() * 1e6 / 20_000.0
}

fn sum(values: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2.
        return unsafe { sum_avx2(values) };
    }
    sum_lanes(values)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sum_avx2(values: &[f32]) -> f32 {
    sum_lanes(values)
}

#[inline(always)]
fn sum_lanes(values: &[f32]) -> f32 {
    let mut acc = [0f32; 64];
    for chunk in values.chunks_exact(64) {
        for (a, &v) in acc.iter_mut().zip(chunk) {
            *a += v;
        }
    }
    acc.iter().sum::<f32>() + values.chunks_exact(64).remainder().iter().sum::<f32>()
}
