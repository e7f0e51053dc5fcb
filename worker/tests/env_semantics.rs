//! Rust-side checks of the environments that need no Python: loading, validation, seeding,
//! truncation, and the MuJoCo log routing. Parity with Gymnasium itself is in `tests/`.

use aerl_worker::{Env, EnvError, EnvId};
use std::path::Path;

fn assets() -> std::path::PathBuf {
    std::env::var_os("AERL_ASSETS")
        .map(Into::into)
        .expect("AERL_ASSETS is not set: run the tests through scripts/test.sh (it sources scripts/setup.sh)")
}

#[test]
fn every_task_loads_with_gymnasium_dimensions_and_bounds() {
    for id in EnvId::ALL {
        let mut env = Env::new(id, &assets()).unwrap();
        assert_eq!(env.obs().len(), id.obs_dim(), "{id}");
        assert_eq!(env.action_low().len(), id.act_dim(), "{id}");
        let bound = if id == EnvId::InvertedPendulum { 3.0 } else { 1.0 };
        assert!(env.action_low().iter().all(|&l| l == -bound) && env.action_high().iter().all(|&h| h == bound), "{id}");
        env.reset(Some(1));
        let out = env.step(&vec![0.0; id.act_dim()]).unwrap();
        assert!(out.reward.is_finite(), "{id}");
    }
}

#[test]
fn bad_actions_are_errors_and_simulate_nothing() {
    let mut env = Env::new(EnvId::Hopper, &assets()).unwrap();
    env.reset(Some(3));
    let before = env.qpos().to_vec();
    let e = env.step(&[0.0, 0.0]).unwrap_err();
    assert!(matches!(e, EnvError::ActionLength { expected: 3, got: 2, .. }), "{e}");
    assert!(e.to_string().contains("Hopper-v5 takes 3 action values, got 2"), "{e}");
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let e = env.step(&[0.1, bad, 0.0]).unwrap_err();
        assert!(matches!(e, EnvError::NonFiniteAction { index: 1, .. }), "{e}");
    }
    assert_eq!(env.qpos(), &before[..]);
    assert_eq!(env.elapsed_steps(), 0);
}

#[test]
fn seeded_resets_repeat_and_differ() {
    let mut env = Env::new(EnvId::Ant, &assets()).unwrap();
    let a = env.reset(Some(11)).to_vec();
    let b = env.reset(Some(12)).to_vec();
    let c = env.reset(Some(11)).to_vec();
    assert_eq!(a, c);
    assert_ne!(a, b);
    let d = env.reset(None).to_vec();
    assert_ne!(d, c, "an unseeded reset continues the stream");
}

#[test]
fn truncation_fires_at_step_1000_exactly() {
    let mut env = Env::new(EnvId::HalfCheetah, &assets()).unwrap();
    env.reset(Some(0));
    for step in 1..=1000u32 {
        let out = env.step(&[0.2, -0.2, 0.1, 0.0, 0.3, -0.1]).unwrap();
        assert!(!out.terminated);
        assert_eq!(out.truncated, step == 1000, "step {step}");
    }
}

#[test]
fn missing_and_broken_assets_name_the_file() {
    let dir = std::env::temp_dir().join(format!("aerl-assets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let e = Env::new(EnvId::Walker2d, &dir).err().unwrap();
    assert!(matches!(e, EnvError::MissingAsset { .. }));
    assert!(e.to_string().contains("walker2d_v5.xml"), "{e}");
    std::fs::write(dir.join("walker2d_v5.xml"), "<mujoco><worldbody><body>").unwrap();
    let e = Env::new(EnvId::Walker2d, &dir).err().unwrap();
    assert!(matches!(e, EnvError::BrokenAsset { .. }), "{e}");
    assert!(e.to_string().contains("walker2d_v5.xml"), "{e}");
    // A valid model that is not the task's is refused too.
    std::fs::copy(Path::new(&assets()).join("hopper.xml"), dir.join("walker2d_v5.xml")).unwrap();
    let e = Env::new(EnvId::Walker2d, &dir).err().unwrap();
    assert!(matches!(e, EnvError::UnexpectedModel { .. }), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
