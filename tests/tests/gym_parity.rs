//! Parity with Gymnasium itself: from the same initial `qpos`/`qvel` and the same actions, the
//! Rust tasks and Gymnasium 1.4.0 (same MuJoCo 3.17.0) agree on every observation, reward,
//! reward term, termination and truncation flag to 1e-9 relative (1e-12 absolute near zero);
//! and reset noise has Gymnasium's distribution.

use aerl_proto::noise::NoiseRng;
use aerl_tests::{assets, close, num, nums, python};
use aerl_worker::envs::reward_term_names;
use aerl_worker::{Env, EnvId};
use serde_json::{Value, json};

const REL: f64 = 1e-9;
const ABS: f64 = 1e-12;

/// One episode to replay on both sides.
struct Episode {
    label: String,
    qpos: Vec<f64>,
    qvel: Vec<f64>,
    actions: Vec<Vec<f32>>,
}

/// Actions inside the bounds: a random walk (smooth, like a policy) mixed with uniform jumps.
fn actions(env: &Env, seed: u64, n: usize) -> Vec<Vec<f32>> {
    let mut rng = NoiseRng::new(seed);
    let (lo, hi) = (env.action_low().to_vec(), env.action_high().to_vec());
    let mut a: Vec<f64> = vec![0.0; lo.len()];
    (0..n)
        .map(|t| {
            for (i, ai) in a.iter_mut().enumerate() {
                let (l, h) = (lo[i] as f64, hi[i] as f64);
                *ai = if t % 50 < 10 {
                    rng.uniform_in(l, h)
                } else {
                    (*ai + 0.2 * (h - l) * (rng.uniform() - 0.5)).clamp(l, h)
                };
            }
            a.iter().map(|&v| v as f32).collect()
        })
        .collect()
}

/// Random initial states from the Rust reset.
fn episodes(id: EnvId) -> Vec<Episode> {
    let mut env = Env::new(id, &assets()).unwrap();
    let mut eps = Vec::new();
    for seed in [0u64, 1, 2] {
        env.reset(Some(1000 + seed));
        eps.push(Episode {
            label: format!("reset seed {}", 1000 + seed),
            qpos: env.qpos().to_vec(),
            qvel: env.qvel().to_vec(),
            actions: actions(&env, 77 + seed, 1000),
        });
    }
    eps
}

#[test]
fn every_task_matches_gymnasium_step_for_step() {
    let mut failures = Vec::new();
    for task in EnvId::ALL {
        let eps = episodes(task);
        let req = json!({"cmd": "episodes", "episodes": eps.iter().map(|e| json!({
            "env": task.id(), "qpos": e.qpos, "qvel": e.qvel,
            "actions": e.actions.iter().map(|a| a.iter().map(|&v| v as f64).collect::<Vec<_>>()).collect::<Vec<_>>(),
        })).collect::<Vec<_>>()});
        let answer = python(&req);
        let mut env = Env::new(task, &assets()).unwrap();
        let (mut steps, mut terminations) = (0usize, 0usize);
        for (e, reference) in eps.iter().zip(answer.as_array().unwrap()) {
            let mut fail = |what: String| failures.push(format!("{task} [{}]: {what}", e.label));
            let obs0 = env.reset_to(&e.qpos, &e.qvel).unwrap().to_vec();
            compare_vec(&obs0, &nums(&reference["obs0"]), "initial obs", &mut fail);
            for (t, a) in e.actions.iter().enumerate() {
                let out = env.step(a).unwrap();
                steps += 1;
                terminations += out.terminated as usize;
                compare_vec(env.obs(), &nums(&reference["obs"][t]), &format!("step {t} obs"), &mut fail);
                let r = num(&reference["reward"][t]);
                if !close(out.reward, r, REL, ABS) {
                    fail(format!("step {t} reward {} vs Gymnasium {r}", out.reward));
                }
                for name in reward_term_names(task) {
                    let (ours, theirs) = (out.terms.get(name).unwrap(), num(&reference["info"][name][t]));
                    if !close(ours, theirs, REL, ABS) {
                        fail(format!("step {t} {name} {ours} vs Gymnasium {theirs}"));
                    }
                }
                for (flag, ours) in [("terminated", out.terminated), ("truncated", out.truncated)] {
                    if reference[flag][t] != Value::Bool(ours) {
                        fail(format!("step {t} {flag} = {ours}, Gymnasium says {}", reference[flag][t]));
                    }
                }
            }
        }
        assert!(steps >= 3000, "{task}: only {steps} steps compared");
        if matches!(task, EnvId::Hopper | EnvId::Walker2d | EnvId::Ant | EnvId::InvertedPendulum) {
            assert!(terminations > 0, "{task}: no step terminated, so termination was not compared");
        }
        eprintln!("{task}: {steps} steps identical to Gymnasium, {terminations} terminated");
    }
    assert!(
        failures.is_empty(),
        "{} mismatches, first ones:\n{}",
        failures.len(),
        failures[..failures.len().min(20)].join("\n")
    );
}

/// States on, just inside and just outside every healthy bound (one ulp away), judged by
/// Gymnasium's `is_healthy` and ours: strict and inclusive bounds must agree exactly.
#[test]
fn healthy_bounds_match_gymnasium_to_the_ulp() {
    let up = |x: f64| f64::from_bits(if x >= 0.0 { x.to_bits() + 1 } else { x.to_bits() - 1 });
    let down = |x: f64| -up(-x);
    // (index into concat(qpos, qvel), bound)
    let bounds: &[(EnvId, &[(usize, f64)])] = &[
        (EnvId::Hopper, &[(1, 0.7), (2, 0.2), (2, -0.2), (3, 100.0), (3, -100.0), (7, 100.0)]),
        (EnvId::Walker2d, &[(1, 0.8), (1, 2.0), (2, 1.0), (2, -1.0)]),
        (EnvId::Ant, &[(2, 0.2), (2, 1.0)]),
        (EnvId::InvertedPendulum, &[(1, 0.2), (1, -0.2)]),
        (EnvId::HalfCheetah, &[(1, 100.0)]),
        (EnvId::Swimmer, &[(2, 100.0)]),
    ];
    for &(task, edges) in bounds {
        let mut env = Env::new(task, &assets()).unwrap();
        env.reset(Some(5));
        let (q0, v0) = (env.qpos().to_vec(), env.qvel().to_vec());
        let mut states = Vec::new();
        for &(i, b) in edges {
            for x in [b, up(b), down(b)] {
                let (mut q, mut v) = (q0.clone(), v0.clone());
                if i < q.len() {
                    q[i] = x
                } else {
                    v[i - q.len()] = x
                }
                states.push((q, v));
            }
        }
        let theirs = python(&json!({"cmd": "health", "env": task.id(), "states": states}));
        let mut flips = 0;
        for (k, (q, v)) in states.iter().enumerate() {
            env.reset_to(q, v).unwrap();
            let want = theirs[k].as_bool().unwrap();
            assert_eq!(
                env.is_healthy(),
                want,
                "{task}: state {k} (edge {:?}) healthy = {}, Gymnasium says {want}",
                edges[k / 3],
                env.is_healthy()
            );
            flips += !want as usize;
        }
        if !matches!(task, EnvId::HalfCheetah | EnvId::Swimmer) {
            assert!(flips > 0, "{task}: no edge state was unhealthy, so the bounds were not tested");
        }
    }
}

fn compare_vec(ours: &[f64], theirs: &[f64], what: &str, fail: &mut impl FnMut(String)) {
    if ours.len() != theirs.len() {
        return fail(format!("{what}: length {} vs Gymnasium {}", ours.len(), theirs.len()));
    }
    if let Some(i) = (0..ours.len()).find(|&i| !close(ours[i], theirs[i], REL, ABS)) {
        fail(format!("{what}[{i}]: {} vs Gymnasium {}", ours[i], theirs[i]));
    }
}

/// Two-sample Kolmogorov-Smirnov statistic.
fn ks(mut a: Vec<f64>, mut b: Vec<f64>) -> f64 {
    a.sort_by(f64::total_cmp);
    b.sort_by(f64::total_cmp);
    let (mut i, mut j, mut d) = (0, 0, 0.0f64);
    while i < a.len() && j < b.len() {
        let x = a[i].min(b[j]);
        while i < a.len() && a[i] <= x {
            i += 1;
        }
        while j < b.len() && b[j] <= x {
            j += 1;
        }
        d = d.max((i as f64 / a.len() as f64 - j as f64 / b.len() as f64).abs());
    }
    d
}

#[test]
fn reset_noise_has_gymnasiums_distribution() {
    const N: usize = 4000;
    // KS critical value at alpha = 1e-6 for two samples of N: c * sqrt(2 / N), c = sqrt(-ln(alpha/2)/2).
    let crit = (-(0.5e-6f64).ln() / 2.0).sqrt() * (2.0 / N as f64).sqrt();
    for task in EnvId::ALL {
        let theirs = python(&json!({"cmd": "resets", "env": task.id(), "n": N, "seed": 0}));
        let mut env = Env::new(task, &assets()).unwrap();
        let (mut q, mut v) = (Vec::new(), Vec::new());
        for i in 0..N as u64 {
            env.reset(Some(1_000_000 + i));
            q.push(env.qpos().to_vec());
            v.push(env.qvel().to_vec());
        }
        assert_eq!(nums(&theirs["init_qpos"]).len(), q[0].len());
        let (scale, _) = task.reset_noise();
        for (name, ours, key) in [("qpos", &q, "qpos"), ("qvel", &v, "qvel")] {
            let theirs: Vec<Vec<f64>> = theirs[key].as_array().unwrap().iter().map(nums).collect();
            for k in 0..ours[0].len() {
                let a: Vec<f64> = ours.iter().map(|s| s[k]).collect();
                let b: Vec<f64> = theirs.iter().map(|s| s[k]).collect();
                let d = ks(a.clone(), b.clone());
                assert!(d < crit, "{task} {name}[{k}]: KS distance {d:.4} to Gymnasium's resets exceeds {crit:.4}");
                let spread = |x: &[f64]| {
                    x.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
                        - x.iter().cloned().fold(f64::INFINITY, f64::min)
                };
                assert!(
                    spread(&a) <= spread(&b) * 1.5 + 1e-12 && spread(&a) >= spread(&b) / 1.5,
                    "{task} {name}[{k}] spread"
                );
                assert!(spread(&a) > 0.5 * scale, "{task} {name}[{k}]: no reset noise");
            }
        }
    }
}
