//! Our SAC update is Stable-Baselines3's, step for step: from SB3's initial networks, on the same
//! minibatches and Gaussian draws, 20 updates of `Sac::update_with_noise` stay within float32
//! rounding of SB3's float64 run (as close as SB3's own float32 run stays), at HalfCheetah-v5's
//! sizes; and the harness sees a learning rate 1% off after one update. The 2000-update table:
//! `scripts/bench.sh sb3-step` ([`harness`]).

#[allow(dead_code)]
#[path = "../examples/sb3_step/harness.rs"]
mod harness;

const RECORD: [usize; 3] = [1, 5, 20];

fn dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("aerl-test-sb3-step-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn twenty_updates_stay_within_float32_rounding_of_sb3s_and_a_one_percent_learning_rate_does_not() {
    let dir = dir("twenty");
    harness::run_sb3(&dir, 20, &RECORD, 3, "cpu").unwrap();
    let sb3 = harness::Run::sb3(&dir.join("sb3-float32.npz"), &RECORD).unwrap();
    let sb3_64 = harness::Run::sb3(&dir.join("sb3-float64.npz"), &RECORD).unwrap();
    let learner = aerl_master::learner::prepare("cpu").unwrap();

    let ours = harness::Run::ours(&dir, learner, harness::sb3_params(), &RECORD).unwrap();
    let report = harness::compare(&ours, &sb3, &sb3_64, &RECORD);
    assert_eq!(report.tensors.len(), 8 + 2 * 12, "every actor, critic and target tensor");
    let verdict = harness::verdict(&report, &RECORD);
    assert!(verdict.within, "{verdict}");

    let mut off = harness::sb3_params();
    off.lr *= 1.01;
    let wrong = harness::Run::ours(&dir, learner, off, &[1]).unwrap();
    let report = harness::compare(&wrong, &sb3, &sb3_64, &[1]);
    let verdict = harness::verdict(&report, &[1]);
    assert!(!verdict.within, "a learning rate 1% off passed: {verdict}");
    std::fs::remove_dir_all(&dir).unwrap();
}
