//! SAC's losses and their gradients at the layer they enter (Haarnoja et al. 2018, SAC v2;
//! AESAC Eq. 7-12), each on the CPU by a one-pass kernel ([`super::kernels`]) and elsewhere by
//! torch operations, its readable twin:
//! - the squashed Gaussian policy: `a = tanh(mean + std eps)` and `log pi(a|s)` ([`Squashed`]),
//!   and its backward to the heads' outputs and fc2's ([`HeadGradients`]);
//! - the clipped double Q of the actor loss, `E[alpha log pi - min_j Q_j]` ([`ClippedQ`]);
//! - the soft target `y = r + gamma (1 - d) (min_j Q'_j(s', a') - alpha log pi(a'|s'))`
//!   ([`soft_target`]);
//! - the policy direction `D = kappa ||phi_RL - phi_best||_p` and its gradient, Eq. 7/8 and
//!   Eq. 11/12 ([`direction_and_gradient`]).

use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN};
use tch::{Device, Kind, Tensor};

use super::kernels::{self, Fresh, RowPartition, SideRows, on_cpu};
use super::{Direction, Minibatch};

/// A reparameterised tanh-Gaussian sample and what its gradient needs.
pub struct Squashed {
    /// `a = tanh(u)`, `u = mean + std * eps`.
    pub a: Tensor,
    /// `log pi(a|s)`, `[B]`.
    pub logp: Tensor,
    /// `std * eps = du / d log_std`.
    pub noise: Tensor,
    /// 1 where the raw `log_std` lies inside its clamp (where the clamp passes the gradient).
    pub inside: Tensor,
    /// `(1 - a^2) / (1 - a^2 + squash_epsilon)`: the share of `d log|det|/du = -2a` that the
    /// epsilon form keeps (exactly 1 at `squash_epsilon = 0`).
    pub keep: Tensor,
}

impl Squashed {
    /// `a = tanh(mean + std * eps)` with `log_std` clamped to `[LOG_STD_MIN, LOG_STD_MAX]`, and
    /// `log pi(a|s)` by the change of variables: with `squash_epsilon = 0` the exact
    /// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`, else `log(1 - tanh(u)^2 +
    /// squash_epsilon)`, the form of the original SAC code and SB3 (1e-6), which stops charging
    /// for saturation past `1 - a^2 ~ squash_epsilon`. On the CPU outside autograd in one pass over
    /// `[B, |A|]` ([`kernels::squash`]), else in torch operations ([`Squashed::new_torch`]).
    pub fn new(mean: &Tensor, log_std: &Tensor, eps: &Tensor, squash_epsilon: f32) -> Self {
        if on_cpu(&[mean, log_std, eps]) {
            Self::new_cpu(mean, log_std, eps, squash_epsilon)
        } else {
            Self::new_torch(mean, log_std, eps, squash_epsilon)
        }
    }

    /// [`Squashed::new`] by [`kernels::squash`]: at `[256, 6]` its twenty torch operations cost
    /// their dispatch, not their arithmetic.
    pub fn new_cpu(mean: &Tensor, log_std: &Tensor, eps: &Tensor, squash_epsilon: f32) -> Self {
        let (rows, dims) = mean.size2().expect("a [B, |A|] mean");
        let [mut a, mut noise, mut inside, mut keep] = [(); 4].map(|_| Fresh::new(&[rows, dims]));
        let mut logp = Fresh::new(&[rows]);
        // SAFETY: kernels' rule 1: the actor's outputs and the noise of this update, which
        // nobody writes.
        let inputs = unsafe { [kernels::values(mean), kernels::values(log_std), kernels::values(eps)] };
        kernels::squash(
            dims as usize,
            inputs,
            squash_epsilon,
            [a.values_mut(), noise.values_mut(), inside.values_mut(), keep.values_mut()],
            logp.values_mut(),
        );
        Squashed {
            a: a.into_tensor(),
            logp: logp.into_tensor(),
            noise: noise.into_tensor(),
            inside: inside.into_tensor(),
            keep: keep.into_tensor(),
        }
    }

    /// [`Squashed::new`] in torch operations (any device, autograd too).
    pub fn new_torch(mean: &Tensor, log_std: &Tensor, eps: &Tensor, squash_epsilon: f32) -> Self {
        let clamped = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
        let noise = clamped.exp() * eps;
        let u = mean + &noise;
        let gauss = (eps.square() * -0.5 - &clamped - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
            -1,
            false,
            Kind::Float,
        );
        // log|det d tanh(u)/du| = sum log(1 - tanh(u)^2), per value first.
        let exact = ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2) * -2.0;
        let (log_det, keep) = if squash_epsilon == 0.0 {
            (exact, u.ones_like())
        } else {
            let jacobian = exact.exp();
            let padded = &jacobian + squash_epsilon as f64;
            (padded.log(), jacobian / padded)
        };
        Squashed {
            a: u.tanh(),
            logp: gauss - log_det.sum_dim_intlist(-1, false, Kind::Float),
            noise,
            inside: clamped.eq_tensor(log_std).to_kind(Kind::Float),
            keep,
        }
    }

    /// The actor loss's gradient at the sample's pre-squash `u` and raw `log_std`, from `dL/da`
    /// (through the critics): `dL/du = dL/da (1 - a^2) + c 2a keep` with `c = alpha / B`
    /// (`d log pi/du = 2 tanh(u) keep`: the Gaussian term does not depend on `u` given `eps`), `dL/dmean
    /// = dL/du`, and `dL/dlog_std = (dL/du std eps - c)` where the clamp passes. In torch
    /// operations; on the CPU, [`HeadGradients`] takes it row by row on each thread.
    pub fn backward(&self, da: &Tensor, c: f64) -> (Tensor, Tensor) {
        let du = da * (1.0 - self.a.square()) + &self.a * (2.0 * c) * &self.keep;
        let dlog_std = (&du * &self.noise - c) * &self.inside;
        (du, dlog_std)
    }

    /// Another handle on the same tensors, for another thread.
    pub fn handle(&self) -> Self {
        Squashed {
            a: self.a.shallow_clone(),
            logp: self.logp.shallow_clone(),
            noise: self.noise.shallow_clone(),
            inside: self.inside.shallow_clone(),
            keep: self.keep.shallow_clone(),
        }
    }
}

/// The actor's backward from `dL/da` down to fc2's output on the CPU, for one side of the
/// batch's rows (those of one critic's `dQ/da`), so that each thread goes on from its own
/// critic: per row [`Squashed::backward`], then `dL/dz2 = [dL/dmean, dL/dlog_std] [W_mean;
/// W_log_std] [h2 > 0]` through both heads ([`kernels::head_backward_row`]). It fills its side's
/// rows of `du`, `dlog_std` (`[B, |A|]`) and `dz2` (`[B, H2]`); the other side fills the rest.
pub struct HeadGradients {
    sample: Squashed,
    /// The heads' weights `[|A|, H2]` each, and fc2's output `h2` `[B, H2]`.
    w_mean: Tensor,
    w_log_std: Tensor,
    h2: Tensor,
    du: SideRows,
    dlog_std: SideRows,
    dz2: SideRows,
}

impl HeadGradients {
    /// The two sides' backward of `sample` through the heads `w_mean`, `w_log_std` at fc2's
    /// output `h2`, into new outputs split by `rows`.
    pub fn sides(
        rows: &RowPartition,
        sample: &Squashed,
        w_mean: &Tensor,
        w_log_std: &Tensor,
        h2: &Tensor,
    ) -> [HeadGradients; 2] {
        let (acts, width) = (sample.a.size()[1] as usize, h2.size()[1] as usize);
        let ([du0, du1], [ls0, ls1], [z0, z1]) = (rows.outputs(acts), rows.outputs(acts), rows.outputs(width));
        let side = |du, dlog_std, dz2| HeadGradients {
            sample: sample.handle(),
            w_mean: w_mean.shallow_clone(),
            w_log_std: w_log_std.shallow_clone(),
            h2: h2.shallow_clone(),
            du,
            dlog_std,
            dz2,
        };
        [side(du0, ls0, z0), side(du1, ls1, z1)]
    }

    /// Fills this side's rows from `da` (`[rows, |A|]`, one row per row of the side, in order),
    /// with `c = alpha / B`. The sums over the heads' `2|A|` rows run in one fixed order, so every
    /// row's bits are the same on either thread and any CPU.
    pub fn fill(&mut self, da: &Tensor, c: f32) {
        let (acts, width) = (self.sample.a.size()[1] as usize, self.h2.size()[1] as usize);
        let s = &self.sample;
        // SAFETY: kernels' rule 1: the sample, the heads' weights and fc2's output of this
        // update, which both threads read and neither writes; `da` is this side's own.
        let (da, a, noise, inside, keep, w_mean, w_log_std, h2) = unsafe {
            use kernels::values;
            (
                values(da),
                values(&s.a),
                values(&s.noise),
                values(&s.inside),
                values(&s.keep),
                values(&self.w_mean),
                values(&self.w_log_std),
                values(&self.h2),
            )
        };
        let heads: Vec<&[f32]> = w_mean.chunks_exact(width).chain(w_log_std.chunks_exact(width)).collect();
        let mut g = vec![0f32; 2 * acts];
        for (k, da) in da.chunks_exact(acts).enumerate() {
            let b = self.du.row(k);
            let at = b * acts..(b + 1) * acts;
            let row = [&a[at.clone()], &noise[at.clone()], &inside[at.clone()], &keep[at]];
            kernels::head_backward_row(da, row, c, &heads, &h2[b * width..][..width], &mut g, self.dz2.row_mut(k));
            self.du.row_mut(k).copy_from_slice(&g[..acts]);
            self.dlog_std.row_mut(k).copy_from_slice(&g[acts..]);
        }
    }

    /// `(du, dlog_std, dz2)`, once both sides are filled.
    pub fn reunite([a, b]: [HeadGradients; 2]) -> (Tensor, Tensor, Tensor) {
        (SideRows::reunite(a.du, b.du), SideRows::reunite(a.dlog_std, b.dlog_std), SideRows::reunite(a.dz2, b.dz2))
    }
}

/// The actor loss's SAC part `E[alpha log pi(a|s) - min_j Q_j(s, a)]` at the critics' values
/// `q0, q1` and the sample's `logp` (`[B]` each), with `E[log pi]` and where its gradient flows:
/// `dL/dQ_j` is `-1/B` on the rows where critic `j` is the minimum (the first on a tie) and 0 on
/// the others, so each row's `dQ/da` is taken through its minimum critic alone.
pub struct ClippedQ {
    pub loss: f64,
    pub logp_mean: f64,
    /// Side `j`: the batch rows where critic `j` is the minimum.
    pub rows: RowPartition,
}

impl ClippedQ {
    /// On the CPU outside autograd in one pass over the batch ([`kernels::clipped_q`]), else in
    /// torch operations.
    pub fn new(q0: &Tensor, q1: &Tensor, logp: &Tensor, alpha: f64) -> Self {
        let n = q0.size()[0] as usize;
        if !on_cpu(&[q0, q1, logp]) {
            let second: Vec<u8> =
                Vec::try_from(q0.gt_tensor(q1).to_kind(Kind::Uint8).to_device(Device::Cpu)).expect("a mask");
            return ClippedQ {
                loss: (logp * alpha - q0.minimum(q1)).mean(Kind::Float).double_value(&[]),
                logp_mean: logp.mean(Kind::Float).double_value(&[]),
                rows: RowPartition::by(n, |b| second[b] == 1),
            };
        }
        // SAFETY: kernels' rule 1: the critics' values and the sample of this update, which
        // nobody writes.
        let (q0, q1, logp) = unsafe { (kernels::values(q0), kernels::values(q1), kernels::values(logp)) };
        let (loss, logp_sum, rows) = kernels::clipped_q(q0, q1, logp, alpha);
        ClippedQ { loss: loss / n as f64, logp_mean: logp_sum / n as f64, rows }
    }
}

/// `y = r + gamma (1 - terminated) (min(q0, q1) - alpha logp)` per row, from the target critics'
/// `q` at `(s', a')` and `logp = log pi(a'|s')`: on the CPU in one pass ([`kernels::soft_target`],
/// in f32, torch's order of operations; a NaN in either `q` stays a NaN), else by torch.
pub fn soft_target(batch: &Minibatch, [q0, q1]: [&Tensor; 2], logp: &Tensor, gamma: f64, alpha: f64) -> Tensor {
    let (r, d) = (&batch.reward, &batch.terminated);
    if !on_cpu(&[r, d, q0, q1, logp]) {
        return r + (1.0 - d) * gamma * (q0.minimum(q1) - logp * alpha);
    }
    let mut y = Fresh::new(&[q0.numel() as i64]);
    // SAFETY: kernels' rule 1: the minibatch and this update's values, which nobody writes.
    let rows = unsafe {
        kernels::SoftTargetRows {
            reward: kernels::values(r),
            terminated: kernels::values(d),
            q0: kernels::values(q0),
            q1: kernels::values(q1),
            logp: kernels::values(logp),
        }
    };
    kernels::soft_target(rows, gamma as f32, alpha as f32, y.values_mut());
    y.into_tensor()
}

/// A tensor like `like` (`[B, n]`) whose rows of side `j` are the rows of `values_j`, by torch's
/// `index_copy` (on the CPU, [`HeadGradients`] writes the rows in place).
pub fn scatter_rows(like: &Tensor, rows: &RowPartition, values: [&Tensor; 2]) -> Tensor {
    (0..2).fold(like.zeros_like(), |t, j| {
        t.index_copy(0, &Tensor::from_slice(rows.side(j)).to_device(like.device()), values[j])
    })
}

/// `D(phi_RL, phi_best)` of the actor's individual part `phi_RL`: Eq. 7 (`kappa ||phi_RL -
/// phi_best||_1`) or Eq. 8 (`kappa ||phi_RL - phi_best||_2`), `phi_best` a constant; and its
/// gradient in `phi_RL`, Eq. 11 (`kappa sign(diff)`) or Eq. 12 (`kappa diff / ||diff||`, 0 at
/// `diff = 0`).
pub fn direction_and_gradient(individual: &Tensor, best: &Tensor, direction: Direction, kappa: f64) -> (f64, Tensor) {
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
