//! The config's own tests: presets, refusals, overrides and files.

use super::*;

/// A key the mode does not read is refused with the key, the mode and what to do; every
/// preset's own values, and a key its mode reads, pass.
#[test]
fn a_key_the_mode_does_not_read_is_refused() {
    for p in Config::presets() {
        Config::preset(p).unwrap().refuse_unused().unwrap_or_else(|e| panic!("{p}: {e}"));
    }
    for (preset, set, key) in [
        ("sac", "n_all=10", "n_all"),
        ("sac", "direction=l1", "direction"),
        ("es", "batch_size=64", "batch_size"),
        ("es", "max_sac_updates=5000", "max_sac_updates"),
        ("aesac", "eval_episodes=3", "eval_episodes"),
        ("aesac", "mode=sac", "n_all"),
        ("sac", "cem_rl_steps=10", "cem_rl_steps"),
        ("es", "cem_rl_steps=10", "cem_rl_steps"),
        ("sac-more-data", "beta_es=0.01", "beta_es"),
        ("sac-more-data", "lambda_start=0.1", "lambda_start"),
        ("sac-more-data", "n_rl=2", "n_rl"),
        ("sac-perturbed", "crossover_fraction=0.4", "crossover_fraction"),
        ("sac-perturbed", "direction=l2", "direction"),
        ("sac-perturbed", "cem_rl_steps=10", "cem_rl_steps"),
    ] {
        let mut c = Config::preset(preset).unwrap();
        c.set(set).unwrap();
        let e = c.refuse_unused().expect_err(set).to_string();
        assert!(e.starts_with(&format!("{key} = ")) && e.contains("not used in mode"), "{preset} --set {set}: {e}");
    }
    let mut c = Config::preset("sac").unwrap();
    c.set("batch_size=64").unwrap();
    c.refuse_unused().expect("sac reads batch_size");
    for (preset, set) in
        [("sac-perturbed", "lambda_start=0.1"), ("sac-more-data", "n_all=20"), ("aesac", "cem_rl_steps=200")]
    {
        let mut c = Config::preset(preset).unwrap();
        c.set(set).unwrap();
        c.refuse_unused().unwrap_or_else(|e| panic!("{preset} reads {set}: {e}"));
    }
    assert!(!c.uses_population() && c.uses_sac());
}

#[test]
fn every_preset_is_valid_and_round_trips() {
    for p in Config::presets() {
        let c = Config::preset(p).unwrap();
        c.validate().unwrap_or_else(|e| panic!("{p}: {e}"));
        let back: Config = toml::from_str(&c.to_toml()).unwrap();
        assert_eq!(back, c);
    }
    assert_eq!(Config::preset("aesac-l1").unwrap().direction, Direction::L1);
    assert!(!Config::preset("esac").unwrap().adaptive);
    assert_eq!(Config::preset("esac-l2").unwrap().direction, Direction::L2);
}

#[test]
fn refuses_bad_values_naming_the_key() {
    let bad = |set: &str| {
        let mut c = Config::preset("aesac").unwrap();
        match c.set(set) {
            Err(e) => format!("{e:#}"),
            Ok(()) => c.validate().err().map(|e| format!("{e:#}")).unwrap_or_default(),
        }
    };
    assert!(bad("l_min=0.6").contains("l_min = 0.6 is greater than l_max = 0.5"), "{}", bad("l_min=0.6"));
    assert!(bad("n_all=5").contains("n_all = 5 is too small"), "{}", bad("n_all=5"));
    assert!(bad("env=\"Pong-v5\"").contains("unknown environment"), "{}", bad("env=\"Pong-v5\""));
    assert!(bad("preset=\"ppo\"").contains("unknown preset"), "{}", bad("preset=\"ppo\""));
    assert!(bad("lamda_start=0.1").contains("unknown key \"lamda_start\""), "{}", bad("lamda_start=0.1"));
    assert!(bad("gamma=1.0").contains("gamma"), "{}", bad("gamma=1.0"));
    assert!(bad("n_all=-3").contains("n_all"), "{}", bad("n_all=-3"));
    assert!(bad("direction=\"l3\"").contains("direction"), "{}", bad("direction=\"l3\""));
    assert!(
        bad("squash_epsilon=-1e-6").contains("squash_epsilon = -0.000001 must be in [0, 0.1)"),
        "{}",
        bad("squash_epsilon=-1e-6")
    );
    assert!(
        bad("start_steps=2000000").contains("start_steps = 2000000 exceeds replay_capacity = 1000000"),
        "{}",
        bad("start_steps=2000000")
    );
    let mut sac = Config::preset("sac").unwrap();
    sac.start_steps_at_once = true;
    let e = format!("{:#}", sac.validate().unwrap_err());
    assert!(e.contains("start_steps_at_once = true with sac_updates_per_phase = 0"), "{e}");
    assert_eq!(bad("l_min=0.3"), "");
    assert_eq!(bad("squash_epsilon=1e-6"), "");
    assert_eq!(bad("start_steps_at_once=true"), "");
}

#[test]
fn overrides_and_files() {
    let mut c = Config::preset("esac").unwrap();
    c.set("n_all = 20").unwrap();
    c.set("env=Hopper-v5").unwrap();
    assert_eq!((c.n_all, c.env.as_str()), (20, "Hopper-v5"));
    let path = std::env::temp_dir().join(format!("aerl-cfg-{}.toml", std::process::id()));
    std::fs::write(&path, "preset = \"sac\"\nseed = 7\n").unwrap();
    let f = Config::from_file(&path).unwrap();
    assert_eq!((f.preset.as_str(), f.seed, f.n_all), ("sac", 7, 0));
    std::fs::write(&path, "preset = \"sac\"\nsede = 7\n").unwrap();
    assert!(format!("{:#}", Config::from_file(&path).unwrap_err()).contains("unknown key \"sede\""));
    std::fs::remove_file(&path).unwrap();
}

/// Every preset file says in its first line what it runs, and a preset named in no file, or a
/// file whose keys are not the config's, is refused by name.
#[test]
fn every_preset_file_describes_itself_and_unknown_ones_are_refused() {
    for p in Config::presets() {
        let line = Config::describe_preset(p).unwrap_or_else(|| panic!("{p}: no description line"));
        assert!(line.len() > 20 && !line.contains('\n'), "{p}: {line:?}");
    }
    let e = Config::preset("aesac-l3").unwrap_err().to_string();
    assert!(e.contains("unknown preset \"aesac-l3\"") && e.contains("esac-adaptive"), "{e}");
    let mut cfg = Config::preset("esac").unwrap();
    let e = cfg.set_value("lamda_start", toml::Value::Float(0.1)).unwrap_err().to_string();
    assert!(e.contains("unknown key \"lamda_start\""), "{e}");
}
