//! The step-for-step harness: our [`Sac::update`] against Stable-Baselines3's own
//! `SAC.train(gradient_steps=1)`, from SB3's initial networks, on the same minibatches and the same
//! Gaussian draws, at HalfCheetah-v5's sizes (obs 17, act 6, networks (256, 256), batch 256).
//!
//! SB3's side is `master/benches/sb3_step.py`: it writes SB3's initial policy, a replay, each
//! update's rows and draws, and SB3's run on them twice, in float32 (the real thing) and in float64
//! (the yardstick: the same arithmetic with 29 more bits). Ours loads SB3's networks through the
//! checkpoint state ([`SacState`]: the actor in proto's layout, the twin critic and its target in
//! the fused `[2, in, out]` order) and replays the updates with [`Sac::update_with_noise`].
//!
//! The drift of a tensor is `max |x - y| / max |y|` over its values; of a loss at update `k`,
//! `|x_k - y_k| / max_{i <= k} |y_i|`. The verdict compares two drifts from the float64 run:
//! ours' and SB3 float32's. Both are float32 approximations of one trajectory; an update that
//! computes something else drifts from it by more than rounding does, a correct one by about as
//! much as SB3's own float32 does. Rounding alone moves the trajectory a long way: Adam steps a
//! parameter whose gradient is rounding noise by about its full learning rate, either way, so
//! after one update some values of SB3's float32 run are already `lr` from its float64 run's, and
//! after some hundreds the two are different trajectories. So the verdict compares measures
//! pooled over many values (each network's L2 drift, each loss's over all updates so far), whose
//! size does not hang on one value; the per-tensor table is for reading.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use aerl_master::algo::sac::Sac;
use aerl_master::algo::sac::networks::critic_layers;
use aerl_master::algo::sac::{Direction, Minibatch, SacParams, SacState, SampleNoise};
use aerl_master::learner::LearnerDevice;
use aerl_proto::layout::PolicyLayout;
use anyhow::Context;
use tch::{Device, Kind, Tensor};

/// HalfCheetah-v5's observation and action sizes.
pub const OBS: usize = 17;
pub const ACT: usize = 6;

/// SB3 SAC's defaults, as [`SacParams`]: `lr` 3e-4, `gamma` 0.99, `tau` 0.005, its squash
/// correction `log(1 - a^2 + 1e-6)`, no direction term.
pub fn sb3_params() -> SacParams {
    SacParams { lr: 3e-4, gamma: 0.99, tau: 0.005, direction: Direction::None, kappa: 0.0, squash_epsilon: 1e-6 }
}

/// The losses a run reports per update, by the names the Python side writes.
pub const LOSSES: [&str; 4] = ["critic_loss", "actor_loss", "alpha_loss", "log_alpha"];

/// Runs SB3's side into `dir`: `updates` updates, every parameter after each count in `record`.
pub fn run_sb3(dir: &Path, updates: usize, record: &[usize], seed: u64, device: &str) -> anyhow::Result<()> {
    let python = std::env::var("AERL_PYTHON").context("AERL_PYTHON is not set: run `. scripts/setup.sh` first")?;
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("benches/sb3_step.py");
    let record = record.iter().map(usize::to_string).collect::<Vec<_>>().join(",");
    let status = Command::new(&python)
        .arg(&script)
        .arg(dir)
        .args([updates.to_string(), record, seed.to_string(), device.to_string()])
        .status()
        .with_context(|| format!("could not start {python}"))?;
    anyhow::ensure!(
        status.success(),
        "{} failed ({status}); it needs stable_baselines3 (scripts/requirements.txt)",
        script.display()
    );
    Ok(())
}

/// Where one SB3 tensor lives in our state: which vector, at which offset, its SB3 shape
/// `[out, in]` (or `[out]`), and whether ours holds it transposed (`[in, out]`, the critics').
struct Place {
    vector: Vector,
    offset: usize,
    shape: Vec<usize>,
    transposed: bool,
}

impl Place {
    /// Where SB3's `k`-th value (row-major in its shape) lies in our vector.
    fn at(&self, k: usize) -> usize {
        if !self.transposed {
            return self.offset + k;
        }
        let (o, i) = (self.shape[0], self.shape[1]);
        self.offset + (k % i) * o + k / i
    }

    fn len(&self) -> usize {
        self.shape.iter().product()
    }
}

#[derive(Clone, Copy)]
enum Vector {
    Actor,
    Critic,
    Target,
}

/// SB3's names (in its `Actor` module) of the actor's tensors, by [`PolicyLayout::tensors`]' names.
const SB3_ACTOR: [(&str, &str); 4] =
    [("fc1", "latent_pi.0"), ("fc2", "latent_pi.2"), ("mean", "mu"), ("log_std", "log_std")];

/// Every tensor of SB3's actor as `(its name in SB3's Actor, offset in our actor blob, shape)`;
/// both hold weights `[out, in]` row-major.
pub fn actor_places(layout: &PolicyLayout) -> Vec<(String, usize, Vec<usize>)> {
    let sb3 = |ours: &str| {
        let (layer, kind) = ours.split_once('.').expect("layer.kind");
        let (_, name) = SB3_ACTOR.iter().find(|(l, _)| *l == layer).expect("an actor layer");
        format!("{name}.{kind}")
    };
    layout.tensors(true).into_iter().map(|(name, shape, offset)| (sb3(name), offset, shape)).collect()
}

/// Every tensor of SB3's policy `state_dict` and where it lives in a [`SacState`].
fn places(layout: &PolicyLayout) -> Vec<(String, Place)> {
    let mut out: Vec<(String, Place)> = actor_places(layout)
        .into_iter()
        .map(|(name, offset, shape)| {
            (format!("actor.{name}"), Place { vector: Vector::Actor, offset, shape, transposed: false })
        })
        .collect();
    for (prefix, vector) in [("critic", Vector::Critic), ("critic_target", Vector::Target)] {
        // The fused order: per layer both critics' weights `[2, in, out]`, then both biases.
        let mut off = 0;
        for (l, (i, o)) in critic_layers(layout).into_iter().enumerate() {
            for j in 0..2 {
                let shape = vec![o, i];
                out.push((
                    format!("{prefix}.qf{j}.{}.weight", 2 * l),
                    Place { vector, offset: off + j * i * o, shape, transposed: true },
                ));
            }
            off += 2 * i * o;
            for j in 0..2 {
                let place = Place { vector, offset: off + j * o, shape: vec![o], transposed: false };
                out.push((format!("{prefix}.qf{j}.{}.bias", 2 * l), place));
            }
            off += 2 * o;
        }
    }
    out
}

fn vector(state: &SacState, v: Vector) -> &[f32] {
    match v {
        Vector::Actor => &state.actor,
        Vector::Critic => &state.critic,
        Vector::Target => &state.target,
    }
}

fn vector_mut(state: &mut SacState, v: Vector) -> &mut [f32] {
    match v {
        Vector::Actor => &mut state.actor,
        Vector::Critic => &mut state.critic,
        Vector::Target => &mut state.target,
    }
}

/// A tensor's values in SB3's layout (`[out, in]`, row-major), as f64.
fn sb3_values(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_device(Device::Cpu).to_kind(Kind::Double).flatten(0, -1)).expect("a float tensor")
}

/// Reads an `.npz` the Python side wrote.
fn read(path: &Path) -> anyhow::Result<HashMap<String, Tensor>> {
    Ok(Tensor::read_npz(path).with_context(|| format!("reading {}", path.display()))?.into_iter().collect())
}

/// Our state's tensors by SB3's names, each in SB3's layout.
pub fn as_sb3(layout: &PolicyLayout, state: &SacState) -> HashMap<String, Vec<f64>> {
    places(layout)
        .into_iter()
        .map(|(name, p)| {
            let v = vector(state, p.vector);
            (name, (0..p.len()).map(|k| v[p.at(k)] as f64).collect())
        })
        .collect()
}

/// `state` with SB3's tensors `init.<name>` written into its networks.
fn load_sb3(layout: &PolicyLayout, mut state: SacState, inputs: &HashMap<String, Tensor>) -> anyhow::Result<SacState> {
    for (name, p) in places(layout) {
        let t = inputs.get(&format!("init.{name}")).with_context(|| format!("SB3's init has no {name}"))?;
        let got: Vec<usize> = t.size().iter().map(|&d| d as usize).collect();
        anyhow::ensure!(got == p.shape, "SB3's {name} is {got:?}, this network's {:?}", p.shape);
        let v = vector_mut(&mut state, p.vector);
        for (k, x) in sb3_values(t).into_iter().enumerate() {
            v[p.at(k)] = x as f32;
        }
    }
    Ok(state)
}

/// Our run on the inputs in `dir`: every loss per update and every tensor (by SB3's names)
/// after each count in `record`.
pub struct Run {
    pub losses: HashMap<String, Vec<f64>>,
    pub tensors: HashMap<usize, HashMap<String, Vec<f64>>>,
}

impl Run {
    /// Reads one of SB3's runs (`sb3-float32.npz` or `sb3-float64.npz`).
    pub fn sb3(path: &Path, record: &[usize]) -> anyhow::Result<Run> {
        let all = read(path)?;
        let value = |k: &str| all.get(k).map(sb3_values).with_context(|| format!("{} has no {k}", path.display()));
        let losses = LOSSES.iter().map(|&k| Ok((k.to_string(), value(k)?))).collect::<anyhow::Result<_>>()?;
        let mut tensors = HashMap::new();
        for &k in record {
            let prefix = format!("u{k}.");
            let at: HashMap<_, _> = all
                .iter()
                .filter_map(|(name, t)| name.strip_prefix(&prefix).map(|n| (n.to_string(), sb3_values(t))))
                .collect();
            anyhow::ensure!(!at.is_empty(), "{} has no tensors after update {k}", path.display());
            tensors.insert(k, at);
        }
        Ok(Run { losses, tensors })
    }

    /// Our [`Sac::update`] on `dir/inputs.npz`: SB3's initial networks, its rows and its draws,
    /// with `params` (SB3's are [`sb3_params`]).
    pub fn ours(dir: &Path, device: LearnerDevice, params: SacParams, record: &[usize]) -> anyhow::Result<Run> {
        let layout = PolicyLayout::paper(OBS, ACT);
        let inputs = read(&dir.join("inputs.npz"))?;
        let mut sac = Sac::new(layout, params, device, 0)?;
        let state = load_sb3(&layout, sac.state(), &inputs)?;
        sac.restore(&state)?;
        let dev = sac.device;
        let get = |k: &str| inputs.get(k).map(|t| t.to_device(dev)).with_context(|| format!("inputs.npz has no {k}"));
        let (obs, act, reward, next_obs, terminated) =
            (get("obs")?, get("act")?, get("reward")?, get("next_obs")?, get("terminated")?);
        let (index, eps, eps_next) = (get("index")?, get("eps")?, get("eps_next")?);
        let updates = index.size()[0];
        let mut losses: HashMap<String, Vec<f64>> = LOSSES.iter().map(|k| (k.to_string(), Vec::new())).collect();
        let mut tensors = HashMap::new();
        for k in 0..updates {
            let rows = index.get(k);
            let batch = Minibatch {
                obs: obs.index_select(0, &rows),
                act: act.index_select(0, &rows),
                reward: reward.index_select(0, &rows).view([-1]),
                next_obs: next_obs.index_select(0, &rows),
                terminated: terminated.index_select(0, &rows).view([-1]),
            };
            let noise = SampleNoise { next: eps_next.get(k), now: eps.get(k) };
            let stats = sac.update_with_noise(&batch, None, &noise);
            // alpha = exp(log_alpha as f64), so its log is log_alpha to f64's rounding.
            let log_alpha = stats.alpha.ln();
            for (name, v) in [
                ("critic_loss", stats.critic_loss),
                ("actor_loss", stats.actor_loss),
                ("alpha_loss", stats.alpha_loss),
                ("log_alpha", log_alpha),
            ] {
                losses.get_mut(name).expect("a loss").push(v);
            }
            let done = k as usize + 1;
            if record.contains(&done) {
                tensors.insert(done, as_sb3(&layout, &sac.state()));
            }
        }
        Ok(Run { losses, tensors })
    }
}

/// `max |x - y| / max |y|`.
pub fn drift(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "drift of two lengths");
    let scale = y.iter().fold(0f64, |m, v| m.max(v.abs()));
    let diff = x.iter().zip(y).fold(0f64, |m, (a, b)| m.max((a - b).abs()));
    if diff == 0.0 { 0.0 } else { diff / scale.max(f64::MIN_POSITIVE) }
}

/// A loss's drift at update `k` (from 1): `|x_k - y_k| / max_{i <= k} |y_i|`.
pub fn loss_drift(x: &[f64], y: &[f64], k: usize) -> f64 {
    let scale = y[..k].iter().fold(0f64, |m, v| m.max(v.abs()));
    let diff = (x[k - 1] - y[k - 1]).abs();
    if diff == 0.0 { 0.0 } else { diff / scale.max(f64::MIN_POSITIVE) }
}

/// One line of the report: a tensor, a network or a loss, and its drifts at each recorded count.
pub struct Line {
    pub name: String,
    /// Per recorded count: (ours vs SB3 float32, ours vs float64, SB3 float32 vs float64).
    pub at: Vec<(f64, f64, f64)>,
}

/// What the harness measured.
pub struct Report {
    /// Per tensor, by SB3's names: the largest relative drift ([`drift`]).
    pub tensors: Vec<Line>,
    /// Per network (`actor`, `critic`, `critic_target`: [`l2_drift`] over all its values) and per
    /// loss (the root mean square of [`loss_drift`] over the updates so far): the measures the
    /// verdict compares, whose size does not hang on one value.
    pub pooled: Vec<Line>,
}

/// `||x - y||_2 / ||y||_2`.
pub fn l2_drift(x: &[f64], y: &[f64]) -> f64 {
    assert_eq!(x.len(), y.len(), "drift of two lengths");
    let diff: f64 = x.iter().zip(y).map(|(a, b)| (a - b) * (a - b)).sum();
    let scale: f64 = y.iter().map(|b| b * b).sum();
    if diff == 0.0 { 0.0 } else { (diff / scale.max(f64::MIN_POSITIVE)).sqrt() }
}

/// The root mean square of a loss's [`loss_drift`] over updates 1 to `k`.
fn loss_rms(x: &[f64], y: &[f64], k: usize) -> f64 {
    ((1..=k).map(|i| loss_drift(x, y, i).powi(2)).sum::<f64>() / k as f64).sqrt()
}

/// The three drifts of one measure at each count: ours vs SB3, ours vs float64, SB3 vs float64.
fn three(record: &[usize], f: impl Fn(usize, usize) -> f64) -> Vec<(f64, f64, f64)> {
    // f(k, pair): pair 0 = (ours, sb3), 1 = (ours, float64), 2 = (sb3, float64).
    record.iter().map(|&k| (f(k, 0), f(k, 1), f(k, 2))).collect()
}

/// Every tensor's, network's and loss's drifts, ours against SB3's two runs, at each count in
/// `record`.
pub fn compare(ours: &Run, sb3: &Run, sb3_64: &Run, record: &[usize]) -> Report {
    let pair = |p: usize| match p {
        0 => (ours, sb3),
        1 => (ours, sb3_64),
        _ => (sb3, sb3_64),
    };
    let mut names: Vec<String> = sb3.tensors[&record[0]].keys().cloned().collect();
    names.sort();
    let tensors = names
        .iter()
        .map(|name| Line {
            name: name.clone(),
            at: three(record, |k, p| {
                let (x, y) = pair(p);
                drift(&x.tensors[&k][name], &y.tensors[&k][name])
            }),
        })
        .collect();
    let mut pooled: Vec<Line> = ["actor", "critic", "critic_target"]
        .into_iter()
        .map(|network| {
            let prefix = format!("{network}.");
            let of = |run: &Run, k: usize| -> Vec<f64> {
                names.iter().filter(|n| n.starts_with(&prefix)).flat_map(|n| run.tensors[&k][n].clone()).collect()
            };
            let at = three(record, |k, p| {
                let (x, y) = pair(p);
                l2_drift(&of(x, k), &of(y, k))
            });
            Line { name: network.to_string(), at }
        })
        .collect();
    pooled.extend(LOSSES.iter().map(|&name| Line {
        name: name.to_string(),
        at: three(record, |k, p| {
            let (x, y) = pair(p);
            loss_rms(&x.losses[name], &y.losses[name], k)
        }),
    }));
    Report { tensors, pooled }
}

/// A run in a fresh directory: SB3's side, then ours with `params`; the lines of [`compare`].
pub fn harness(dir: &Path, updates: usize, record: &[usize], seed: u64, device: &str) -> anyhow::Result<Report> {
    run_sb3(dir, updates, record, seed, device)?;
    let learner = aerl_master::learner::prepare(device)?;
    let ours = Run::ours(dir, learner, sb3_params(), record)?;
    let sb3 = Run::sb3(&dir.join("sb3-float32.npz"), record)?;
    let sb3_64 = Run::sb3(&dir.join("sb3-float64.npz"), record)?;
    Ok(compare(&ours, &sb3, &sb3_64, record))
}

/// How far ours may drift from SB3's float64 run, in units of SB3 float32's own drift from it.
pub const ROUNDING: f64 = 4.0;
/// Drifts below this (about 8 float32 ulps of the tensor's largest value) count as rounding
/// whatever the ratio: at one update SB3's float32 run can land on the float64 values' bits.
pub const FLOOR: f64 = 1e-6;

/// The harness's verdict: the worst line, its count, and its ratio.
pub struct Verdict {
    pub within: bool,
    pub worst: String,
    pub at: usize,
    pub ours: f64,
    pub sb3: f64,
}

/// Within rounding when, for every network and loss ([`Report::pooled`]) and count, ours' drift
/// from the float64 run is at most [`ROUNDING`] times SB3 float32's (each floored at [`FLOOR`]).
pub fn verdict(report: &Report, record: &[usize]) -> Verdict {
    let mut worst = Verdict { within: true, worst: String::new(), at: 0, ours: 0.0, sb3: 0.0 };
    let mut worst_ratio = -1.0;
    for line in &report.pooled {
        for (&k, &(_, ours, sb3)) in record.iter().zip(&line.at) {
            let ratio = ours.max(FLOOR) / sb3.max(FLOOR);
            if ratio > worst_ratio {
                worst_ratio = ratio;
                worst = Verdict { within: ratio <= ROUNDING, worst: line.name.clone(), at: k, ours, sb3 };
            }
        }
    }
    worst
}

impl std::fmt::Display for Verdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ratio = self.ours.max(FLOOR) / self.sb3.max(FLOOR);
        write!(
            f,
            "{}: the largest drift from SB3's float64 run, against SB3 float32's own, is {} after {} updates: ours {:.2e}, \
             SB3 float32 {:.2e} (ratio {ratio:.2}, floor {FLOOR:.0e}; within rounding up to {ROUNDING})",
            if self.within { "within float32 rounding" } else { "BEYOND float32 rounding" },
            self.worst,
            self.at,
            self.ours,
            self.sb3,
        )
    }
}
