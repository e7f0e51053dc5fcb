//! A policy saved as safetensors loads in PyTorch (`safetensors.torch.load_file` into
//! `nn.Linear` layers, strict) and reproduces the Rust worker's actions to 1e-5.

use aerl_master::outputs::policy_file;
use aerl_proto::layout::PolicyLayout;
use aerl_proto::noise::NoiseRng;
use aerl_tests::{assets, nums, python};
use aerl_worker::{Env, EnvId, Policy};
use serde_json::json;

#[test]
fn pytorch_reproduces_the_workers_actions_from_the_policy_file() {
    for id in [EnvId::HalfCheetah, EnvId::Ant, EnvId::InvertedPendulum] {
        let layout = PolicyLayout::paper(id.obs_dim(), id.act_dim());
        let mut rng = NoiseRng::new(id.obs_dim() as u64);
        let individual: Vec<f32> =
            (0..layout.individual_len()).map(|_| (0.08 * rng.standard_normal()) as f32).collect();
        let path = std::env::temp_dir().join(format!("aerl-{}-{}.safetensors", id.id(), std::process::id()));
        policy_file::write(&path, layout, &individual, id).unwrap();
        let mut env = Env::new(id, &assets()).unwrap();
        env.reset(Some(1));
        let mut obs = Vec::new();
        for _ in 0..20 {
            let a: Vec<f32> = env
                .action_low()
                .iter()
                .zip(env.action_high())
                .map(|(&l, &h)| rng.uniform_in(l as f64, h as f64) as f32)
                .collect();
            env.step(&a).unwrap();
            obs.push(env.obs().iter().map(|&v| v as f32 as f64).collect::<Vec<f64>>());
        }
        let theirs = python(&json!({"cmd": "policy_file", "path": path, "obs": obs}));
        assert_eq!(theirs["metadata"]["env"], id.id());
        let mut policy = Policy::new(layout, &policy_file::read(&path).unwrap().individual).unwrap();
        let mut act = vec![0f32; id.act_dim()];
        for (k, o) in obs.iter().enumerate() {
            policy.act_deterministic(o, &mut act);
            let want = nums(&theirs["act"][k]);
            for i in 0..act.len() {
                assert!(
                    (act[i] as f64 - want[i]).abs() < 1e-5,
                    "{id} obs {k} action {i}: Rust {} vs PyTorch {}",
                    act[i],
                    want[i]
                );
            }
        }
        std::fs::remove_file(&path).unwrap();
    }
}
