//! SAC v2 on tch (Haarnoja et al. 2018): a tanh-squashed Gaussian actor, twin critics with
//! target copies (clipped double Q, Polyak `tau`), automatic entropy tuning with target `-|A|`,
//! and the policy-direction term of AESAC (Eq. 7-12). CUDA when present, CPU otherwise.
//!
//! Each network lives in one flat parameter tensor, and layers are views into it:
//! - the actor's flat tensor *is* proto's layout (`fc1, fc2, mean, log_std`, `nn.Linear` order),
//!   so an individual is `actor[..individual_len]` with no copying tricks;
//! - the twin critics share one flat tensor, critic 0's layers then critic 1's, each critic a
//!   block of views of its own ([`Critic`]), so that each critic's Adam step and Polyak update is
//!   one range of it (checkpoints keep the fused order: see [`critic_segments`]);
//! - the gradients are written by hand, layer by layer, into a flat gradient tensor per network
//!   (views per weight and bias, like the parameters), for one Adam step over the flat vector:
//!   no autograd graph, no gradient concatenation, and only the products the chain rule needs
//!   (the actor loss takes `dQ/da` through the critics, not their weight gradients, and each
//!   row's through its minimum critic alone);
//! - on the CPU, torch runs single-threaded and the update splits into halves that run on two
//!   threads ([`join`]): the actor on `s` and `s'`, the two target critics, each critic's fit,
//!   step and forward at the actor's sample, each critic's `dQ/da` and the actor's backward from
//!   it down to fc2 on the rows where that critic is the minimum, two products of the rest of the
//!   actor's backward, the two halves of the actor's Adam step.

use std::sync::{Arc, Mutex, mpsc};

use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN, PolicyLayout};
use aerl_proto::noise::NoiseRng;
use tch::{Device, Kind, Tensor};

/// Which norm the policy direction uses (Eq. 7 or Eq. 8), or none.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    None,
    L1,
    L2,
}

/// SAC hyperparameters.
#[derive(Clone, Copy, Debug)]
pub struct SacParams {
    /// `beta_RL`, the learning rate of actor, critics and alpha.
    pub lr: f64,
    /// Discount `gamma`.
    pub gamma: f64,
    /// Polyak coefficient `tau`.
    pub tau: f64,
    /// Policy direction norm and coefficient `kappa`.
    pub direction: Direction,
    pub kappa: f64,
}

/// One minibatch: `s, a, r, s', terminated` as `[B, ...]` f32 tensors on the learner's device.
pub struct Batch {
    pub obs: Tensor,
    pub act: Tensor,
    pub reward: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
}

/// Losses and temperature of one update, for the metrics.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha_loss: f64,
    pub alpha: f64,
    /// `D(phi_RL, phi_best)` of Eq. 7/8 (0 when the direction term is off).
    pub direction: f64,
}

/// Shapes of each critic of the twin pair: per layer `(inputs, outputs)`.
fn critic_layers(layout: &PolicyLayout) -> [(usize, usize); 3] {
    let i = layout.obs_dim + layout.act_dim;
    [(i, layout.hidden[0]), (layout.hidden[0], layout.hidden[1]), (layout.hidden[1], 1)]
}

/// Flat length of one critic (weights and biases).
fn one_critic_len(layout: &PolicyLayout) -> usize {
    critic_layers(layout).iter().map(|&(i, o)| i * o + o).sum()
}

/// Flat length of the twin critic (both critics).
fn critic_len(layout: &PolicyLayout) -> usize {
    2 * one_critic_len(layout)
}

/// The twin critic's values in two orders: the fused order of checkpoints and of the initial
/// draws (per layer both critics' weights `[2, in, out]`, then both biases `[2, 1, out]`), and
/// the learner's blocks (critic 0's weights and biases layer by layer, then critic 1's). As
/// segments `(fused offset, block offset, length)`.
fn critic_segments(layout: &PolicyLayout) -> Vec<(usize, usize, usize)> {
    let per_critic = one_critic_len(layout);
    let (mut fused, mut block, mut segments) = (0, 0, Vec::new());
    for (i, o) in critic_layers(layout) {
        for len in [i * o, o] {
            segments.extend((0..2).map(|j| (fused + j * len, j * per_critic + block, len)));
            fused += 2 * len;
            block += len;
        }
    }
    segments
}

/// `values` of the twin critic reordered, fused to blocks (`to_blocks`) or blocks to fused.
fn reorder_critic(layout: &PolicyLayout, values: &[f32], to_blocks: bool) -> Vec<f32> {
    let mut out = vec![0f32; values.len()];
    for (fused, block, len) in critic_segments(layout) {
        let (from, to) = if to_blocks { (fused, block) } else { (block, fused) };
        out[to..to + len].copy_from_slice(&values[from..from + len]);
    }
    out
}

/// PyTorch's default `nn.Linear` init, `U(-1/sqrt(in), 1/sqrt(in))` for weights and biases, drawn
/// from `rng` in flat order so that the same seed gives the same network on every machine.
fn uniform_init(rng: &mut NoiseRng, fan_in: usize, out: &mut [f32]) {
    let bound = 1.0 / (fan_in as f64).sqrt();
    out.iter_mut().for_each(|v| *v = rng.uniform_in(-bound, bound) as f32);
}

/// One network's parameters and the gradient of its loss: two flat tensors and, aliasing each,
/// one view per weight and bias in flat order, covering it exactly. The backward passes write
/// every gradient view on every update, so no gradient is ever stale or zero-filled.
struct Params {
    flat: Tensor,
    /// Views of `flat`: the network's weights and biases.
    views: Vec<Tensor>,
    /// `d loss / d flat`.
    grad: Tensor,
    /// Views of `grad`, one per entry of `views`.
    grads: Vec<Tensor>,
}

impl Params {
    /// Parameters holding `values`, split into tensors of `shapes` (in flat order).
    fn new(values: &[f32], shapes: &[Vec<i64>], device: Device) -> Self {
        let n: i64 = shapes.iter().map(|s| s.iter().product::<i64>()).sum();
        assert_eq!(n as usize, values.len(), "parameter shapes must cover the flat vector");
        let flat = Tensor::from_slice(values).to_device(device);
        let grad = flat.zeros_like();
        let (views, grads) = (split(&flat, shapes), split(&grad, shapes));
        Params { flat, views, grad, grads }
    }
}

/// Views of `flat` of `shapes`, back to back.
fn split(flat: &Tensor, shapes: &[Vec<i64>]) -> Vec<Tensor> {
    let mut off = 0;
    shapes
        .iter()
        .map(|shape| {
            let len: i64 = shape.iter().product();
            let v = flat.narrow(0, off, len).view(shape.as_slice());
            off += len;
            v
        })
        .collect()
}

/// The actor's forward on a batch, kept for its backward.
struct ActorPass {
    /// The post-ReLU trunk activations `h1 = relu(fc1 s)`, `h2 = relu(fc2 h1)`.
    h1: Tensor,
    h2: Tensor,
    /// The heads: `mean` and the unclamped `log_std`.
    mean: Tensor,
    log_std: Tensor,
}

/// A reparameterised tanh-Gaussian sample and what its gradient needs.
struct Squashed {
    /// `a = tanh(u)`, `u = mean + std * eps`.
    a: Tensor,
    /// `log pi(a|s)`, `[B]`.
    logp: Tensor,
    /// `std * eps = du / d log_std`.
    noise: Tensor,
    /// 1 where the raw `log_std` lies inside its clamp (where the clamp passes the gradient).
    inside: Tensor,
}

impl Squashed {
    /// `a = tanh(mean + std * eps)` with `log_std` clamped to `[LOG_STD_MIN, LOG_STD_MAX]`, and
    /// `log pi(a|s)` by the change of variables `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`.
    /// On the CPU outside autograd in one pass over `[B, |A|]` ([`Squashed::new_cpu`]), else in
    /// torch operations.
    fn new(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> Self {
        if on_cpu(&[mean, log_std, eps]) { Self::new_cpu(mean, log_std, eps) } else { Self::new_torch(mean, log_std, eps) }
    }

    /// [`Squashed::new`] in one pass: at this size (`[256, 6]`) the twenty torch operations cost
    /// their dispatch, not their arithmetic. `log(1 - tanh(u)^2) = 2 (log 2 - |u| - log(1 +
    /// e^{-2|u|}))` and `tanh(u) = sign(u) (1 - e^{-2|u|}) / (1 + e^{-2|u|})`, from `expm1` so that
    /// a small `|u|` keeps its precision.
    fn new_cpu(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> Self {
        let (rows, dims) = mean.size2().expect("a [B, |A|] mean");
        let [a, noise, inside] = [(); 3].map(|_| Tensor::empty([rows, dims], (Kind::Float, Device::Cpu)));
        let logp = Tensor::empty([rows], (Kind::Float, Device::Cpu));
        let (n, dims) = ((rows * dims) as usize, dims as usize);
        // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`) of this thread; the outputs
        // are new, and the inputs are only read.
        let (m, ls, e, out_a, out_noise, out_inside, out_logp) = unsafe {
            (&*cpu_f32(mean, 0, n), &*cpu_f32(log_std, 0, n), &*cpu_f32(eps, 0, n), cpu_f32(&a, 0, n), cpu_f32(&noise, 0, n), cpu_f32(&inside, 0, n), cpu_f32(&logp, 0, rows as usize))
        };
        let (ln_2, half_ln_2pi) = (std::f32::consts::LN_2, 0.5 * (2.0 * std::f32::consts::PI).ln());
        for (r, logp) in out_logp.iter_mut().enumerate() {
            let mut sum = 0f32;
            for k in r * dims..(r + 1) * dims {
                let l = ls[k].clamp(LOG_STD_MIN, LOG_STD_MAX);
                let z = l.exp() * e[k];
                let u = m[k] + z;
                let em = (-2.0 * u.abs()).exp_m1();
                out_a[k] = (-em / (2.0 + em)).copysign(u);
                let log_det = 2.0 * (ln_2 - u.abs() - (2.0 + em).ln());
                sum += -0.5 * e[k] * e[k] - l - half_ln_2pi - log_det;
                out_noise[k] = z;
                out_inside[k] = (l == ls[k]) as u8 as f32;
            }
            *logp = sum;
        }
        Squashed { a, logp, noise, inside }
    }

    /// [`Squashed::new`] in torch operations (any device, autograd too).
    fn new_torch(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> Self {
        let clamped = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
        let noise = clamped.exp() * eps;
        let u = mean + &noise;
        let gauss = (eps.square() * -0.5 - &clamped - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, Kind::Float);
        // log|det d tanh(u)/du| = sum log(1 - tanh(u)^2).
        let log_det = ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2).sum_dim_intlist(-1, false, Kind::Float) * -2.0;
        Squashed { a: u.tanh(), logp: gauss - log_det, noise, inside: clamped.eq_tensor(log_std).to_kind(Kind::Float) }
    }

    /// The actor loss's gradient at the sample's pre-squash `u` and raw `log_std`, from `dL/da`
    /// (through the critics): `dL/du = dL/da (1 - a^2) + c 2a` with `c = alpha / B`
    /// (`d log pi/du = 2 tanh(u)`: the Gaussian term does not depend on `u` given `eps`), `dL/dmean
    /// = dL/du`, and `dL/dlog_std = (dL/du std eps - c)` where the clamp passes. In torch
    /// operations; on the CPU, [`HeadRows`] takes it row by row on each lane.
    fn backward(&self, da: &Tensor, c: f64) -> (Tensor, Tensor) {
        let du = da * (1.0 - self.a.square()) + &self.a * (2.0 * c);
        let dlog_std = (&du * &self.noise - c) * &self.inside;
        (du, dlog_std)
    }

    /// Another handle on the same tensors, for another thread.
    fn handle(&self) -> Self {
        Squashed { a: self.a.shallow_clone(), logp: self.logp.shallow_clone(), noise: self.noise.shallow_clone(), inside: self.inside.shallow_clone() }
    }
}

/// The actor's backward from `dL/da` down to fc2's output on the CPU, a batch row at a time so
/// that each lane takes the rows of its own critic's `dQ/da`: per row, [`Squashed::backward`],
/// then `dL/dz2 = [dL/dmean, dL/dlog_std] [W_mean; W_log_std] [h2 > 0]` through both heads. It
/// fills rows of `du`, `dlog_std` (`[B, |A|]`) and `dz2` (`[B, H2]`), tensors of its own that
/// both lanes write at once, each its own rows.
struct HeadRows {
    sample: Squashed,
    /// The heads' weights `[|A|, H2]` each, and fc2's output `h2` `[B, H2]`.
    w_mean: Tensor,
    w_log_std: Tensor,
    h2: Tensor,
    du: SharedRows,
    dlog_std: SharedRows,
    dz2: SharedRows,
}

impl HeadRows {
    /// The backward of `sample` through the heads `w_mean`, `w_log_std` at fc2's output `h2`,
    /// with new outputs of their shapes (every row written by [`HeadRows::fill`]).
    fn new(sample: &Squashed, w_mean: &Tensor, w_log_std: &Tensor, h2: &Tensor) -> Self {
        let rows = |t: &Tensor| SharedRows::new(t.empty_like());
        let (du, dlog_std, dz2) = (rows(&sample.a), rows(&sample.a), rows(h2));
        HeadRows { sample: sample.handle(), w_mean: w_mean.shallow_clone(), w_log_std: w_log_std.shallow_clone(), h2: h2.shallow_clone(), du, dlog_std, dz2 }
    }

    /// Another handle on the same tensors, for the other lane.
    fn handle(&self) -> Self {
        let h = |t: &Tensor| t.shallow_clone();
        HeadRows {
            sample: self.sample.handle(),
            w_mean: h(&self.w_mean),
            w_log_std: h(&self.w_log_std),
            h2: h(&self.h2),
            du: self.du.handle(),
            dlog_std: self.dlog_std.handle(),
            dz2: self.dz2.handle(),
        }
    }

    /// Fills batch rows `rows` from `da` (`[rows.len(), |A|]`, in `rows`' order), with `c =
    /// alpha / B`. The sums over the heads' `2|A|` rows run in one fixed order (the mean head's,
    /// then the log-std head's; a product, then a sum), so every row's bits are the same on any
    /// lane and CPU.
    ///
    /// # Safety
    /// No other thread writes these rows, or reads them, while it runs.
    unsafe fn fill(&self, rows: &[i64], da: &Tensor, c: f32) {
        let (batch, acts) = self.sample.a.size2().expect("a [B, |A|] sample");
        let (batch, acts, width) = (batch as usize, acts as usize, self.dz2.width);
        // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`), only read here and by the
        // other lane.
        let (da, a, noise, inside, w_mean, w_log_std, h2) = unsafe {
            let s = &self.sample;
            let n = batch * acts;
            (
                &*cpu_f32(da, 0, rows.len() * acts),
                &*cpu_f32(&s.a, 0, n),
                &*cpu_f32(&s.noise, 0, n),
                &*cpu_f32(&s.inside, 0, n),
                &*cpu_f32(&self.w_mean, 0, acts * width),
                &*cpu_f32(&self.w_log_std, 0, acts * width),
                &*cpu_f32(&self.h2, 0, batch * width),
            )
        };
        let heads: Vec<&[f32]> = w_mean.chunks_exact(width).chain(w_log_std.chunks_exact(width)).collect();
        let mut g = vec![0f32; 2 * acts];
        for (da, &b) in da.chunks_exact(acts).zip(rows) {
            let b = b as usize;
            for k in 0..acts {
                let i = b * acts + k;
                let du = da[k] * (1.0 - a[i] * a[i]) + a[i] * (2.0 * c);
                g[k] = du;
                g[acts + k] = (du * noise[i] - c) * inside[i];
            }
            // SAFETY: row `b` is this call's alone (the caller's promise).
            let (du, dlog_std, dz2) = unsafe { (self.du.row(b), self.dlog_std.row(b), self.dz2.row(b)) };
            du.copy_from_slice(&g[..acts]);
            dlog_std.copy_from_slice(&g[acts..]);
            head_row(&g, &heads, &h2[b * width..][..width], dz2);
        }
    }

    /// `(du, dlog_std, dz2)`, once every row is filled.
    fn into_tensors(self) -> (Tensor, Tensor, Tensor) {
        (self.du.tensor, self.dlog_std.tensor, self.dz2.tensor)
    }
}

/// `out_i = [h_i > 0] sum_k g_k w_k[i]` over the heads' rows `w_k` in `k` order, sixteen columns
/// at a time in registers: by AVX2 where the CPU has it, else by the baseline's vector unit, the
/// same operations in the same order (no fused multiply-add), so the same bits.
fn head_row(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2.
        return unsafe { head_row_avx2(g, w, h, out) };
    }
    head_row_values(g, w, h, out)
}

/// [`head_row`]'s arithmetic, written once for both vector units.
#[inline(always)]
fn head_row_values(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    const C: usize = 16;
    let whole = out.len() - out.len() % C;
    for c in (0..whole).step_by(C) {
        let mut acc = [0f32; C];
        for (&g, w) in g.iter().zip(w) {
            for (a, &w) in acc.iter_mut().zip(&w[c..c + C]) {
                *a += g * w;
            }
        }
        for ((o, a), &h) in out[c..c + C].iter_mut().zip(acc).zip(&h[c..c + C]) {
            *o = where_positive(h, a);
        }
    }
    for i in whole..out.len() {
        out[i] = where_positive(h[i], g.iter().zip(w).fold(0.0, |a, (&g, w)| a + g * w[i]));
    }
}

/// [`head_row_values`] in AVX2's 8-wide vectors.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn head_row_avx2(g: &[f32], w: &[&[f32]], h: &[f32], out: &mut [f32]) {
    head_row_values(g, w, h, out)
}

/// A contiguous `[rows, width]` f32 CPU tensor whose rows two threads fill at the same time, each
/// its own: a row at a time, so that neither holds a reference to the other's rows.
struct SharedRows {
    tensor: Tensor,
    ptr: *mut f32,
    rows: usize,
    width: usize,
}

// SAFETY: the pointer is into `tensor`'s storage, which the handle keeps alive; `row`'s callers
// keep the threads to rows of their own.
unsafe impl Send for SharedRows {}

impl SharedRows {
    /// The rows of `tensor`, a contiguous `[rows, width]` f32 CPU tensor.
    fn new(tensor: Tensor) -> Self {
        let (rows, width) = tensor.size2().expect("a [rows, width] tensor");
        let (rows, width) = (rows as usize, width as usize);
        // SAFETY: the slice is dropped at once; only the pointer is kept.
        let ptr = unsafe { cpu_f32(&tensor, 0, rows * width).as_mut_ptr() };
        SharedRows { tensor, ptr, rows, width }
    }

    /// Another handle on the same rows, for the other thread.
    fn handle(&self) -> Self {
        SharedRows { tensor: self.tensor.shallow_clone(), ..*self }
    }

    /// Row `r`.
    ///
    /// # Safety
    /// No other thread touches row `r` while the slice lives.
    unsafe fn row(&self, r: usize) -> &mut [f32] {
        assert!(r < self.rows, "row {r} of {}", self.rows);
        // SAFETY: in bounds (checked above) of the tensor's values, which live as long as `self`.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(r * self.width), self.width) }
    }
}

/// The actor loss's SAC part `E[alpha log pi(a|s) - min_j Q_j(s, a)]` at the critics' values
/// `q0, q1` and the sample's `logp` (`[B]` each), with `E[log pi]` and where its gradient flows:
/// `dL/dQ_j` is `-1/B` on the rows where critic `j` is the minimum (the first on a tie) and 0 on
/// the others, so each row's `dQ/da` is taken through its minimum critic alone.
struct ClippedQ {
    loss: f64,
    logp_mean: f64,
    /// The batch rows where critic `j` is the minimum (ascending): a partition of the batch.
    rows: [Vec<i64>; 2],
}

impl ClippedQ {
    /// On the CPU outside autograd in one pass over the batch, else in torch operations.
    fn new(q0: &Tensor, q1: &Tensor, logp: &Tensor, alpha: f64) -> Self {
        if !on_cpu(&[q0, q1, logp]) {
            let first = q0.le_tensor(q1);
            return ClippedQ {
                loss: (logp * alpha - q0.minimum(q1)).mean(Kind::Float).double_value(&[]),
                logp_mean: logp.mean(Kind::Float).double_value(&[]),
                rows: [&first, &first.logical_not()].map(|m| Vec::<i64>::try_from(m.nonzero().squeeze_dim(1).to_device(Device::Cpu)).expect("i64 rows")),
            };
        }
        let n = q0.size()[0] as usize;
        // SAFETY: contiguous f32 CPU tensors of this thread, only read.
        let (q0, q1, logp) = unsafe { (&*cpu_f32(q0, 0, n), &*cpu_f32(q1, 0, n), &*cpu_f32(logp, 0, n)) };
        let (mut loss, mut logp_sum, mut rows) = (0f64, 0f64, [Vec::with_capacity(n), Vec::with_capacity(n)]);
        for b in 0..n {
            rows[(q0[b] > q1[b]) as usize].push(b as i64);
            loss += alpha * logp[b] as f64 - q0[b].min(q1[b]) as f64;
            logp_sum += logp[b] as f64;
        }
        ClippedQ { loss: loss / n as f64, logp_mean: logp_sum / n as f64, rows }
    }
}

/// `y = r + gamma (1 - terminated) (min(q0, q1) - alpha logp)` per row, from the target critics'
/// `q` at `(s', a')` and `logp = log pi(a'|s')`: on the CPU in one pass (in f32, torch's order of
/// operations; a NaN in either `q` stays a NaN), else by torch operations.
fn soft_target(batch: &Batch, [q0, q1]: [&Tensor; 2], logp: &Tensor, gamma: f64, alpha: f64) -> Tensor {
    let (r, d) = (&batch.reward, &batch.terminated);
    if !on_cpu(&[r, d, q0, q1, logp]) {
        return r + (1.0 - d) * gamma * (q0.minimum(q1) - logp * alpha);
    }
    let n = q0.numel();
    let y = Tensor::empty([n as i64], (Kind::Float, Device::Cpu));
    // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`): `y` new, the rest only read.
    let (out, r, d, q0, q1, logp) = unsafe { (cpu_f32(&y, 0, n), &*cpu_f32(r, 0, n), &*cpu_f32(d, 0, n), &*cpu_f32(q0, 0, n), &*cpu_f32(q1, 0, n), &*cpu_f32(logp, 0, n)) };
    let (gamma, alpha) = (gamma as f32, alpha as f32);
    for b in 0..n {
        let q = if q1[b] < q0[b] || q1[b].is_nan() { q1[b] } else { q0[b] };
        out[b] = r[b] + (1.0 - d[b]) * gamma * (q - logp[b] * alpha);
    }
    y
}

/// A tensor like `like` (`[B, n]`) whose rows `rows_j` are the rows of `values_j`, the pairs'
/// rows a partition of `0..B`, by torch's `index_copy` (on the CPU, [`HeadRows`] writes the rows
/// in place).
fn scatter_rows(like: &Tensor, parts: [(&[i64], &Tensor); 2]) -> Tensor {
    parts.iter().fold(like.zeros_like(), |t, (rows, values)| t.index_copy(0, &Tensor::from_slice(rows).to_device(like.device()), values))
}

/// Whether `tensors` are CPU tensors outside autograd (for the one-pass CPU loops).
fn on_cpu(tensors: &[&Tensor]) -> bool {
    tensors.iter().all(|t| t.device() == Device::Cpu && !t.requires_grad())
}

/// One critic of the twin pair: its weights `[in, out]` and biases `[1, out]` per layer (views of
/// critic `j`'s block of the twin parameters) and, for the trained pair, the views of their
/// gradients. Owned handles, so that a thread of its own can run it.
struct Critic {
    p: Vec<Tensor>,
    g: Vec<Tensor>,
}

/// A critic's forward on a batch, kept for its backward: the post-ReLU hidden activations.
struct CriticPass {
    h1: Tensor,
    h2: Tensor,
}

impl Critic {
    /// Critic `j` of the twin views `p` and gradient views `g` (empty for the target).
    fn new(p: &[Tensor], g: &[Tensor], j: usize) -> Self {
        let views = |t: &[Tensor]| if t.is_empty() { Vec::new() } else { handles(&t[6 * j..6 * j + 6]) };
        Critic { p: views(p), g: views(g) }
    }

    /// Another handle on the same tensors, for another thread.
    fn handle(&self) -> Self {
        Critic { p: handles(&self.p), g: handles(&self.g) }
    }

    /// `Q(s, a)` `[B]` for inputs `x = [s, a]` `[B, in]`, and the activations for the backward.
    fn forward(&self, x: &Tensor) -> (Tensor, CriticPass) {
        let p = &self.p;
        let h1 = linear_relu(x, &p[0], &p[1]);
        let h2 = linear_relu(&h1, &p[2], &p[3]);
        (p[5].addmm(&h2, &p[4]).squeeze_dim(-1), CriticPass { h1, h2 })
    }

    /// The fit's loss `sum_b (Q_b - y_b)^2 / 2B`, `dL/dQ = (Q - y) / B` (`[B, 1]`) and `dL/dz2 =
    /// dL/dQ w3^T [h2 > 0]` in one pass over the batch on the CPU, else by torch operations
    /// (the loss summed in f64 on the CPU, in f32 by torch).
    fn output_grads(&self, q: &Tensor, y: &Tensor, pass: &CriticPass) -> (f64, Tensor, Tensor) {
        let rows = q.size()[0];
        if !on_cpu(&[q, y, &pass.h2, &self.p[4]]) {
            let err: Tensor = q - y;
            let loss = err.square().sum(Kind::Float).double_value(&[]) / (2.0 * rows as f64);
            let dq = err / rows as f64;
            let dz2 = relu_backward(dq.unsqueeze(-1) * self.p[4].tr(), &pass.h2);
            return (loss, dq.unsqueeze(-1), dz2);
        }
        let (n, width) = (rows as usize, pass.h2.size()[1] as usize);
        let (dq, dz2) = (Tensor::empty([rows, 1], (Kind::Float, Device::Cpu)), pass.h2.empty_like());
        // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`); `dq` and `dz2` are new, the
        // rest only read.
        let (q, y, h2, w3, out_dq, out_dz2) =
            unsafe { (&*cpu_f32(q, 0, n), &*cpu_f32(y, 0, n), &*cpu_f32(&pass.h2, 0, n * width), &*cpu_f32(&self.p[4], 0, width), cpu_f32(&dq, 0, n), cpu_f32(&dz2, 0, n * width)) };
        let mut sum = 0f64;
        for b in 0..n {
            let err = q[b] - y[b];
            sum += (err as f64) * (err as f64);
            out_dq[b] = err / rows as f32;
            masked_scale(&mut out_dz2[b * width..][..width], &h2[b * width..][..width], w3, out_dq[b]);
        }
        (sum / (2.0 * rows as f64), dq, dz2)
    }

    /// This critic's half of the critic loss, `sum_b (Q(x_b) - y_b)^2 / 2B`, and its gradient in
    /// the critic's parameters, written into the gradient views: `dL/dQ = (Q - y) / B`, then per
    /// layer `dW = input^T dz` and `db` the batch sum of `dz`.
    fn fit(&self, x: &Tensor, y: &Tensor) -> f64 {
        let (q, pass) = self.forward(x);
        let (loss, dq, dz2) = self.output_grads(&q, y, &pass);
        let dz1 = relu_backward(dz2.mm(&self.p[2].tr()), &pass.h1);
        for (k, (input, dz)) in [(x, &dz1), (&pass.h1, &dz2), (&pass.h2, &dq)].into_iter().enumerate() {
            let _ = input.tr().mm_out(&self.g[2 * k], dz);
            let _ = dz.sum_intlist_out(&self.g[2 * k + 1], 0, true, Kind::Float);
        }
        loss
    }

    /// `dL/da` `[n, |A|]` through this critic (a constant) at the batch rows `rows` (`n` indices
    /// into the pass), where `dL/dQ = c`: the gradient into its first layer's action rows (the
    /// inputs after the `obs_dim` state values). Only the rows whose gradient runs through this
    /// critic enter its products. On the CPU the steps around the product are one-pass loops
    /// ([`Critic::action_gradient_cpu`]), else torch operations.
    fn action_gradient(&self, pass: &CriticPass, rows: &[i64], c: f64, obs_dim: i64) -> Tensor {
        if on_cpu(&[&pass.h1, &self.p[0]]) {
            return self.action_gradient_cpu(pass, rows, c as f32, obs_dim as usize);
        }
        self.action_gradient_torch(pass, rows, c, obs_dim)
    }

    /// [`Critic::action_gradient`] in torch operations (any device).
    fn action_gradient_torch(&self, pass: &CriticPass, rows: &[i64], c: f64, obs_dim: i64) -> Tensor {
        let rows = Tensor::from_slice(rows).to_device(pass.h1.device());
        let (h1, h2) = (pass.h1.index_select(0, &rows), pass.h2.index_select(0, &rows));
        // dL/dh2 = c w3^T on every row.
        let dz2 = relu_backward((self.p[4].tr() * c).expand_as(&h2), &h2);
        let dz1 = relu_backward(dz2.mm(&self.p[2].tr()), &h1);
        let w1 = &self.p[0];
        dz1.mm(&w1.narrow(0, obs_dim, w1.size()[0] - obs_dim).tr())
    }

    /// [`Critic::action_gradient`] with its small steps in loops, which at these sizes cost less
    /// than torch's row gathers, ReLU masks and its product with an `|A|`-wide output: `dz2 = c
    /// w3^T [h2 > 0]` gathered at the rows in one pass; `dz2 W2^T` by torch; then per row the
    /// mask `[h1 > 0]` and the `|A|` dot products with `W1`'s action rows ([`action_rows`]).
    fn action_gradient_cpu(&self, pass: &CriticPass, rows: &[i64], c: f32, obs_dim: usize) -> Tensor {
        let ((batch, w1), (_, w2), n) = (pass.h1.size2().unwrap(), pass.h2.size2().unwrap(), rows.len());
        let (batch, w1, w2, acts) = (batch as usize, w1 as usize, w2 as usize, self.p[0].size()[0] as usize - obs_dim);
        let dz2 = Tensor::empty([n as i64, w2 as i64], (Kind::Float, Device::Cpu));
        // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`); `dz2` is new, the rest only
        // read (the other lane reads the same pass, never writes it).
        let (h2, w3, out) = unsafe { (&*cpu_f32(&pass.h2, 0, batch * w2), &*cpu_f32(&self.p[4], 0, w2), cpu_f32(&dz2, 0, n * w2)) };
        for (o, &b) in out.chunks_exact_mut(w2).zip(rows) {
            masked_scale(o, &h2[b as usize * w2..][..w2], w3, c);
        }
        let dz1 = dz2.mm(&self.p[2].tr());
        let da = Tensor::empty([n as i64, acts as i64], (Kind::Float, Device::Cpu));
        // SAFETY: as above; `dz1` and `da` are new.
        let (h1, dz1, w_a, out) =
            unsafe { (&*cpu_f32(&pass.h1, 0, batch * w1), cpu_f32(&dz1, 0, n * w1), &*cpu_f32(&self.p[0], obs_dim * w1, (obs_dim + acts) * w1), cpu_f32(&da, 0, n * acts)) };
        action_rows(rows, w1, h1, dz1, w_a, out);
        da
    }
}

/// What one critic's optimizer step writes: views of its block of the twin critic's parameters,
/// Adam moments and gradient (in [`AdamStep::apply`]'s order), and of the target's same block.
struct CriticBlock {
    adam: [Tensor; 4],
    target: Tensor,
}

impl CriticBlock {
    /// Another handle on the same tensors, for another thread.
    fn handle(&self) -> Self {
        CriticBlock { adam: self.adam.each_ref().map(Tensor::shallow_clone), target: self.target.shallow_clone() }
    }
}

/// New handles on `tensors` (the same storage), for another thread.
fn handles(tensors: &[Tensor]) -> Vec<Tensor> {
    tensors.iter().map(Tensor::shallow_clone).collect()
}

/// A half of a [`join`] sent to the lane: whichever thread takes it first runs it.
type Half = Arc<Mutex<Option<Box<dyn FnOnce() + Send>>>>;

/// A second thread for the update's independent halves. It lives as long as its learner and
/// runs the halves it is sent one at a time (a thread spawned per half would cost about as much
/// as a small matrix product).
struct Lane {
    jobs: mpsc::Sender<Half>,
}

impl Lane {
    fn new() -> Self {
        let (jobs, queue) = mpsc::channel::<Half>();
        // The thread ends when the learner drops its sender.
        std::thread::Builder::new()
            .name("sac-lane".into())
            .spawn(move || {
                // OpenMP's and MKL's thread counts are per thread: without this, a product
                // that reaches MKL before any other torch operation on this thread runs on the
                // default count, starting a team of OpenMP threads that then also slows every
                // later parallel region in the process (libgomp stops spinning once it
                // manages more threads than there are cores).
                tch::set_num_threads(1);
                while let Ok(half) = Lane::wait(&queue) {
                    // Empty when the learner's thread took it back (see `join`).
                    let job = half.lock().expect("a half is never taken mid-panic").take();
                    if let Some(job) = job {
                        job()
                    }
                }
            })
            .expect("cannot start the SAC update's second thread");
        Lane { jobs }
    }

    /// The smallest product of the two hidden widths for which the update runs on two threads.
    /// A join costs a wake-up of the other core (up to ~0.2 ms on a virtual machine), so small
    /// networks are faster on one: measured with `bench_sac --hidden`, two threads took 1.7x as
    /// long at 64 wide, as long at 128, and 0.6-0.7x as long at 192 and 256.
    const MIN_WIDTHS: usize = 160 * 160;

    /// How long a side of a [`join`] polls for the other before it sleeps: a short half often
    /// ends within it, so that its partner need not wake a sleeping core (tens of microseconds
    /// on a virtual machine). It yields the core while it polls, and it is short, because a
    /// worker process may share the machine: a longer poll there holds the core that the other
    /// side, or the worker, is waiting for.
    const SPIN: std::time::Duration = std::time::Duration::from_micros(100);

    /// The next message on `rx`: polling for up to [`Lane::SPIN`], then sleeping.
    fn wait<T>(rx: &mpsc::Receiver<T>) -> Result<T, mpsc::RecvError> {
        let start = std::time::Instant::now();
        loop {
            match rx.try_recv() {
                Ok(v) => return Ok(v),
                Err(mpsc::TryRecvError::Disconnected) => return Err(mpsc::RecvError),
                Err(mpsc::TryRecvError::Empty) if start.elapsed() < Self::SPIN => std::thread::yield_now(),
                Err(mpsc::TryRecvError::Empty) => return rx.recv(),
            }
        }
    }
}

/// Runs `a` here and `b` on `lane` at the same time, or `a` then `b` without a lane: the same
/// operations in the same order on each side either way (torch runs single-threaded in the
/// learner), so results do not depend on it. When `a` is done and the lane has not started `b`
/// (its core taken by a worker process, or its wake-up late), this thread takes `b` back and
/// runs it itself rather than wait for the lane's turn. A panic in `b` comes back as a panic
/// here.
fn join<A, B: Send + 'static>(lane: Option<&Lane>, a: impl FnOnce() -> A, b: impl FnOnce() -> B + Send + 'static) -> (A, B) {
    let Some(lane) = lane else {
        let a = a();
        return (a, b());
    };
    let (done, result) = mpsc::sync_channel(1);
    let job = move || {
        let _ = done.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(b)));
    };
    let half: Half = Arc::new(Mutex::new(Some(Box::new(job))));
    lane.jobs.send(half.clone()).expect("the SAC update's second thread is gone");
    let a = a();
    let unstarted = half.lock().expect("a half is never taken mid-panic").take();
    if let Some(job) = unstarted {
        job()
    }
    let b = Lane::wait(&result).expect("the SAC update's second thread is gone");
    (a, b.unwrap_or_else(|e| std::panic::resume_unwind(e)))
}

/// `out[r, k] = sum_i [h_i > 0] dz_i w_a[k, i]` with `h` row `rows[r]` of `h1` and `dz` row `r`
/// of `dz1` (masked in place), all rows `width` wide: `dL/da` of each row from `dL/dh1`. Each
/// sum is eight partial sums (lane `i % 8`, [`lane_sums`]) added pairwise in a fixed order, then
/// the tail past the last whole eight: the same bits on every CPU.
fn action_rows(rows: &[i64], width: usize, h1: &[f32], dz1: &mut [f32], w_a: &[f32], out: &mut [f32]) {
    let acts = w_a.len() / width;
    let whole = width - width % 8;
    // Four actions' weight rows at a time (the last group repeats its last row where it is
    // short), the same for every batch row.
    let groups: Vec<(usize, [&[f32]; 4])> =
        (0..acts).step_by(4).map(|k0| (k0, std::array::from_fn(|j| &w_a[(k0 + j).min(acts - 1) * width..][..width]))).collect();
    for ((d, &b), out) in dz1.chunks_exact_mut(width).zip(rows).zip(out.chunks_exact_mut(acts)) {
        relu_mask(d, &h1[b as usize * width..][..width]);
        for &(k0, w) in &groups {
            let acc = lane_sums(&d[..whole], w.map(|w| &w[..whole]));
            for (j, o) in out[k0..acts.min(k0 + 4)].iter_mut().enumerate() {
                let (a, tail) = (&acc[j], d[whole..].iter().zip(&w[j][whole..]).fold(0.0, |s, (d, w)| s + d * w));
                *o = (((a[0] + a[4]) + (a[2] + a[6])) + ((a[1] + a[5]) + (a[3] + a[7]))) + tail;
            }
        }
    }
}

/// `acc[j][l] = sum_c d[8c + l] w_j[8c + l]` in `c` order, each term a product then a sum (no
/// fused multiply-add): by AVX2 registers where the CPU has them, else by arrays, the same
/// bits. `d` and the `w_j` are whole eights long.
fn lane_sums(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    assert!(d.len() % 8 == 0 && w.iter().all(|w| w.len() == d.len()), "whole eights of equal length");
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2; the lengths are checked above.
        return unsafe { lane_sums_avx2(d, w) };
    }
    lane_sums_portable(d, w)
}

/// [`lane_sums`] by arrays (the compiler's vector unit of the baseline).
fn lane_sums_portable(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    let mut acc = [[0f32; 8]; 4];
    for (c, d) in d.chunks_exact(8).enumerate() {
        for (acc, w) in acc.iter_mut().zip(&w) {
            for (l, (a, w)) in acc.iter_mut().zip(&w[8 * c..8 * c + 8]).enumerate() {
                *a += d[l] * w;
            }
        }
    }
    acc
}

/// [`lane_sums`] in AVX2 registers, one per action.
///
/// # Safety
/// The CPU has AVX2, and `d` and each `w_j` hold the same whole number of eights.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lane_sums_avx2(d: &[f32], w: [&[f32]; 4]) -> [[f32; 8]; 4] {
    use std::arch::x86_64::*;
    let mut acc = [[0f32; 8]; 4];
    // SAFETY: every load reads eight values below `d.len()`, which each `w_j` has too.
    unsafe {
        let mut r = [_mm256_setzero_ps(); 4];
        for c in (0..d.len()).step_by(8) {
            let dv = _mm256_loadu_ps(d.as_ptr().add(c));
            for (r, w) in r.iter_mut().zip(&w) {
                *r = _mm256_add_ps(*r, _mm256_mul_ps(dv, _mm256_loadu_ps(w.as_ptr().add(c))));
            }
        }
        for (a, r) in acc.iter_mut().zip(r) {
            _mm256_storeu_ps(a.as_mut_ptr(), r);
        }
    }
    acc
}

/// `relu(x w + b)` for a bias `b` of as many values as the output's columns: on the CPU, torch's
/// product alone and then the bias and the ReLU in one pass over its output (torch's `addmm`
/// first copies the bias into the output, and its ReLU is a pass of its own); else by torch.
fn linear_relu(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    if !on_cpu(&[x, w, b]) {
        let mut h = b.addmm(x, w);
        let _ = h.relu_();
        return h;
    }
    let h = x.mm(w);
    let (rows, width) = h.size2().unwrap();
    let (rows, width) = (rows as usize, width as usize);
    // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`): `h` new, `b` only read.
    let (z, b) = unsafe { (cpu_f32(&h, 0, rows * width), &*cpu_f32(b, 0, width)) };
    for row in z.chunks_exact_mut(width) {
        for (z, &b) in row.iter_mut().zip(b) {
            let s = *z + b;
            // `max(s, 0)`, keeping a NaN as torch's ReLU does.
            *z = keep_if(!(s < 0.0), s);
        }
    }
    h
}

/// `dL/dz = dL/dh * [h > 0]` through `h = relu(z)`: on the CPU in place over `dh` (a tensor of
/// the caller's own), else by torch.
fn relu_backward(dh: Tensor, h: &Tensor) -> Tensor {
    if !on_cpu(&[&dh, h]) || !dh.is_contiguous() || dh.size() != h.size() {
        return h.threshold_backward(&dh, 0.0);
    }
    let n = dh.numel();
    // SAFETY: contiguous f32 CPU tensors (checked in `cpu_f32`): `dh` the caller's own, `h` only
    // read.
    let (d, h) = unsafe { (cpu_f32(&dh, 0, n), &*cpu_f32(h, 0, n)) };
    relu_mask(d, h);
    dh
}

/// `out_i = c w_i [h_i > 0]`: a row of `dL/dz2 = dL/dQ w3^T` through the ReLU at `h2`.
fn masked_scale(out: &mut [f32], h: &[f32], w: &[f32], c: f32) {
    for ((o, &h), &w) in out.iter_mut().zip(h).zip(w) {
        *o = where_positive(h, c * w);
    }
}

/// `d_i = d_i [h_i > 0]`, in place.
fn relu_mask(d: &mut [f32], h: &[f32]) {
    for (d, &h) in d.iter_mut().zip(h) {
        *d = where_positive(h, *d);
    }
}

/// `x` where `h > 0`, else `+0.0`.
#[inline(always)]
fn where_positive(h: f32, x: f32) -> f32 {
    keep_if(h > 0.0, x)
}

/// `x` if `keep`, else `+0.0`, as a bit mask rather than a branch: a ReLU's pattern is close to
/// random, so a branch mispredicts on about every other value, and the mask vectorises.
#[inline(always)]
fn keep_if(keep: bool, x: f32) -> f32 {
    f32::from_bits(x.to_bits() & (keep as u32).wrapping_neg())
}

/// `D(phi_RL, phi_best)` of the actor's individual part `phi_RL`: Eq. 7 (`kappa ||phi_RL -
/// phi_best||_1`) or Eq. 8 (`kappa ||phi_RL - phi_best||_2`), `phi_best` a constant; and its
/// gradient in `phi_RL`, Eq. 11 (`kappa sign(diff)`) or Eq. 12 (`kappa diff / ||diff||`, 0 at
/// `diff = 0`).
fn direction_and_gradient(individual: &Tensor, best: &Tensor, direction: Direction, kappa: f64) -> (f64, Tensor) {
    let diff = individual - best;
    match direction {
        Direction::L1 => (kappa * diff.abs().sum(Kind::Float).double_value(&[]), diff.sign() * kappa),
        Direction::L2 => {
            let norm = diff.norm().double_value(&[]);
            let gradient = if norm > 0.0 { diff * (kappa / norm) } else { diff.zeros_like() };
            (kappa * norm, gradient)
        }
        Direction::None => (0.0, diff.zeros_like()),
    }
}

/// The SAC learner. The update's gradients are written out by hand (no autograd): each backward
/// pass is the chain rule of its loss through the networks' layers, checked against autograd in
/// this module's tests.
pub struct Sac {
    pub layout: PolicyLayout,
    pub device: Device,
    params: SacParams,
    /// Actor parameters, proto layout.
    actor: Params,
    /// Twin critic parameters: critic 0's block, then critic 1's.
    critic: Params,
    /// Target critic (its gradient is never used).
    target: Params,
    /// The two critics and the two target critics, each on its own (views of the above).
    critics: [Critic; 2],
    targets: [Critic; 2],
    /// What each critic's step writes (views of the critic's, its optimizer's and the target's blocks).
    blocks: [CriticBlock; 2],
    actor_opt: FlatAdam,
    critic_opt: FlatAdam,
    /// `log_alpha` and its optimizer.
    temperature: Temperature,
    /// `-|A|`.
    target_entropy: f64,
    /// Source of the actor's sampling noise `eps` (ours, not torch's global generator, so that
    /// two learners in one process, or another torch build, never change a run).
    rng: NoiseRng,
    /// Updates done.
    pub updates: u64,
    /// The second thread the update runs its independent halves on (the two critics, two
    /// products of the actor's backward, the halves of each Adam step): on a CPU with two cores
    /// or more, for networks of at least [`Lane::MIN_WIDTHS`]. Torch itself runs
    /// single-threaded in the learner, so the bits are the same without it.
    lane: Option<Lane>,
}

impl Sac {
    /// A new learner with networks initialised from `seed`.
    pub fn new(layout: PolicyLayout, params: SacParams, device: Device, seed: u64) -> anyhow::Result<Self> {
        keep_freed_heap();
        let mut rng = NoiseRng::new(seed);
        let mut actor0 = vec![0f32; layout.actor_len()];
        for l in [layout.fc1(), layout.fc2(), layout.mean(), layout.log_std()] {
            uniform_init(&mut rng, l.inputs, &mut actor0[l.offset..l.end()]);
        }
        let mut critic0 = vec![0f32; critic_len(&layout)];
        let mut off = 0;
        for (i, o) in critic_layers(&layout) {
            // Weights [2, i, o] then biases [2, 1, o]; each critic its own draws.
            let n = 2 * (i * o + o);
            uniform_init(&mut rng, i, &mut critic0[off..off + n]);
            off += n;
        }
        let actor_shapes: Vec<Vec<i64>> =
            layout.tensors(true).into_iter().map(|(_, shape, _)| shape.iter().map(|&d| d as i64).collect()).collect();
        let critic0 = reorder_critic(&layout, &critic0, true);
        let critic_shapes: Vec<Vec<i64>> =
            [0, 1].iter().flat_map(|_| critic_layers(&layout)).flat_map(|(i, o)| [vec![i as i64, o as i64], vec![1, o as i64]]).collect();
        let actor = Params::new(&actor0, &actor_shapes, device);
        let critic = Params::new(&critic0, &critic_shapes, device);
        let target = Params::new(&critic0, &critic_shapes, device);
        let critics = [0, 1].map(|j| Critic::new(&critic.views, &critic.grads, j));
        let targets = [0, 1].map(|j| Critic::new(&target.views, &[], j));
        let critic_opt = FlatAdam::new(&critic.flat, params.lr);
        let len = one_critic_len(&layout) as i64;
        let blocks = [0, 1].map(|j| {
            let view = |t: &Tensor| t.narrow(0, j * len, len);
            CriticBlock { adam: [&critic.flat, &critic_opt.m, &critic_opt.v, &critic.grad].map(view), target: view(&target.flat) }
        });
        // On the CPU the update splits its work into two halves of its own (see `lane`); torch
        // splitting each small product over threads as well would only add synchronisation.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if device == Device::Cpu {
            tch::set_num_threads(1);
        }
        let actor_opt = FlatAdam::new(&actor.flat, params.lr);
        Ok(Sac {
            layout,
            device,
            params,
            actor,
            critic,
            target,
            critics,
            targets,
            blocks,
            actor_opt,
            critic_opt,
            temperature: Temperature { log_alpha: 0.0, m: 0.0, v: 0.0, t: 0, lr: params.lr },
            target_entropy: -(layout.act_dim as f64),
            rng: NoiseRng::new(aerl_proto::noise::derive_seed(seed, 1)),
            updates: 0,
            lane: (device == Device::Cpu && cores >= 2 && layout.hidden[0] * layout.hidden[1] >= Lane::MIN_WIDTHS).then(Lane::new),
        })
    }

    /// Runs the CPU update on one thread or on two (`lanes` 1 or 2); the bits do not change.
    pub fn set_lanes(&mut self, lanes: usize) {
        assert!((1..=2).contains(&lanes), "the update runs on 1 or 2 threads, not {lanes}");
        self.lane = (lanes == 2 && self.device == Device::Cpu).then(Lane::new);
    }

    /// The actor blob in proto's layout (individual + log-std head).
    pub fn actor_blob(&self) -> Vec<f32> {
        to_vec(&self.actor.flat)
    }

    /// Overwrites the actor's trunk + mean head (the individual part) with `individual`.
    pub fn set_actor_individual(&mut self, individual: &[f32]) {
        assert_eq!(individual.len(), self.layout.individual_len());
        self.individual().copy_(&Tensor::from_slice(individual).to_device(self.device));
    }

    /// Current temperature `alpha = exp(log_alpha)`.
    pub fn alpha(&self) -> f64 {
        (self.temperature.log_alpha as f64).exp()
    }

    /// Actor forward: `(mean, log_std)` for observations `[B, O]` (`log_std` not yet clamped).
    pub fn actor_forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let p = Self::actor_pass(&self.actor.views, obs);
        (p.mean, p.log_std)
    }

    /// The actor's layers on `obs` (`nn.Linear`: `y = x W^T + b`). Views in flat order: fc1
    /// (w, b), fc2, mean, log_std.
    fn actor_pass(p: &[Tensor], obs: &Tensor) -> ActorPass {
        let h1 = linear_relu(obs, &p[0].tr(), &p[1]);
        let h2 = linear_relu(&h1, &p[2].tr(), &p[3]);
        // The heads as `W h2^T` (`[|A|, B]`, then transposed): torch's product with |A| rows is
        // faster than with |A| columns.
        let head = |w: &Tensor, b: &Tensor| b.unsqueeze(-1).addmm(w, &h2.tr()).tr().contiguous();
        let (mean, log_std) = (head(&p[4], &p[5]), head(&p[6], &p[7]));
        ActorPass { h1, h2, mean, log_std }
    }

    /// `eps ~ N(0, I)` of `[rows, |A|]` from the learner's own stream.
    fn draw_eps(&mut self, rows: i64) -> Tensor {
        let eps: Vec<f32> = (0..rows as usize * self.layout.act_dim).map(|_| self.rng.standard_normal() as f32).collect();
        Tensor::from_slice(&eps).view([rows, self.layout.act_dim as i64]).to_device(self.device)
    }

    /// One SAC update on `batch`. With `best = Some(phi_best)` the actor loss gets the policy
    /// direction `D(phi_RL, phi_best)` (Eq. 9) over the individual part of the actor.
    pub fn update(&mut self, batch: &Batch, best: Option<&Tensor>) -> UpdateStats {
        let rows = batch.obs.size()[0];
        // The temperature of this update, before its own step.
        let alpha = self.alpha();
        let (eps_next, eps) = (self.draw_eps(rows), self.draw_eps(rows));
        // The actor on s' (for the target) and on s (for its own loss): both before this update.
        let (views, next_obs) = (handles(&self.actor.views), batch.next_obs.shallow_clone());
        let (now, next) = join(
            self.lane.as_ref(),
            || {
                let p = Self::actor_pass(&self.actor.views, &batch.obs);
                let s = Squashed::new(&p.mean, &p.log_std, &eps);
                (p, s)
            },
            move || {
                let p = Self::actor_pass(&views, &next_obs);
                Squashed::new(&p.mean, &p.log_std, &eps_next)
            },
        );
        let y = self.target_value(batch, alpha, &next);
        let step = self.critic_opt.next_step();
        let (critic_loss, at_pi) = self.critic_step(batch, &y, &now.1.a, step);

        let actor = self.actor_gradient(batch, alpha, &now.0, &now.1, at_pi, best);
        self.actor_opt.step(&self.actor.flat, &self.actor.grad, self.lane.as_ref());

        // Temperature: minimise -log_alpha (log pi + target entropy), whose gradient in
        // log_alpha is -(E[log pi] + target entropy).
        let log_alpha = self.temperature.log_alpha as f64;
        let alpha_grad = -(actor.logp_mean + self.target_entropy);
        self.temperature.step(alpha_grad as f32);
        self.updates += 1;
        UpdateStats { critic_loss, actor_loss: actor.loss, alpha_loss: log_alpha * alpha_grad, alpha: self.alpha(), direction: actor.direction }
    }

    /// The critics' target `y = r + gamma (1 - terminated) (min_j Q'_j(s', a') - alpha log
    /// pi(a'|s'))` with `next` the actor's sample at `s'`; one target critic per lane.
    fn target_value(&self, batch: &Batch, alpha: f64, next: &Squashed) -> Tensor {
        let x = Tensor::cat(&[&batch.next_obs, &next.a], 1);
        let (target, xc) = (self.targets[1].handle(), x.shallow_clone());
        let (q0, q1) = join(self.lane.as_ref(), || self.targets[0].forward(&x).0, move || target.forward(&xc).0);
        soft_target(batch, [&q0, &q1], &next.logp, self.params.gamma, alpha)
    }

    /// The critics' step, one critic per lane: critic `j`'s half of the critic loss `1/2 sum_j
    /// E[(Q_j(s, a) - y)^2]` and its gradient (into `critic.grad`), its Adam step `step`, the
    /// Polyak update of its target `Q'_j <- (1 - tau) Q'_j + tau Q_j`, and then its forward at
    /// `(s, a_pi)` for the actor's loss (which SAC takes through the stepped critics). Returns
    /// the critic loss and both forwards.
    fn critic_step(&self, batch: &Batch, y: &Tensor, a_pi: &Tensor, step: AdamStep) -> (f64, [(Tensor, CriticPass); 2]) {
        let (x, x_pi) = (Tensor::cat(&[&batch.obs, &batch.act], 1), Tensor::cat(&[&batch.obs, a_pi], 1));
        let tau = self.params.tau;
        let half = move |critic: &Critic, block: &CriticBlock, x: &Tensor, y: &Tensor, x_pi: &Tensor| {
            let loss = critic.fit(x, y);
            // SAFETY: this critic's block is touched by this lane alone (the other lane steps the
            // other critic's block), and nothing else reads these values until the join.
            unsafe { step.apply(&block.adam, Some((&block.target, tau))) };
            (loss, critic.forward(x_pi))
        };
        let (critic, block, xc, yc, x_pic) = (self.critics[1].handle(), self.blocks[1].handle(), x.shallow_clone(), y.shallow_clone(), x_pi.shallow_clone());
        let ((l0, f0), (l1, f1)) =
            join(self.lane.as_ref(), || half(&self.critics[0], &self.blocks[0], &x, y, &x_pi), move || half(&critic, &block, &xc, &yc, &x_pic));
        (l0 + l1, [f0, f1])
    }

    /// The actor loss `E[alpha log pi(a|s) - min_j Q_j(s, a)] + D(phi_RL, phi_best)` with the
    /// actor's pass `pass` on `s`, its sample `s` and the critics' forwards at it `at_pi`, and its
    /// gradient in the actor's parameters, written into `actor.grad`. The critics are constants
    /// here: only `dQ/da` is taken through them, each row through its minimum critic alone (the
    /// other's gradient there is 0), one critic per lane.
    fn actor_gradient(&self, batch: &Batch, alpha: f64, pass: &ActorPass, s: &Squashed, at_pi: [(Tensor, CriticPass); 2], best: Option<&Tensor>) -> ActorStep {
        let (pa, ga) = (&self.actor.views, &self.actor.grads);
        let [(q0, p0), (q1, p1)] = at_pi;
        let rows = q0.size()[0] as f64;
        let ClippedQ { mut loss, logp_mean, rows: [rows0, rows1] } = ClippedQ::new(&q0, &q1, &s.logp, alpha);
        let (du, dlog_std, dz2) = self.head_gradients(pass, s, [(p0, rows0), (p1, rows1)], -1.0 / rows, alpha / rows);
        // The heads' and fc2's weight gradients (dW = dz^T x, db = the batch sum of dz) and the
        // direction term (Eq. 7-12) on one lane, the gradient down to fc1 and its weights on the
        // other.
        let (g, dz, h1, h2) = (handles(&ga[2..8]), dz2.shallow_clone(), pass.h1.shallow_clone(), pass.h2.shallow_clone());
        let (individual, best, params) = (self.individual(), best.map(Tensor::shallow_clone), self.params);
        let ((), direction) = join(
            self.lane.as_ref(),
            || {
                let dz1 = relu_backward(dz2.mm(&pa[2]), &pass.h1);
                let _ = dz1.tr().mm_out(&ga[0], &batch.obs);
                let _ = dz1.sum_intlist_out(&ga[1], 0, false, Kind::Float);
            },
            move || {
                for (k, (dz, x)) in [(&dz, &h1), (&du, &h2), (&dlog_std, &h2)].into_iter().enumerate() {
                    let _ = dz.tr().mm_out(&g[2 * k], x);
                    let _ = dz.sum_intlist_out(&g[2 * k + 1], 0, false, Kind::Float);
                }
                best.map(|best| direction_and_gradient(&individual, &best, params.direction, params.kappa))
            },
        );
        let mut direction_term = 0.0;
        if let Some((d, gradient)) = direction {
            direction_term = d;
            loss += d;
            let _ = self.actor.grad.narrow(0, 0, gradient.numel() as i64).g_add_(&gradient);
        }
        ActorStep { loss, logp_mean, direction: direction_term }
    }

    /// `dL/du`, `dL/dlog_std` at the sample `s` and `dL/dz2` at fc2's output, from each row's
    /// `dQ/da` through its minimum critic (`at[j]`: critic `j`'s forward at the sample and its
    /// rows, where `dL/dQ = c_q`), with `c_pi = alpha / B` the entropy term's weight. One critic
    /// per lane; on the CPU each lane goes on down to fc2 for its own rows ([`HeadRows`]), else
    /// the rows are scattered and the rest is torch operations.
    fn head_gradients(&self, pass: &ActorPass, s: &Squashed, at: [(CriticPass, Vec<i64>); 2], c_q: f64, c_pi: f64) -> (Tensor, Tensor, Tensor) {
        let [(p0, rows0), (p1, rows1)] = at;
        let (pa, critic, obs_dim) = (&self.actor.views, self.critics[1].handle(), self.layout.obs_dim as i64);
        if on_cpu(&[&s.a, &pass.h2, &pa[4]]) {
            let head = HeadRows::new(s, &pa[4], &pa[6], &pass.h2);
            let other = head.handle();
            let half = move |critic: &Critic, p: &CriticPass, rows: &[i64], head: &HeadRows| {
                let da = critic.action_gradient_cpu(p, rows, c_q as f32, obs_dim as usize);
                // SAFETY: the two lanes' rows are a partition of the batch ([`ClippedQ`]), and
                // nothing reads the rows until the join.
                unsafe { head.fill(rows, &da, c_pi as f32) }
            };
            join(self.lane.as_ref(), || half(&self.critics[0], &p0, &rows0, &head), move || half(&critic, &p1, &rows1, &other));
            return head.into_tensors();
        }
        let (da0, (da1, rows1)) =
            join(self.lane.as_ref(), || self.critics[0].action_gradient(&p0, &rows0, c_q, obs_dim), move || (critic.action_gradient(&p1, &rows1, c_q, obs_dim), rows1));
        let da = scatter_rows(&s.a, [(&rows0, &da0), (&rows1, &da1)]);
        let (du, dlog_std) = s.backward(&da, c_pi);
        // dx = dz W through both heads (one product).
        let dz2 = relu_backward(Tensor::cat(&[&du, &dlog_std], 1).mm(&Tensor::cat(&[&pa[4], &pa[6]], 0)), &pass.h2);
        (du, dlog_std, dz2)
    }

    /// [`direction_and_gradient`] of this actor's individual part.
    fn direction_with_gradient(&self, best: &Tensor) -> (f64, Tensor) {
        direction_and_gradient(&self.individual(), best, self.params.direction, self.params.kappa)
    }

    /// The actor's individual part `phi_RL` (trunk and mean head): a view of its parameters.
    fn individual(&self) -> Tensor {
        self.actor.flat.narrow(0, 0, self.layout.individual_len() as i64)
    }

    /// `D(phi_RL, phi_best)` of Eq. 7/8 (0 when the direction term is off).
    pub fn direction_term(&self, best: &Tensor) -> f64 {
        self.direction_with_gradient(best).0
    }

    /// The gradient of the direction term with respect to the whole actor (Eq. 11/12; zero on
    /// the log-std head, which is not part of an individual).
    pub fn direction_gradient(&self, best: &Tensor) -> Vec<f32> {
        let mut g = to_vec(&self.direction_with_gradient(best).1);
        g.resize(self.layout.actor_len(), 0.0);
        g
    }

    /// Everything needed to continue exactly: parameters, target, optimizer moments, the
    /// sampling stream and the update count.
    pub fn state(&self) -> SacState {
        SacState {
            actor: to_vec(&self.actor.flat),
            critic: self.fused(&self.critic.flat),
            target: self.fused(&self.target.flat),
            log_alpha: self.temperature.log_alpha,
            actor_opt: self.actor_opt.state(),
            critic_opt: AdamState { m: self.fused(&self.critic_opt.m), v: self.fused(&self.critic_opt.v), t: self.critic_opt.t },
            alpha_opt: self.temperature.state(),
            rng: self.rng.clone(),
            updates: self.updates,
        }
    }

    /// A twin-critic tensor's values in the fused order of checkpoints.
    fn fused(&self, t: &Tensor) -> Vec<f32> {
        reorder_critic(&self.layout, &to_vec(t), false)
    }

    /// Restores a [`Sac::state`] into a learner of the same layout.
    pub fn restore(&mut self, s: &SacState) -> anyhow::Result<()> {
        let check = |what: &str, got: usize, want: usize| {
            anyhow::ensure!(got == want, "checkpoint's {what} has {got} values, this network {want}");
            Ok(())
        };
        check("actor", s.actor.len(), self.layout.actor_len())?;
        check("critic", s.critic.len(), critic_len(&self.layout))?;
        check("target critic", s.target.len(), critic_len(&self.layout))?;
        check("critic optimizer's m", s.critic_opt.m.len(), critic_len(&self.layout))?;
        check("critic optimizer's v", s.critic_opt.v.len(), critic_len(&self.layout))?;
        let dev = self.device;
        self.actor.flat.copy_(&Tensor::from_slice(&s.actor).to_device(dev));
        let blocks = |fused: &[f32]| Tensor::from_slice(&reorder_critic(&self.layout, fused, true)).to_device(dev);
        self.critic.flat.copy_(&blocks(&s.critic));
        self.target.flat.copy_(&blocks(&s.target));
        self.actor_opt.restore(&s.actor_opt, dev)?;
        self.critic_opt.restore(&AdamState { m: reorder_critic(&self.layout, &s.critic_opt.m, true), v: reorder_critic(&self.layout, &s.critic_opt.v, true), t: s.critic_opt.t }, dev)?;
        self.temperature.restore(s.log_alpha, &s.alpha_opt)?;
        self.rng = s.rng.clone();
        self.updates = s.updates;
        Ok(())
    }

    /// A constant tensor of an individual (`phi_best`), on the learner's device.
    pub fn constant(&self, individual: &[f32]) -> Tensor {
        Tensor::from_slice(individual).to_device(self.device)
    }
}

/// What the actor's step reports.
struct ActorStep {
    /// The actor loss, direction term included.
    loss: f64,
    /// `E[log pi(a|s)]`, for the temperature's gradient.
    logp_mean: f64,
    /// `D(phi_RL, phi_best)` (0 without `best`).
    direction: f64,
}

/// The learner's torch device for `device` = `"auto"` (CUDA if torch sees a device, else the
/// CPU), `"cpu"` or `"cuda"`, logged with what this libtorch carries; `"cuda"` without a CUDA
/// device is an error that says why.
pub fn select_device(device: &str) -> anyhow::Result<Device> {
    let loaded = if device == "cpu" { Err("not loaded (device = cpu)".to_string()) } else { load_torch_cuda() };
    // torch's hasCUDA is "the CUDA backend is loaded and finds a device".
    let libtorch = match loaded {
        Ok(()) if tch::utils::has_cuda() => format!(
            "torch's CUDA library is loaded (CUDA runtime {}, cuDNN {}), {} device(s) visible",
            cuda_version(tch::utils::version_cudart()),
            tch::utils::version_cudnn(),
            tch::Cuda::device_count()
        ),
        Ok(()) => "torch's CUDA library is loaded, but CUDA finds no device: no NVIDIA driver, or no GPU passed in".to_string(),
        Err(why) => format!("torch's CUDA library libtorch_cuda.so is {why}: a CPU-only libtorch or image (the learner-cuda image has it)"),
    };
    let chosen = match device {
        "cpu" => Device::Cpu,
        "cuda" | "auto" if tch::Cuda::is_available() => Device::Cuda(0),
        "cuda" => anyhow::bail!(
            "device = \"cuda\", but torch sees no CUDA device ({libtorch}): check the NVIDIA driver (nvidia-smi) and, in a \
             container, that the GPU is passed in (docker: deploy/compose/gpu.yml or --gpus all; Kubernetes: nvidia.com/gpu); \
             or train on the CPU with --device cpu (or auto)"
        ),
        "auto" => Device::Cpu,
        other => anyhow::bail!("device = {other:?}; expected \"auto\", \"cpu\" or \"cuda\""),
    };
    tracing::info!("learner device: {} ({device} requested; {libtorch})", if chosen == Device::Cpu { "cpu".to_string() } else { "cuda:0".to_string() });
    Ok(chosen)
}

/// Loads torch's CUDA library, which registers its CUDA backend. The binary links only
/// `libtorch_cpu` (nothing of the CUDA library is called by name, so the linker drops it), which
/// keeps one binary for CPU and CUDA images: CUDA is loaded here, when a device may use it.
fn load_torch_cuda() -> Result<(), String> {
    use std::ffi::{CStr, c_char, c_int, c_void};
    unsafe extern "C" {
        fn dlopen(filename: *const c_char, flags: c_int) -> *mut c_void;
        fn dlerror() -> *const c_char;
    }
    const RTLD_NOW: c_int = 2;
    const RTLD_GLOBAL: c_int = 0x100;
    // SAFETY: dlopen with a NUL-terminated name; the handle is kept for the process's lifetime
    // (torch's backend stays registered); dlerror's message is copied at once.
    unsafe {
        if !dlopen(c"libtorch_cuda.so".as_ptr(), RTLD_NOW | RTLD_GLOBAL).is_null() {
            return Ok(());
        }
        let e = dlerror();
        Err(if e.is_null() { "missing".to_string() } else { format!("missing ({})", CStr::from_ptr(e).to_string_lossy()) })
    }
}

/// `12080` -> `12.8`: CUDA's version numbers as people write them.
fn cuda_version(v: i64) -> String {
    format!("{}.{}", v / 1000, (v % 1000) / 10)
}

/// Makes glibc keep freed blocks for reuse instead of giving them back to the kernel. An update
/// allocates and frees dozens of 0.5 MB tensors; by default glibc maps each one fresh (or trims
/// the heap after it is freed), so every update paid page faults on zero-filled pages: about a
/// tenth of its time on CPU. The cost is that the learner keeps up to `TRIM` of freed heap.
fn keep_freed_heap() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        static ONCE: std::sync::Once = std::sync::Once::new();
        ONCE.call_once(|| {
            // glibc's <malloc.h>.
            const M_TRIM_THRESHOLD: i32 = -1;
            const M_MMAP_THRESHOLD: i32 = -3;
            /// Blocks up to this size come from the heap (glibc's largest allowed value).
            const MMAP: i32 = 32 << 20;
            /// Freed memory at the top of the heap kept before trimming.
            const TRIM: i32 = 512 << 20;
            unsafe extern "C" {
                fn mallopt(param: i32, value: i32) -> i32;
            }
            // SAFETY: mallopt only sets allocator parameters; a refused value (0) changes nothing.
            unsafe {
                mallopt(M_MMAP_THRESHOLD, MMAP);
                mallopt(M_TRIM_THRESHOLD, TRIM);
            }
        });
    }
}

/// Values `[start, end)` of a contiguous f32 CPU tensor as a mutable slice.
///
/// # Safety
/// The caller holds no other reference to these values of the tensor's storage while the slice
/// lives.
unsafe fn cpu_f32(t: &Tensor, start: usize, end: usize) -> &mut [f32] {
    assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(), "a contiguous f32 CPU tensor");
    assert!(start <= end && end <= t.numel(), "values {start}..{end} of a tensor of {}", t.numel());
    if start == end {
        // An empty tensor may have no storage at all (a null `data_ptr`).
        return &mut [];
    }
    // SAFETY: `data_ptr` points at `numel` f32 values (checked above) that live as long as `t`.
    unsafe { std::slice::from_raw_parts_mut((t.data_ptr() as *mut f32).add(start), end - start) }
}

fn to_vec(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(&t.detach().to_device(Device::Cpu).view([-1])).expect("f32 tensor")
}

/// The SAC learner's state (see [`Sac::state`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SacState {
    pub actor: Vec<f32>,
    pub critic: Vec<f32>,
    pub target: Vec<f32>,
    pub log_alpha: f32,
    pub actor_opt: AdamState,
    pub critic_opt: AdamState,
    pub alpha_opt: AdamState,
    pub rng: NoiseRng,
    pub updates: u64,
}

/// Moments and step count of a [`FlatAdam`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamState {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub t: u64,
}

/// PyTorch's Adam (betas 0.9, 0.999, eps 1e-8, no weight decay) over one flat parameter tensor,
/// with its state in the open so that checkpoints hold it.
struct FlatAdam {
    lr: f64,
    m: Tensor,
    v: Tensor,
    t: u64,
}

impl FlatAdam {
    const BETA1: f64 = 0.9;
    const BETA2: f64 = 0.999;
    const EPS: f64 = 1e-8;

    fn new(param: &Tensor, lr: f64) -> Self {
        FlatAdam { lr, m: param.detach().zeros_like(), v: param.detach().zeros_like(), t: 0 }
    }

    /// Counts a step and returns it: its bias corrections.
    fn next_step(&mut self) -> AdamStep {
        self.t += 1;
        AdamStep::nth(self.lr, self.t)
    }

    /// One Adam step of the whole of `param` with the flat gradient `g`; on the CPU with a
    /// `lane`, its two halves on two threads.
    fn step(&mut self, param: &Tensor, g: &Tensor, lane: Option<&Lane>) {
        let step = self.next_step();
        let n = param.numel() as i64;
        let part = |start: i64, len: i64| [param, &self.m, &self.v, g].map(|t| t.narrow(0, start, len));
        let Some(lane) = lane else {
            // SAFETY: nothing else touches these tensors while this thread steps them.
            return unsafe { step.apply(&part(0, n), None) };
        };
        let (first, second) = (part(0, n / 2), part(n / 2, n - n / 2));
        // SAFETY: each side steps its own half of the values, and nothing else touches them
        // until the join.
        join(Some(lane), || unsafe { step.apply(&first, None) }, move || unsafe { step.apply(&second, None) });
    }

    fn state(&self) -> AdamState {
        AdamState { m: to_vec(&self.m), v: to_vec(&self.v), t: self.t }
    }

    fn restore(&mut self, s: &AdamState, device: Device) -> anyhow::Result<()> {
        let n = self.m.numel();
        anyhow::ensure!(s.m.len() == n && s.v.len() == n, "checkpoint's optimizer state has {} values, the network {n}", s.m.len());
        self.m.copy_(&Tensor::from_slice(&s.m).to_device(device));
        self.v.copy_(&Tensor::from_slice(&s.v).to_device(device));
        self.t = s.t;
        Ok(())
    }
}


/// The temperature's parameter `log_alpha` and its Adam state, on the host: one value, whose step
/// by tensors would cost their dispatch (and, on CUDA, a wait for the device) on every update.
/// The step is [`FlatAdam`]'s arithmetic on that value ([`adam_values`]).
struct Temperature {
    log_alpha: f32,
    m: f32,
    v: f32,
    t: u64,
    lr: f64,
}

impl Temperature {
    /// One Adam step of `log_alpha` with gradient `g`.
    fn step(&mut self, g: f32) {
        self.t += 1;
        let one = std::slice::from_mut;
        adam_values(AdamStep::nth(self.lr, self.t).values(), one(&mut self.log_alpha), one(&mut self.m), one(&mut self.v), &[g], None);
    }

    fn state(&self) -> AdamState {
        AdamState { m: vec![self.m], v: vec![self.v], t: self.t }
    }

    /// `log_alpha` and its optimizer's state from a checkpoint, or an error if that state is not
    /// one value's.
    fn restore(&mut self, log_alpha: f32, s: &AdamState) -> anyhow::Result<()> {
        anyhow::ensure!(s.m.len() == 1 && s.v.len() == 1, "checkpoint's temperature optimizer has {} values, the temperature 1", s.m.len());
        (self.log_alpha, self.m, self.v, self.t) = (log_alpha, s.m[0], s.v[0], s.t);
        Ok(())
    }
}

/// One Adam step (betas 0.9, 0.999, eps 1e-8) of a [`FlatAdam`], counted: `step = lr / (1 -
/// b1^t)` and `sqrt_bc2 = sqrt(1 - b2^t)`, to apply to its values whole or in parts.
#[derive(Clone, Copy)]
struct AdamStep {
    step: f64,
    sqrt_bc2: f64,
}

impl AdamStep {
    /// Step `t` (from 1) at learning rate `lr`.
    fn nth(lr: f64, t: u64) -> Self {
        let bc1 = 1.0 - FlatAdam::BETA1.powi(t as i32);
        let bc2 = 1.0 - FlatAdam::BETA2.powi(t as i32);
        AdamStep { step: lr / bc1, sqrt_bc2: bc2.sqrt() }
    }

    /// The constants of [`adam_values`] for this step, in f32.
    fn values(self) -> [f32; 5] {
        let (b1, b2) = ((1.0 - FlatAdam::BETA1) as f32, (1.0 - FlatAdam::BETA2) as f32);
        [b1, b2, self.step as f32, (1.0 / self.sqrt_bc2) as f32, FlatAdam::EPS as f32]
    }

    /// The step on `[param, m, v, g]` (parameters, moments, gradient: views of one length): `m =
    /// b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2; param -= step * m / (sqrt(v) / sqrt_bc2 +
    /// eps)`; then, with `polyak = Some((target, tau))`, `target += tau (param - target)` on the
    /// target's same values. On the CPU in one pass, elementwise in f32 (so any split of the
    /// values gives the same bits); elsewhere in torch operations.
    ///
    /// # Safety
    /// On the CPU, no other thread reads or writes these values of `param`, `m`, `v` or `target`,
    /// or writes those of `g`, while it runs.
    unsafe fn apply(self, tensors: &[Tensor; 4], polyak: Option<(&Tensor, f64)>) {
        if tensors[0].device() == Device::Cpu {
            // SAFETY: passed on from the caller.
            unsafe { self.apply_cpu(tensors, polyak) }
        } else {
            self.apply_torch(tensors, polyak)
        }
    }

    /// [`AdamStep::apply`] in one pass over the values, instead of eight passes of torch operations.
    ///
    /// # Safety
    /// As [`AdamStep::apply`].
    unsafe fn apply_cpu(self, [p, m, v, g]: &[Tensor; 4], polyak: Option<(&Tensor, f64)>) {
        let n = p.numel();
        assert!(g.numel() == n && m.numel() == n && v.numel() == n, "a gradient and moments of the parameters' size");
        // SAFETY: contiguous f32 CPU tensors of `n` values (checked in `cpu_f32`), distinct
        // storage each, that no other thread touches meanwhile (the caller's promise); `g` is
        // only read.
        let (p, m, v, g) = unsafe { (cpu_f32(p, 0, n), cpu_f32(m, 0, n), cpu_f32(v, 0, n), &*cpu_f32(g, 0, n)) };
        let target = polyak.map(|(target, tau)| {
            assert_eq!(target.numel(), n, "a target of the parameters' size");
            // SAFETY: as above, for the target's values.
            (unsafe { cpu_f32(target, 0, n) }, tau as f32)
        });
        let c = self.values();
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: this CPU has AVX2.
            return unsafe { adam_values_avx2(c, p, m, v, g, target) };
        }
        adam_values(c, p, m, v, g, target)
    }

    /// [`AdamStep::apply`] in torch operations (any device).
    fn apply_torch(self, [p, m, v, g]: &[Tensor; 4], polyak: Option<(&Tensor, f64)>) {
        // In place, two temporaries: m, v as lerps towards g, g^2; then
        // p += m / d with d = -(sqrt(v) / sqrt(bc2) + eps) / step.
        let _ = m.shallow_clone().lerp_(g, 1.0 - FlatAdam::BETA1);
        let _ = v.shallow_clone().lerp_(&g.square(), 1.0 - FlatAdam::BETA2);
        let mut d = v.sqrt();
        let _ = d.g_div_scalar_(self.sqrt_bc2).g_add_scalar_(FlatAdam::EPS).g_mul_scalar_(-1.0 / self.step);
        let _ = p.shallow_clone().addcdiv_(m, &d);
        if let Some((target, tau)) = polyak {
            let _ = target.shallow_clone().lerp_(p, tau);
        }
    }
}


/// The CPU Adam step's arithmetic, elementwise ([`AdamStep::apply`], `c = [1 - b1, 1 - b2, step,
/// 1 / sqrt_bc2, eps]`), then the Polyak update of `target` by `tau`. Written once, compiled for
/// the baseline vector unit and for AVX2 ([`adam_values_avx2`]): the same operations in the same
/// order (no fused multiply-add), so the same bits.
#[inline(always)]
fn adam_values(c: [f32; 5], p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], target: Option<(&mut [f32], f32)>) {
    let [b1, b2, step, inv_sqrt_bc2, eps] = c;
    for (((p, m), v), &g) in p.iter_mut().zip(m.iter_mut()).zip(v.iter_mut()).zip(g) {
        *m += b1 * (g - *m);
        *v += b2 * (g * g - *v);
        *p -= step * *m / (v.sqrt() * inv_sqrt_bc2 + eps);
    }
    if let Some((target, tau)) = target {
        target.iter_mut().zip(p.iter()).for_each(|(t, &p)| *t += tau * (p - *t));
    }
}

/// [`adam_values`] in AVX2's 8-wide vectors: about twice as fast as the baseline's 4-wide.
///
/// # Safety
/// The CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_values_avx2(c: [f32; 5], p: &mut [f32], m: &mut [f32], v: &mut [f32], g: &[f32], target: Option<(&mut [f32], f32)>) {
    adam_values(c, p, m, v, g, target)
}


#[cfg(test)]
mod tests {
    use super::*;
    use tch::Reduction;

    /// The one-pass CPU Adam is torch's Adam: the same moments, parameters and Polyak-updated
    /// target as the torch-operation step over several steps (to f32 rounding, which torch's
    /// fused multiply-adds do their own way: within 1e-5 of each tensor's largest value); and the
    /// temperature's step on the host is the one-pass step, bit for bit.
    #[test]
    fn the_one_pass_cpu_adam_is_the_torch_operation_adam() {
        let mut rng = NoiseRng::new(3);
        let values: Vec<f32> = (0..700).map(|_| rng.standard_normal() as f32).collect();
        let (a, b) = (Tensor::from_slice(&values), Tensor::from_slice(&values));
        let (ta, tb) = (a.zeros_like(), b.zeros_like());
        let (mut fused, mut reference) = (FlatAdam::new(&a, 3e-4), FlatAdam::new(&b, 3e-4));
        let mut temperature = Temperature { log_alpha: values[0], m: 0.0, v: 0.0, t: 0, lr: 3e-4 };
        for _ in 0..6 {
            let g: Vec<f32> = (0..700).map(|_| rng.standard_normal() as f32).collect();
            temperature.step(g[0]);
            let g = Tensor::from_slice(&g);
            let tensors = |p: &Tensor, opt: &FlatAdam| [p, &opt.m, &opt.v, &g].map(Tensor::shallow_clone);
            let (x, y) = (tensors(&a, &fused), tensors(&b, &reference));
            // SAFETY: one thread, and no other reference to these tensors' values.
            unsafe { fused.next_step().apply_cpu(&x, Some((&ta, 0.05))) };
            reference.next_step().apply_torch(&y, Some((&tb, 0.05)));
        }
        for (what, x, y) in [("parameters", &a, &b), ("m", &fused.m, &reference.m), ("v", &fused.v, &reference.v), ("target", &ta, &tb)] {
            let (x, y) = (to_vec(x), to_vec(y));
            let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
            for (i, (p, q)) in x.iter().zip(&y).enumerate() {
                assert!((p - q).abs() <= 1e-5 * scale, "{what}[{i}]: {p} vs {q}");
            }
        }
        assert!(to_vec(&a) != values, "the parameters moved");
        // The temperature's host step is the one-pass step of its first value, bit for bit.
        let first = |t: &Tensor| to_vec(t)[0].to_bits();
        let host = [temperature.log_alpha, temperature.m, temperature.v].map(f32::to_bits);
        assert_eq!(host, [first(&a), first(&fused.m), first(&fused.v)], "the temperature's step");
        assert_eq!(temperature.t, fused.t);
    }

    /// Copies of a network's tensors as autograd leaves.
    fn leaves(p: &Params) -> Vec<Tensor> {
        p.views.iter().map(|v| v.copy().set_requires_grad(true)).collect()
    }

    fn flat_gradient(loss: &Tensor, leaves: &[Tensor]) -> Vec<f32> {
        Tensor::run_backward(&[loss], leaves, false, false).iter().flat_map(|g| to_vec(g)).collect()
    }

    /// Each of `got`'s tensors (split like `views`) within 1e-4 of the largest value of `want`'s.
    fn assert_close(what: &str, got: &Tensor, want: &[f32], views: &[Tensor]) {
        let got = to_vec(got);
        let mut off = 0;
        for (k, v) in views.iter().enumerate() {
            let (g, w) = (&got[off..off + v.numel()], &want[off..off + v.numel()]);
            let scale = w.iter().fold(0f32, |m, x| m.max(x.abs()));
            for (i, (a, b)) in g.iter().zip(w).enumerate() {
                assert!((a - b).abs() <= 1e-4 * scale + 1e-7, "{what} tensor {k} [{i}]: {a} by hand vs {b} by autograd (scale {scale})");
            }
            off += v.numel();
        }
    }

    /// Both critics' `Q(s, a)` as `[2, B]`, from the twin views `p` (autograd leaves or not).
    fn twin_q(p: &[Tensor], obs: &Tensor, act: &Tensor) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        Tensor::stack(&[Critic::new(p, &[], 0).forward(&x).0, Critic::new(p, &[], 1).forward(&x).0], 0)
    }

    /// A tensor of `shape` with standard normal values from `rng`.
    fn normal(rng: &mut NoiseRng, shape: &[i64]) -> Tensor {
        let n: i64 = shape.iter().product();
        Tensor::from_slice(&(0..n).map(|_| rng.standard_normal() as f32).collect::<Vec<_>>()).view(shape)
    }

    /// A minibatch of `rows` random transitions, some terminal.
    fn random_batch(layout: &PolicyLayout, rows: i64, rng: &mut NoiseRng) -> Batch {
        let mut normal = |shape: &[i64]| normal(rng, shape);
        let (o, a) = (layout.obs_dim as i64, layout.act_dim as i64);
        Batch {
            obs: normal(&[rows, o]),
            act: normal(&[rows, a]).tanh(),
            reward: normal(&[rows]),
            next_obs: normal(&[rows, o]),
            terminated: Tensor::from_slice(&(0..rows).map(|i| (i % 7 == 3) as i32 as f32).collect::<Vec<_>>()),
        }
    }

    /// The update gives the same bits on one lane as on two: each lane's work is the same
    /// single-threaded torch operations either way.
    #[test]
    fn one_lane_and_two_give_the_same_bits() {
        let layout = PolicyLayout { obs_dim: 7, act_dim: 2, hidden: [48, 40] };
        let params = SacParams { lr: 1e-3, gamma: 0.99, tau: 0.01, direction: Direction::L2, kappa: 0.1 };
        let mut rng = NoiseRng::new(9);
        let batches: Vec<Batch> = (0..4).map(|_| random_batch(&layout, 64, &mut rng)).collect();
        let mut runs = [1, 2].map(|lanes| {
            let mut sac = Sac::new(layout, params, Device::Cpu, 3).unwrap();
            sac.set_lanes(lanes);
            sac
        });
        let best = runs[0].constant(&vec![0.01; layout.individual_len()]);
        for b in &batches {
            let [one, two] = &mut runs;
            let (s1, s2) = (one.update(b, Some(&best)), two.update(b, Some(&best)));
            assert_eq!(format!("{s1:?}"), format!("{s2:?}"));
        }
        assert_eq!(runs[0].state(), runs[1].state(), "one lane and two differ");
        assert_ne!(runs[0].actor_blob(), Sac::new(layout, params, Device::Cpu, 3).unwrap().actor_blob(), "the actor moved");
    }

    /// The hand-written gradients of the critic, actor (with each direction term) and temperature
    /// losses are autograd's through the same forward passes, on a network with unequal widths,
    /// a batch with terminal states, and an actor whose log-std is clamped in one action dimension.
    #[test]
    fn the_hand_written_gradients_are_autograds() {
        let layout = PolicyLayout { obs_dim: 5, act_dim: 3, hidden: [32, 24] };
        let rows = 40i64;
        let mut rng = NoiseRng::new(7);
        let batch = random_batch(&layout, rows, &mut rng);
        let (eps_next, eps) = (normal(&mut rng, &[rows, 3]), normal(&mut rng, &[rows, 3]));
        for (direction, kappa) in [(Direction::None, 0.0), (Direction::L1, 0.02), (Direction::L2, 0.3)] {
            let params = SacParams { lr: 1e-2, gamma: 0.99, tau: 0.05, direction, kappa };
            let mut sac = Sac::new(layout, params, Device::Cpu, 5).unwrap();
            // Move every network off its initialisation (target != critic, alpha != 1).
            let best = sac.constant(&sac.actor_blob()[..layout.individual_len()].iter().map(|v| v + 0.01).collect::<Vec<_>>());
            for _ in 0..5 {
                sac.update(&batch, Some(&best));
            }
            // log_std of the first action dimension above its clamp for every state.
            let _ = sac.actor.views[7].narrow(0, 0, 1).fill_(LOG_STD_MAX as f64 + 40.0);
            let alpha = sac.alpha();

            let next = Sac::actor_pass(&sac.actor.views, &batch.next_obs);
            let next = Squashed::new(&next.mean, &next.log_std, &eps_next);
            let q_next = twin_q(&sac.target.views, &batch.next_obs, &next.a).min_dim(0, false).0;
            let y = &batch.reward + (1.0 - &batch.terminated) * 0.99 * (q_next - &next.logp * alpha);
            // The critics and the target before the critics' step.
            let (critic, target) = (leaves(&sac.critic), sac.target.flat.copy());
            let now = Sac::actor_pass(&sac.actor.views, &batch.obs);
            let sample = Squashed::new(&now.mean, &now.log_std, &eps);
            let step = sac.critic_opt.next_step();
            let (critic_loss, at_pi) = sac.critic_step(&batch, &sac.target_value(&batch, alpha, &next), &sample.a, step);
            let q = twin_q(&critic, &batch.obs, &batch.act);
            let loss = (q.get(0).mse_loss(&y, Reduction::Mean) + q.get(1).mse_loss(&y, Reduction::Mean)) * 0.5;
            assert!((critic_loss - loss.double_value(&[])).abs() <= 1e-5 * critic_loss.abs(), "critic loss {critic_loss} vs {}", loss.double_value(&[]));
            assert_close("critic", &sac.critic.grad, &flat_gradient(&loss, &critic), &sac.critic.views);
            // The Polyak update, on the stepped critics: target <- target + tau (critic - target).
            let polyak = &target + (&sac.critic.flat - &target) * 0.05;
            assert_close("target", &sac.target.flat, &to_vec(&polyak), &sac.target.views);
            assert!(to_vec(&sac.target.flat) != to_vec(&target), "the target moved");

            let step = sac.actor_gradient(&batch, alpha, &now, &sample, at_pi, (direction != Direction::None).then_some(&best));
            let actor = leaves(&sac.actor);
            let pass = Sac::actor_pass(&actor, &batch.obs);
            let Squashed { a, logp, .. } = Squashed::new(&pass.mean, &pass.log_std, &eps);
            let mut loss = (&logp * alpha - twin_q(&sac.critic.views, &batch.obs, &a).min_dim(0, false).0).mean(Kind::Float);
            let individual: Vec<Tensor> = actor[..6].iter().map(|t| t.view([-1])).collect();
            let diff = Tensor::cat(&individual, 0) - &best;
            match direction {
                Direction::L1 => loss = loss + diff.abs().sum(Kind::Float) * kappa,
                Direction::L2 => loss = loss + diff.norm() * kappa,
                Direction::None => {}
            }
            let close = |x: f64, y: f64| (x - y).abs() <= 1e-5 * y.abs().max(1.0);
            assert!(close(step.loss, loss.double_value(&[])), "actor loss {} vs {}", step.loss, loss.double_value(&[]));
            let want = flat_gradient(&loss, &actor);
            assert_close("actor", &sac.actor.grad, &want, &sac.actor.views);
            let clamped = layout.actor_len() - layout.act_dim;
            assert_eq!(want[clamped], 0.0, "the clamped log-std has no gradient");

            // The temperature: d/dlog_alpha of -log_alpha (log pi + target entropy).
            let log_alpha = Tensor::from_slice(&[sac.temperature.log_alpha]).set_requires_grad(true);
            let alpha_loss = -(&log_alpha * (logp.detach() + sac.target_entropy)).mean(Kind::Float);
            let want = flat_gradient(&alpha_loss, &[log_alpha])[0] as f64;
            assert!(close(-(step.logp_mean + sac.target_entropy), want), "alpha gradient {} vs {want}", -(step.logp_mean + sac.target_entropy));
        }
    }

    /// Checkpoints keep the twin critic in its fused order: critic `j` of a checkpoint's
    /// `[2, in, out]` weights and `[2, 1, out]` biases is the learner's critic `j`, for the
    /// critic, the target and the critic's Adam moments; and a restored learner continues bit
    /// for bit.
    #[test]
    fn the_checkpoint_keeps_the_fused_critic_order() {
        let layout = PolicyLayout { obs_dim: 4, act_dim: 2, hidden: [12, 10] };
        let params = SacParams { lr: 1e-3, gamma: 0.99, tau: 0.1, direction: Direction::None, kappa: 0.0 };
        let mut rng = NoiseRng::new(11);
        let batches: Vec<Batch> = (0..3).map(|_| random_batch(&layout, 16, &mut rng)).collect();
        let mut sac = Sac::new(layout, params, Device::Cpu, 2).unwrap();
        sac.update(&batches[0], None);
        let state = sac.state();
        let x = Tensor::cat(&[&batches[1].obs, &batches[1].act], 1);
        let fused_shapes: Vec<Vec<i64>> = critic_layers(&layout).iter().flat_map(|&(i, o)| [vec![2, i as i64, o as i64], vec![2, 1, o as i64]]).collect();
        for (what, fused, ours) in [("critic", &state.critic, &sac.critic.flat), ("target", &state.target, &sac.target.flat), ("critic's m", &state.critic_opt.m, &sac.critic_opt.m)] {
            let views = split(&Tensor::from_slice(fused), &fused_shapes);
            let mine = split(ours, &sac.critic.views.iter().map(Tensor::size).collect::<Vec<_>>());
            for j in 0..2i64 {
                let checkpoint = Critic { p: views.iter().map(|t| t.get(j)).collect(), g: Vec::new() };
                let learner = Critic::new(&mine, &[], j as usize);
                assert_eq!(to_vec(&checkpoint.forward(&x).0), to_vec(&learner.forward(&x).0), "{what} {j}");
            }
        }
        let mut resumed = Sac::new(layout, params, Device::Cpu, 99).unwrap();
        resumed.restore(&state).unwrap();
        assert_eq!(resumed.state(), state);
        for b in &batches[1..] {
            assert_eq!(format!("{:?}", sac.update(b, None)), format!("{:?}", resumed.update(b, None)));
        }
        assert_eq!(resumed.state(), sac.state(), "the restored learner went its own way");
    }

    /// The one-pass CPU loops are their torch operations (to f32 rounding): the squashed sample
    /// (clamped log-stds on both sides, `u` near 0 and large), its backward and the clipped-Q
    /// loss with its gradient (ties included).
    #[test]
    fn the_cpu_loops_are_the_torch_operations() {
        let mut rng = NoiseRng::new(4);
        let (rows, dims) = (64, 5);
        let mean = normal(&mut rng, &[rows, dims]) * 3.0;
        let _ = mean.narrow(0, 0, 1).fill_(1e-4);
        let log_std = normal(&mut rng, &[rows, dims]) * 12.0;
        let eps = normal(&mut rng, &[rows, dims]);
        let (cpu, torch) = (Squashed::new_cpu(&mean, &log_std, &eps), Squashed::new_torch(&mean, &log_std, &eps));
        let close = |what: &str, x: &Tensor, y: &Tensor| {
            let (x, y) = (to_vec(x), to_vec(y));
            for (i, (p, q)) in x.iter().zip(&y).enumerate() {
                assert!((p - q).abs() <= 2e-6 * q.abs().max(1.0), "{what}[{i}]: {p} by the loop vs {q} by torch");
            }
        };
        for (what, x, y) in [("a", &cpu.a, &torch.a), ("logp", &cpu.logp, &torch.logp), ("noise", &cpu.noise, &torch.noise), ("inside", &cpu.inside, &torch.inside)] {
            close(what, x, y);
        }
        let inside = to_vec(&cpu.inside);
        assert!(inside.contains(&0.0) && inside.contains(&1.0), "some log-stds clamped, some not");
        // The backward from dL/da to fc2's output, row by row as the lanes take it (two parts
        // of the batch, a width with a tail past the last sixteen), is torch's row scatter,
        // squash backward, heads' product and ReLU mask.
        let width = 24;
        let (h2, w_mean, w_log_std) = (normal(&mut rng, &[rows, width]), normal(&mut rng, &[dims, width]), normal(&mut rng, &[dims, width]));
        let da = normal(&mut rng, &[rows, dims]);
        let parts: [Vec<i64>; 2] = [(0..rows).filter(|r| r % 3 == 1).collect(), (0..rows).filter(|r| r % 3 != 1).collect()];
        let head = HeadRows::new(&cpu, &w_mean, &w_log_std, &h2);
        for part in &parts {
            // SAFETY: one thread; the parts are disjoint.
            unsafe { head.fill(part, &da.index_select(0, &Tensor::from_slice(part)), 0.01) };
        }
        let (du, dls, dz2) = head.into_tensors();
        let [v0, v1] = parts.each_ref().map(|p| da.index_select(0, &Tensor::from_slice(p)));
        let da_torch = scatter_rows(&da, [(&parts[0], &v0), (&parts[1], &v1)]);
        let (du_t, dls_t) = cpu.backward(&da_torch, 0.01);
        close("du", &du, &du_t);
        close("dlog_std", &dls, &dls_t);
        let dz2_t = h2.threshold_backward(&Tensor::cat(&[&du_t, &dls_t], 1).mm(&Tensor::cat(&[&w_mean, &w_log_std], 0)), 0.0);
        for (i, (p, q)) in to_vec(&dz2).iter().zip(to_vec(&dz2_t)).enumerate() {
            // Sums of 2|A| products, each by its own order.
            assert!((p - q).abs() <= 1e-5 * q.abs().max(1.0), "dz2[{i}]: {p} by the loop vs {q} by torch");
        }
        assert!(to_vec(&dz2).contains(&0.0) && to_vec(&h2).iter().any(|&h| h > 0.0), "the mask both passes and stops");
        let (q0, q1) = (normal(&mut rng, &[rows]), normal(&mut rng, &[rows]));
        let _ = q1.narrow(0, 0, 3).copy_(&q0.narrow(0, 0, 3));
        let (loop_q, torch_q) = (ClippedQ::new(&q0, &q1, &cpu.logp, 0.2), ClippedQ::new(&q0.copy().set_requires_grad(true), &q1, &cpu.logp, 0.2));
        assert!((loop_q.loss - torch_q.loss).abs() <= 1e-5 * torch_q.loss.abs().max(1.0), "loss {} vs {}", loop_q.loss, torch_q.loss);
        assert!((loop_q.logp_mean - torch_q.logp_mean).abs() <= 1e-5 * torch_q.logp_mean.abs().max(1.0));
        let (loop_rows, torch_rows) = (loop_q.rows.clone(), torch_q.rows.clone());
        assert_eq!(loop_rows, torch_rows, "the minimum critic's rows");
        assert!(loop_rows[0].starts_with(&[0, 1, 2]), "a tie goes to the first critic");
        let mut all = [loop_rows[0].clone(), loop_rows[1].clone()].concat();
        all.sort();
        assert_eq!(all, (0..rows).collect::<Vec<i64>>(), "the rows are a partition of the batch");
        // The critics' target, with terminal rows and a NaN in each critic.
        let layout = PolicyLayout { obs_dim: 3, act_dim: dims as usize, hidden: [8, 8] };
        let batch = random_batch(&layout, rows, &mut rng);
        let _ = q0.narrow(0, 5, 1).fill_(f64::NAN);
        let _ = q1.narrow(0, 6, 1).fill_(f64::NAN);
        let y = to_vec(&soft_target(&batch, [&q0, &q1], &cpu.logp, 0.99, 0.2));
        assert_loop_is_torch("y", &y, &to_vec(&soft_target(&batch, [&q0.copy().set_requires_grad(true), &q1], &cpu.logp, 0.99, 0.2).detach()));
        assert!(y[5].is_nan() && y[6].is_nan(), "a NaN in either critic gives a NaN target");
    }

    /// `got` (by a CPU loop) is `want` (by torch operations) to f32 rounding, NaN where it is NaN.
    fn assert_loop_is_torch(what: &str, got: &[f32], want: &[f32]) {
        assert_eq!(got.len(), want.len(), "{what}: as many values");
        for (i, (p, q)) in got.iter().zip(want).enumerate() {
            let same = if q.is_nan() { p.is_nan() } else { (p - q).abs() <= 2e-6 * q.abs().max(1.0) };
            assert!(same, "{what}[{i}]: {p} by the loop vs {q} by torch");
        }
    }

    /// The CPU layer `relu(x w + b)` (torch's product, then bias and ReLU in one loop) is
    /// torch's `addmm` and ReLU, to f32 rounding, with either bias shape, a transposed weight
    /// and a NaN, which stays a NaN.
    #[test]
    fn the_cpu_layer_is_torchs_addmm_and_relu() {
        let mut rng = NoiseRng::new(8);
        let (rows, inputs, outputs) = (9, 7, 19);
        let x = normal(&mut rng, &[rows, inputs]);
        let _ = x.narrow(0, 2, 1).narrow(1, 3, 1).fill_(f64::NAN);
        let w = normal(&mut rng, &[outputs, inputs]);
        for b in [normal(&mut rng, &[outputs]), normal(&mut rng, &[1, outputs])] {
            let got = to_vec(&linear_relu(&x, &w.tr(), &b));
            // A leaf that needs its gradient forces the torch operations.
            let want = to_vec(&linear_relu(&x, &w.tr(), &b.copy().set_requires_grad(true)).detach());
            assert_loop_is_torch("relu(x w + b)", &got, &want);
            assert!(want.contains(&0.0) && want.iter().any(|&v| v > 0.0), "some values clipped, some not");
            assert_eq!(got.iter().filter(|v| v.is_nan()).count(), outputs as usize, "the NaN's row is NaN");
        }
    }

    /// The critic's CPU loops are the torch operations (to f32 rounding): the fit's loss,
    /// `dL/dQ` and `dL/dz2`, and `dQ/da` at a subset of rows, at widths with and without a tail
    /// past whole eights and for no rows at all; and the AVX2 lane sums are the portable ones
    /// bit for bit.
    #[test]
    fn the_cpu_critic_loops_are_the_torch_operations() {
        let mut rng = NoiseRng::new(21);
        for (hidden, acts) in [([32, 24], 3), ([20, 13], 5), ([16, 8], 1)] {
            let layout = PolicyLayout { obs_dim: 4, act_dim: acts, hidden };
            let mut sac = Sac::new(layout, SacParams { lr: 1e-3, gamma: 0.99, tau: 0.1, direction: Direction::None, kappa: 0.0 }, Device::Cpu, 8).unwrap();
            sac.update(&random_batch(&layout, 30, &mut rng), None);
            let x = normal(&mut rng, &[30, (4 + acts) as i64]);
            let (q, pass) = sac.critics[1].forward(&x);
            let y = normal(&mut rng, &[30]);
            let (cpu, torch) = (sac.critics[1].output_grads(&q, &y, &pass), sac.critics[1].output_grads(&q.copy().set_requires_grad(true), &y, &pass));
            assert!((cpu.0 - torch.0).abs() <= 1e-5 * torch.0, "fit loss {} by the loop vs {} by torch", cpu.0, torch.0);
            for (what, c, t) in [("dL/dQ", &cpu.1, &torch.1), ("dL/dz2", &cpu.2, &torch.2)] {
                assert_eq!(c.size(), t.size(), "{what}'s shape");
                assert_eq!(to_vec(c), to_vec(t), "{what}: the same products, the same bits");
            }
            for rows in [vec![0i64, 3, 4, 17, 29], vec![], (0..30).collect()] {
                let cpu = sac.critics[1].action_gradient_cpu(&pass, &rows, -1.0 / 30.0, 4);
                let torch = sac.critics[1].action_gradient_torch(&pass, &rows, -1.0 / 30.0, 4);
                assert_eq!(cpu.size(), [rows.len() as i64, acts as i64]);
                let (cpu, torch) = (to_vec(&cpu), to_vec(&torch));
                for (i, (p, q)) in cpu.iter().zip(&torch).enumerate() {
                    assert!((p - q).abs() <= 1e-5 * q.abs().max(1e-3), "dL/da[{i}] at {hidden:?}: {p} by the loops vs {q} by torch");
                }
            }
        }
        let d: Vec<f32> = (0..64).map(|_| rng.standard_normal() as f32).collect();
        let w: Vec<Vec<f32>> = (0..4).map(|_| (0..64).map(|_| rng.standard_normal() as f32).collect()).collect();
        let w = std::array::from_fn(|j| &w[j][..]);
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            assert_eq!(unsafe { lane_sums_avx2(&d, w) }, lane_sums_portable(&d, w), "AVX2 and portable lane sums differ");
        }
    }

    /// A half the lane has not started is taken back: with the lane held by a long job, `join`
    /// runs both halves here, gives their results, and does not wait for the lane.
    #[test]
    fn a_join_takes_back_a_half_the_lane_has_not_started() {
        let lane = Lane::new();
        let (release, held) = mpsc::channel::<()>();
        let busy: Half = Arc::new(Mutex::new(Some(Box::new(move || {
            let _ = held.recv_timeout(std::time::Duration::from_secs(30));
        }))));
        lane.jobs.send(busy).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        let t0 = std::time::Instant::now();
        let (a, b) = join(Some(&lane), || 2 + 2, || 6 * 7);
        assert_eq!((a, b), (4, 42));
        assert!(t0.elapsed() < std::time::Duration::from_secs(10), "the join waited for the lane");
        release.send(()).unwrap();
        // The lane runs halves again once free.
        assert_eq!(join(Some(&lane), || 1, || 2), (1, 2));
    }
}
