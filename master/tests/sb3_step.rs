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

#[path = "../examples/sb3_step/serve.rs"]
mod serve;

/// One minibatch's `f32`s in the pipe's order (`obs`, `act`, `reward`, `next_obs`, `terminated`)
/// and as the [`aerl_master::algo::sac::Minibatch`] they stand for.
fn minibatch(obs: usize, act: usize, rows: usize, k: usize) -> (Vec<f32>, aerl_master::algo::sac::Minibatch) {
    use tch::Tensor;
    // Distinct values per field, so that fields read in the wrong order give other updates.
    let field = |width: usize, tag: usize| -> Vec<f32> {
        (0..rows * width).map(|i| ((i * 7919 + tag * 104_729 + k * 31) % 1000) as f32 / 500.0 - 1.0).collect()
    };
    let (o, a, r, n) = (field(obs, 1), field(act, 2), field(1, 3), field(obs, 4));
    let d: Vec<f32> = (0..rows).map(|i| (i + k).is_multiple_of(5) as u8 as f32).collect();
    let t = |v: &[f32], w: usize| Tensor::from_slice(v).view([rows as i64, w as i64]);
    let batch = aerl_master::algo::sac::Minibatch {
        obs: t(&o, obs),
        act: t(&a, act),
        reward: t(&r, 1).view([-1]),
        next_obs: t(&n, obs),
        terminated: t(&d, 1).view([-1]),
    };
    ([o, a, r, n, d].concat(), batch)
}

fn f32s(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
}

#[test]
fn the_served_learner_steps_as_sac_update_does_on_the_minibatches_sb3_sends() {
    use aerl_master::algo::sac::Sac;
    use aerl_proto::layout::PolicyLayout;
    let (obs, act, rows, seed) = (5, 3, 8, 11);
    let layout = PolicyLayout::paper(obs, act);
    let learner = aerl_master::learner::prepare("cpu").unwrap();
    let params = harness::sb3_params();
    // Two calls, of 2 and 1 minibatches, then the end.
    let batches: Vec<_> = (0..3).map(|k| minibatch(obs, act, rows, k)).collect();
    let mut input: Vec<u8> = Vec::new();
    for call in [&batches[..2], &batches[2..]] {
        input.extend((call.len() as u32).to_le_bytes());
        for (values, _) in call {
            input.extend(values.iter().flat_map(|v| v.to_le_bytes()));
        }
    }
    input.extend(0u32.to_le_bytes());
    let mut output = Vec::new();
    serve::serve(layout, params, learner, seed, rows, &input[..], &mut output).unwrap();

    // The header places tile the actor blob.
    let newline = output.iter().position(|&b| b == b'\n').unwrap();
    let header: serde_json::Value = serde_json::from_slice(&output[..newline]).unwrap();
    let mut places: Vec<(String, usize, usize)> = header["actor"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let size = p[2].as_array().unwrap().iter().map(|d| d.as_u64().unwrap() as usize).product();
            (p[0].as_str().unwrap().to_string(), p[1].as_u64().unwrap() as usize, size)
        })
        .collect();
    places.sort_by_key(|p| p.1);
    let mut end = 0;
    for (name, offset, size) in &places {
        assert_eq!(*offset, end, "{name} does not follow the tensor before it");
        end += size;
    }
    assert_eq!(end, layout.actor_len());
    assert!(places.iter().any(|p| p.0 == "latent_pi.0.weight") && places.iter().any(|p| p.0 == "mu.bias"));

    // The replies: the initial actor, then per call 5 f64s and the actor, as Sac::update gives them.
    let blob = 4 * layout.actor_len();
    let mut reply = &output[newline + 1..];
    let mut sac = Sac::new(layout, params, learner, seed).unwrap();
    assert_eq!(f32s(&reply[..blob]), sac.actor_blob(), "the initial actor");
    reply = &reply[blob..];
    for call in [&batches[..2], &batches[2..]] {
        let (mut critic, mut alpha) = (0.0, 0.0);
        for (_, batch) in call {
            alpha += sac.alpha();
            critic += sac.update(batch, None).critic_loss;
        }
        let stats: Vec<f64> = reply[..40].chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(stats[0], critic / call.len() as f64, "the mean critic loss over the call");
        assert_eq!(stats[3], alpha / call.len() as f64, "the mean alpha before each update");
        assert_eq!(stats[4], sac.alpha(), "alpha after the call");
        assert_eq!(f32s(&reply[40..40 + blob]), sac.actor_blob(), "the actor after the call");
        reply = &reply[40 + blob..];
    }
    assert!(reply.is_empty(), "{} bytes past the last reply", reply.len());

    // A pipe that ends inside a minibatch is an error that says so.
    let cut = &input[..4 + 100];
    let err = serve::serve(layout, params, learner, seed, rows, cut, &mut Vec::new()).unwrap_err();
    assert!(format!("{err:#}").contains("inside a minibatch"), "{err:#}");
}
