//! The `aerl` command: `train` writes its run directory and refuses bad input before anything
//! starts; `eval` runs a saved policy.

use aerl_master::config::Config;
use aerl_master::outputs::policy_file;
use aerl_proto::layout::PolicyLayout;
use aerl_worker::EnvId;

#[test]
fn aerl_train_writes_config_metrics_and_policies() {
    let dir = std::env::temp_dir().join(format!("aerl-run-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
        .args([
            "train",
            "--preset",
            "es",
            "--env",
            "Swimmer-v5",
            "--generations",
            "3",
            "--set",
            "hidden=16",
            "--run-dir",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "aerl train failed: {}", String::from_utf8_lossy(&out.stderr));
    let metrics = std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap();
    assert_eq!(metrics.lines().count(), 3);
    for field in [
        "generation",
        "env_steps",
        "sac_updates",
        "best_fitness",
        "worst_fitness",
        "mean_fitness",
        "n_rl",
        "rl_flag",
        "sac_phase",
        "lambda",
        "alpha",
        "critic_loss",
        "wall_time_s",
        "workers",
    ] {
        assert!(metrics.lines().next().unwrap().contains(&format!("\"{field}\"")), "metrics row lacks {field}");
    }
    let cfg = Config::from_file(&dir.join("config.toml")).unwrap();
    assert_eq!((cfg.preset.as_str(), cfg.env.as_str(), cfg.hidden, cfg.generations), ("es", "Swimmer-v5", 16, 3));
    for f in ["final_policy.safetensors", "best_policy.safetensors"] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 100, "{f} missing");
    }
    // An existing run is never overwritten.
    let again = std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
        .args(["train", "--preset", "es", "--run-dir"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("already holds a run"));
    assert_eq!(std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap(), metrics);
    // Bad input is refused before anything starts, naming the key.
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
        .args(["train", "--set", "l_min=0.9", "--run-dir"])
        .arg(dir.join("x"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("l_min = 0.9 is greater than l_max"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    assert!(!dir.join("x").exists(), "a refused run must not create its directory");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn aerl_eval_prints_the_deterministic_returns() {
    let id = EnvId::Swimmer;
    let layout = PolicyLayout { obs_dim: id.obs_dim(), act_dim: id.act_dim(), hidden: [16, 16] };
    let individual = vec![0.01f32; layout.individual_len()];
    let path = std::env::temp_dir().join(format!("aerl-eval-{}.safetensors", std::process::id()));
    policy_file::write(&path, layout, &individual, id).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
        .arg("eval")
        .arg(&path)
        .args(["--episodes", "3"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.lines().filter(|l| l.starts_with("episode")).count(), 3, "{text}");
    assert!(text.contains("Swimmer-v5: mean"), "{text}");
    let wrong = std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
        .arg("eval")
        .arg(&path)
        .args(["--env", "Hopper-v5"])
        .output()
        .unwrap();
    assert!(!wrong.status.success());
    assert!(String::from_utf8_lossy(&wrong.stderr).contains("was trained on Swimmer-v5, not Hopper-v5"));
    std::fs::remove_file(&path).unwrap();
}

/// A run writes the SAC actor's deterministic policy and the ES mean as they are in its
/// checkpoint, and `aerl eval RUN_DIR` scores each of its policies into `eval.json`.
#[test]
fn a_run_writes_its_actor_and_es_mean_and_eval_scores_every_policy() {
    let dir = std::env::temp_dir().join(format!("aerl-policies-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerl")).args(args).output().unwrap();
        assert!(out.status.success(), "aerl {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8(out.stdout).unwrap()
    };
    let d = dir.to_str().unwrap();
    run(&[
        "train",
        "--preset",
        "aesac",
        "--env",
        "Hopper-v5",
        "--generations",
        "3",
        "--set",
        "hidden=16",
        "--set",
        "start_steps=100",
        "--set",
        "batch_size=16",
        "--set",
        "sac_updates_per_phase=5",
        "--run-dir",
        d,
    ]);
    let (_, hash) = aerl_master::outputs::run_config(&dir).unwrap();
    let newest = aerl_master::outputs::checkpoint::list(&dir)[0].clone();
    let state: aerl_master::trainer::TrainerState = aerl_master::outputs::checkpoint::read(&newest, hash).unwrap();
    let actor = policy_file::read(&dir.join("actor_policy.safetensors")).unwrap();
    let mean = policy_file::read(&dir.join("mean_policy.safetensors")).unwrap();
    let n = actor.layout.individual_len();
    assert_eq!(
        actor.individual,
        state.sac.as_ref().unwrap().actor[..n],
        "actor_policy is not the actor's trunk and mean head"
    );
    assert_eq!(mean.individual, state.mean, "mean_policy is not the ES mean");
    assert_ne!(actor.individual, mean.individual);

    let table = run(&["eval", d, "--episodes", "3"]);
    let e: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    let names: Vec<&str> = e["policies"].as_object().unwrap().keys().map(String::as_str).collect();
    assert_eq!(names, ["actor", "best", "final", "mean"], "{e}");
    assert_eq!(e["generations"], 3);
    // The same returns as one policy's own evaluation, episode by episode.
    let single = run(&["eval", dir.join("actor_policy.safetensors").to_str().unwrap(), "--episodes", "3"]);
    let returns: Vec<f64> = single
        .lines()
        .filter(|l| l.starts_with("episode"))
        .map(|l| l.split_whitespace().nth(3).unwrap().parse().unwrap())
        .collect();
    let stored: Vec<f64> =
        e["policies"]["actor"]["returns"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(returns.len(), 3);
    for (a, b) in returns.iter().zip(&stored) {
        assert!((a - b).abs() < 0.006, "eval.json says {b}, the single evaluation {a}");
    }
    assert!(table.lines().any(|l| l.starts_with("actor")) && table.lines().any(|l| l.starts_with("mean")), "{table}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// On a machine without a GPU, `--device cuda` refuses to start (exit status 2) saying why,
/// and `auto` logs the device it chose.
#[test]
fn the_device_is_chosen_out_loud() {
    if tch::Cuda::is_available() {
        return; // a machine with a GPU: nothing to refuse
    }
    let dir = std::env::temp_dir().join(format!("aerl-device-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let train = |device: &str, name: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_aerl"))
            .args([
                "train",
                "--preset",
                "aesac",
                "--env",
                "Hopper-v5",
                "--generations",
                "1",
                "--set",
                "hidden=8",
                "--set",
                "start_steps=50",
            ])
            .args(["--set", "batch_size=8", "--set", "sac_updates_per_phase=2", "--device", device, "--run-dir"])
            .arg(dir.join(name))
            .output()
            .unwrap()
    };
    let cuda = train("cuda", "cuda");
    let said = String::from_utf8_lossy(&cuda.stderr);
    assert_eq!(cuda.status.code(), Some(2), "{said}");
    assert!(
        said.contains("device = \"cuda\", but torch sees no CUDA device") && said.contains("torch's CUDA library"),
        "{said}"
    );
    let auto = train("auto", "auto");
    let said = String::from_utf8_lossy(&auto.stderr);
    assert!(auto.status.success(), "{said}");
    assert!(said.contains("learner device: cpu (auto requested; torch's CUDA library"), "{said}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `aerl presets` lists every preset once, in one line each, with what it runs.
#[test]
fn aerl_presets_lists_each_preset_with_what_it_runs() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_aerl")).arg("presets").output().unwrap();
    assert!(out.status.success(), "aerl presets failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = text.lines().filter_map(|l| l.split_whitespace().next()).collect();
    assert_eq!(names, Config::presets().collect::<Vec<_>>(), "{text}");
    let aesac = text.lines().find(|l| l.starts_with("aesac ")).unwrap();
    assert!(aesac.contains("adaptive module") && aesac.contains("policy direction"), "{aesac}");
}
