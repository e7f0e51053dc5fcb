//! The worker's Rust forward pass equals PyTorch's `nn.Linear` actor on the same flat
//! parameters, to 1e-5, deterministic (`tanh(mean)`) and stochastic (same `eps`), for every
//! task's shapes. This also pins the layout: the flat blob is loaded in torch with
//! `vector_to_parameters` over a module declaring `fc1, fc2, mean, log_std`.

use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_tests::{assets, close, nums, python};
use aerl_worker::{Env, EnvId, Policy};
use serde_json::json;

#[test]
fn rust_forward_equals_pytorch_for_every_task() {
    for id in EnvId::ALL {
        let layout = PolicyLayout::paper(id.obs_dim(), id.act_dim());
        let mut rng = NoiseRng::new(id.obs_dim() as u64 * 31 + id.act_dim() as u64);
        // PyTorch's default init scale, U(-1/sqrt(in), 1/sqrt(in)), with the log-std head
        // widened so that some log-stds hit the [-20, 2] clamps.
        let mut params = vec![0f32; layout.actor_len()];
        for (_, shape, offset) in layout.tensors(true) {
            let fan_in = *shape.last().unwrap() as f64;
            let wide = if offset >= layout.individual_len() { 40.0 } else { 1.0 };
            let n: usize = shape.iter().product();
            for p in &mut params[offset..offset + n] {
                *p = (wide * rng.uniform_in(-1.0, 1.0) / fan_in.sqrt()) as f32;
            }
        }
        // Real observations along a random-action episode, some scaled up to saturate tanh.
        let mut env = Env::new(id, &assets()).unwrap();
        env.reset(Some(3));
        let mut obs: Vec<Vec<f64>> = Vec::new();
        for t in 0..48 {
            let a: Vec<f32> = env
                .action_low()
                .iter()
                .zip(env.action_high())
                .map(|(&l, &h)| rng.uniform_in(l as f64, h as f64) as f32)
                .collect();
            env.step(&a).unwrap();
            let scale = if t % 8 == 7 { 25.0 } else { 1.0 };
            obs.push(env.obs().iter().map(|v| v * scale).collect());
        }
        let eps: Vec<Vec<f32>> =
            obs.iter().map(|_| (0..id.act_dim()).map(|_| rng.standard_normal() as f32).collect()).collect();
        // torch receives the f32 observations the Rust forward computes with.
        let obs32: Vec<Vec<f64>> = obs.iter().map(|o| o.iter().map(|&v| v as f32 as f64).collect()).collect();
        let theirs = python(&json!({
            "cmd": "forward", "obs_dim": layout.obs_dim, "act_dim": layout.act_dim, "hidden": layout.hidden,
            "params": params, "obs": obs32, "eps": eps,
        }));
        let mut policy = Policy::new(layout, &params).unwrap();
        let (mut det, mut sto) = (vec![0f32; id.act_dim()], vec![0f32; id.act_dim()]);
        let mut saturated = 0;
        for (k, o) in obs.iter().enumerate() {
            let mean = policy.mean(o).to_vec();
            policy.act_deterministic(o, &mut det);
            policy.act_stochastic(o, &eps[k], &mut sto);
            for (name, ours, rel) in [("mean", &mean, 1e-5), ("det", &det, 0.0), ("sto", &sto, 0.0)] {
                let want = nums(&theirs[name][k]);
                for i in 0..ours.len() {
                    assert!(
                        close(ours[i] as f64, want[i], rel, 1e-5),
                        "{id} obs {k} {name}[{i}]: Rust {} vs PyTorch {}",
                        ours[i],
                        want[i]
                    );
                }
            }
            saturated += det.iter().filter(|a| a.abs() > 0.999).count();
        }
        assert!(saturated > 0, "{id}: no action saturated; the test would not see a tanh error at the ends");
    }
}
