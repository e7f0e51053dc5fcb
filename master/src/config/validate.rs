//! Validation before anything starts: values no run can use are refused, naming the key and
//! the allowed range. One function per concern: the numbers' ranges, SAC's sizes, the run's
//! own keys, and what the mode's population or SAC alone needs.

use anyhow::bail;

use super::{Config, Mode};

/// Every check of [`Config::validate`].
pub(super) fn validate(c: &Config) -> anyhow::Result<()> {
    Config::preset(&c.preset)?;
    c.env_id()?;
    ranges(c)?;
    sac_sizes(c)?;
    run_keys(c)?;
    if c.uses_population() {
        population(c)?
    } else {
        sac_alone(c)?
    }
    if !c.uses_sac() && c.actor_eval_every > 0 {
        bail!("actor_eval_every = {} but preset {} has no SAC actor; set it to 0", c.actor_eval_every, c.preset);
    }
    Ok(())
}

/// The rates, coefficients and fractions of the paper's equations.
fn ranges(c: &Config) -> anyhow::Result<()> {
    for (k, v) in [
        ("l_min", c.l_min),
        ("l_max", c.l_max),
        ("v_b", c.v_b),
        ("v_max", c.v_max),
        ("crossover_fraction", c.crossover_fraction),
        ("tau", c.tau),
    ] {
        if !(0.0..=1.0).contains(&v) {
            bail!("{k} = {v} is outside [0, 1]");
        }
    }
    if !(0.0..0.1).contains(&c.squash_epsilon) {
        bail!(
            "squash_epsilon = {} must be in [0, 0.1): 0 for the exact log(1 - tanh(u)^2), 1e-6 for SB3's form",
            c.squash_epsilon
        );
    }
    if c.gamma < 0.0 || c.gamma >= 1.0 {
        bail!("gamma = {} must be in [0, 1)", c.gamma);
    }
    if c.l_min > c.l_max {
        bail!("l_min = {} is greater than l_max = {}; need l_min <= l_max", c.l_min, c.l_max);
    }
    for (k, v) in [("beta_es", c.beta_es), ("beta_rl", c.beta_rl), ("lambda_start", c.lambda_start), ("chi", c.chi)] {
        positive(k, v)?;
    }
    if !(c.lambda_final > 0.0 && c.lambda_final <= c.lambda_start) {
        bail!("lambda_final = {} must be in (0, lambda_start = {}]", c.lambda_final, c.lambda_start);
    }
    if !(c.kappa >= 0.0 && c.kappa.is_finite()) {
        bail!("kappa = {} must be >= 0", c.kappa);
    }
    Ok(())
}

/// `v` must be a positive number.
fn positive(k: &str, v: f64) -> anyhow::Result<()> {
    if !(v > 0.0 && v.is_finite()) {
        bail!("{k} = {v} must be a positive number");
    }
    Ok(())
}

/// The replay, the minibatch and the start steps fit together.
fn sac_sizes(c: &Config) -> anyhow::Result<()> {
    if c.start_steps > c.replay_capacity {
        bail!(
            "start_steps = {} exceeds replay_capacity = {}: the replay could never hold them and SAC would never update",
            c.start_steps,
            c.replay_capacity
        );
    }
    if c.start_steps_at_once && c.sac_updates_per_phase == 0 {
        bail!(
            "start_steps_at_once = true with sac_updates_per_phase = 0 would make start_steps updates in one phase; \
             set sac_updates_per_phase >= 1 (preset sac takes its random start steps one episode a generation)"
        );
    }
    if c.batch_size == 0 || c.replay_capacity < c.batch_size {
        bail!("batch_size = {} must be in [1, replay_capacity = {}]", c.batch_size, c.replay_capacity);
    }
    Ok(())
}

/// The network, the length of the run, the cluster's keys and the device.
fn run_keys(c: &Config) -> anyhow::Result<()> {
    if c.hidden == 0 {
        bail!("hidden must be at least 1 (the paper uses 256)");
    }
    if c.generations == 0 {
        bail!("generations must be at least 1");
    }
    positive("task_timeout_s", c.task_timeout_s)?;
    if !(0.0..=1.0).contains(&c.verify_fraction) {
        bail!("verify_fraction = {} must be in [0, 1] (0: no verification)", c.verify_fraction);
    }
    if !matches!(c.device.as_str(), "auto" | "cpu" | "cuda") {
        bail!("device = {:?}; expected \"auto\", \"cpu\" or \"cuda\"", c.device);
    }
    Ok(())
}

/// A population holds its RL and crossover individuals.
fn population(c: &Config) -> anyhow::Result<()> {
    if c.n_all < 2 {
        bail!("n_all = {} must be at least 2 for preset {}", c.n_all, c.preset);
    }
    let n_cx = (c.crossover_fraction * c.n_all as f64).round() as usize;
    // The adaptive module may raise N_RL to round(l_max * N_ALL).
    let most_rl = if c.adaptive { c.n_rl.max((c.l_max * c.n_all as f64).round() as usize) } else { c.n_rl };
    if most_rl + n_cx > c.n_all {
        bail!(
            "n_all = {} is too small: N_RL up to {most_rl} plus N_CX = {n_cx} crossover individuals need n_all >= {}",
            c.n_all,
            most_rl + n_cx
        );
    }
    if c.mode == Mode::PopulationSac && c.n_rl == 0 && !c.adaptive {
        bail!("n_rl = 0 with adaptive = false leaves SAC out of the population; use preset es, or n_rl >= 1");
    }
    Ok(())
}

/// SAC alone explores, and evaluates its actor with its own episodes.
fn sac_alone(c: &Config) -> anyhow::Result<()> {
    if c.sac_explore_episodes == 0 {
        bail!("sac_explore_episodes must be at least 1 for preset sac");
    } else if c.mean_eval_every > 0 {
        bail!("mean_eval_every = {} but preset sac has no ES mean to evaluate; set it to 0", c.mean_eval_every);
    } else if c.actor_eval_every > 0 {
        bail!(
            "actor_eval_every = {} but preset sac evaluates its actor every generation (eval_episodes); set it to 0",
            c.actor_eval_every
        );
    }
    Ok(())
}
