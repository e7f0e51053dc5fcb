//! SAC in plain torch operations and autograd, short enough to read beside CleanRL's
//! `sac_continuous_action.py` and the paper: the three losses, and [`ReferenceSac::update`],
//! one whole update with torch's own Adam in CleanRL's order (target, critic step, Polyak step,
//! actor step, temperature). It is the tests' oracle: the hand-written gradients of
//! [`super::Sac::update`] are checked against autograd of these losses, and the whole update is
//! stepped beside this one for many updates.
//!
//! Where this (and [`super::Sac`]) differs from CleanRL, it follows Stable-Baselines3, whose SAC
//! our step-for-step harness checks us against (`master/examples/sb3_step`):
//! - the critic loss is `1/2 sum_j MSE(Q_j, y)` (CleanRL: `MSE(Q_1, y) + MSE(Q_2, y)`, twice the
//!   gradient at one learning rate);
//! - `log_std` is clamped to `[-20, 2]` (CleanRL squashes it by `tanh` into `[-5, 2]`);
//! - the temperature's loss is on `log_alpha`, `-log_alpha (log pi + target entropy)`, with the
//!   `log pi` of the actor's sample before its step (CleanRL: `-alpha (log pi + target entropy)`
//!   with a fresh sample after the actor's step);
//! - the actor steps on every update (CleanRL: `policy_frequency = 2`, two actor steps every
//!   second update, TD3's delay);
//! - one learning rate for actor, critics and temperature (CleanRL: 3e-4 and `q_lr` 1e-3);
//! - the squash correction is the exact `log(1 - tanh(u)^2)` by default, SB3's and CleanRL's
//!   `log(1 - a^2 + 1e-6)` with `squash_epsilon = 1e-6`;
//! - actions live in `[-1, 1]` and `log pi` has no `log(action_scale)` term (SB3's choice; CleanRL
//!   scales `tanh` to the action bounds inside the actor and charges `log(action_scale)`, which
//!   shifts the entropy target on tasks whose bounds are not 1, InvertedPendulum-v5's among them);
//! - the actor's loss reuses the noise `eps` drawn at the start of the update, before the critic
//!   step (SB3 samples `actions_pi` before the critic update too; CleanRL draws afresh).
//!
//! Parameters are the networks' views (autograd leaves): the actor in proto's order
//! (`nn.Linear`: `y = x W^T + b`), each critic `[w1, b1, w2, b2, w3, b3]` with `y = x W + b`.

use tch::{COptimizer, Kind, Reduction, Tensor};

use super::{Direction, Minibatch, Sac, SacParams, SampleNoise, UpdateStats};
use crate::algo::adam::{BETA1, BETA2, EPS};

/// The actor's `(mean, log_std)` at `obs`: `fc1 -> ReLU -> fc2 -> ReLU -> heads`.
pub fn actor(p: &[Tensor], obs: &Tensor) -> (Tensor, Tensor) {
    let linear = |x: &Tensor, w: &Tensor, b: &Tensor| x.matmul(&w.tr()) + b;
    let h = linear(obs, &p[0], &p[1]).relu();
    let h = linear(&h, &p[2], &p[3]).relu();
    (linear(&h, &p[4], &p[5]), linear(&h, &p[6], &p[7]))
}

/// The actor's parameters and the form of its log-likelihood's squash correction.
#[derive(Clone, Copy)]
pub struct Policy<'a> {
    /// The actor's views, proto's order.
    pub params: &'a [Tensor],
    /// 0: the exact `log(1 - tanh(u)^2)`; else `log(1 - tanh(u)^2 + squash_epsilon)`.
    pub squash_epsilon: f64,
}

/// A reparameterised sample `a = tanh(mean + std eps)` with `log_std` clamped to proto's range,
/// and `log pi(a|s) = log N(u; mean, std) - sum log(1 - tanh(u)^2)` (with `squash_epsilon > 0`,
/// SB3's `- sum log(1 - a^2 + squash_epsilon)`).
pub fn sample(mean: &Tensor, log_std: &Tensor, eps: &Tensor, squash_epsilon: f64) -> (Tensor, Tensor) {
    use aerl_proto::layout::{LOG_STD_MAX, LOG_STD_MIN};
    let kind = mean.kind();
    let log_std = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
    let u = mean + log_std.exp() * eps;
    let log_normal =
        (eps.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(-1, false, kind);
    let a = u.tanh();
    let log_det = if squash_epsilon == 0.0 {
        // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), exact where tanh(u)^2 rounds to 1.
        ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2).sum_dim_intlist(-1, false, kind) * -2.0
    } else {
        (a.square().neg() + 1.0 + squash_epsilon).log().sum_dim_intlist(-1, false, kind)
    };
    (a, log_normal - log_det)
}

/// Both critics' `Q(s, a)` as `[2, B]`, from the twin views (critic 0's six, then critic 1's).
pub fn twin_q(p: &[Tensor], obs: &Tensor, act: &Tensor) -> Tensor {
    let x = Tensor::cat(&[obs, act], 1);
    let q = |c: &[Tensor]| {
        let h = (x.matmul(&c[0]) + &c[1]).relu();
        let h = (h.matmul(&c[2]) + &c[3]).relu();
        (h.matmul(&c[4]) + &c[5]).squeeze_dim(-1)
    };
    Tensor::stack(&[q(&p[..6]), q(&p[6..12])], 0)
}

/// The critic loss `1/2 sum_j E[(Q_j(s, a) - y)^2]` with the soft target `y = r + gamma (1 - d)
/// (min_j Q'_j(s', a') - alpha log pi(a'|s'))`, `a'` the actor's sample at `s'` with noise
/// `eps_next`: a constant (no gradient flows into the target or the actor).
pub fn critic_loss(
    critic: &[Tensor],
    target: &[Tensor],
    policy: Policy<'_>,
    batch: &Minibatch,
    eps_next: &Tensor,
    alpha: f64,
    gamma: f64,
) -> Tensor {
    let y = tch::no_grad(|| {
        let (mean, log_std) = actor(policy.params, &batch.next_obs);
        let (a_next, logp_next) = sample(&mean, &log_std, eps_next, policy.squash_epsilon);
        let q_next = twin_q(target, &batch.next_obs, &a_next).min_dim(0, false).0;
        &batch.reward + (1.0 - &batch.terminated) * gamma * (q_next - logp_next * alpha)
    });
    let q = twin_q(critic, &batch.obs, &batch.act);
    (q.get(0).mse_loss(&y, Reduction::Mean) + q.get(1).mse_loss(&y, Reduction::Mean)) * 0.5
}

/// The actor loss `E[alpha log pi(a|s) - min_j Q_j(s, a)]` with `a` the sample at `s` with
/// noise `eps`, through the (constant) critics, plus the policy direction of AESAC's Eq. 9,
/// `kappa ||phi_RL - phi_best||_p` over the trunk and mean head (Eq. 7 for L1, Eq. 8 for L2),
/// when `best` is given; and `E[log pi]`, for the temperature.
pub fn actor_loss(
    policy: Policy<'_>,
    critic: &[Tensor],
    batch: &Minibatch,
    eps: &Tensor,
    alpha: f64,
    best: Option<(&Tensor, Direction, f64)>,
) -> (Tensor, Tensor) {
    let (mean, log_std) = actor(policy.params, &batch.obs);
    let (a, logp) = sample(&mean, &log_std, eps, policy.squash_epsilon);
    let q = twin_q(critic, &batch.obs, &a).min_dim(0, false).0;
    let kind = logp.kind();
    let mut loss = (&logp * alpha - q).mean(kind);
    if let Some((best, direction, kappa)) = best {
        let individual: Vec<Tensor> = policy.params[..6].iter().map(|t| t.view([-1])).collect();
        let diff = Tensor::cat(&individual, 0) - best;
        match direction {
            Direction::L1 => loss += diff.abs().sum(kind) * kappa,
            Direction::L2 => loss += diff.norm() * kappa,
            Direction::None => {}
        }
    }
    (loss, logp.detach().mean(kind))
}

/// The temperature's loss `-log_alpha E[log pi + target_entropy]`, `log pi` a constant.
pub fn temperature_loss(log_alpha: &Tensor, logp: &Tensor, target_entropy: f64) -> Tensor {
    -(log_alpha * (logp.detach() + target_entropy)).mean(log_alpha.kind())
}

/// A SAC learner of autograd leaves, each network with torch's own Adam (`torch.optim.Adam`'s
/// C++ twin), in `kind` (`Float`, or `Double` for a reference with 29 more bits).
pub struct ReferenceSac {
    /// The actor's views, proto's order.
    pub actor: Vec<Tensor>,
    /// Critic 0's six views, then critic 1's.
    pub critic: Vec<Tensor>,
    /// The target critics, in the critics' order (never trained).
    pub target: Vec<Tensor>,
    pub log_alpha: Tensor,
    actor_opt: COptimizer,
    critic_opt: COptimizer,
    alpha_opt: COptimizer,
    params: SacParams,
    target_entropy: f64,
}

impl ReferenceSac {
    /// Copies of `sac`'s networks and temperature (before any update: its optimizers' moments
    /// are not copied), in `kind`.
    pub fn of(sac: &Sac, kind: Kind) -> anyhow::Result<Self> {
        anyhow::ensure!(sac.updates == 0, "the reference starts from a learner that has not updated");
        let leaves = |views: &[Tensor]| -> Vec<Tensor> {
            views.iter().map(|v| v.detach().to_kind(kind).copy().set_requires_grad(true)).collect()
        };
        let (actor, critic) = (leaves(&sac.actor.views), leaves(&sac.critic.views));
        let target: Vec<Tensor> = sac.target.views.iter().map(|v| v.detach().to_kind(kind).copy()).collect();
        let log_alpha = Tensor::from_slice(&[sac.log_alpha as f64]).to_kind(kind).set_requires_grad(true);
        let adam = |leaves: &[&Tensor]| -> anyhow::Result<COptimizer> {
            let mut opt = COptimizer::adam(sac.params.lr, BETA1, BETA2, 0.0, EPS, false)?;
            for t in leaves {
                opt.add_parameters(t, 0)?;
            }
            Ok(opt)
        };
        Ok(ReferenceSac {
            actor_opt: adam(&actor.iter().collect::<Vec<_>>())?,
            critic_opt: adam(&critic.iter().collect::<Vec<_>>())?,
            alpha_opt: adam(&[&log_alpha])?,
            actor,
            critic,
            target,
            log_alpha,
            params: sac.params,
            target_entropy: sac.target_entropy,
        })
    }

    /// One update on `batch` with the sampling noise `noise`, in CleanRL's order.
    pub fn update(&mut self, batch: &Minibatch, noise: &SampleNoise) -> anyhow::Result<UpdateStats> {
        let kind = self.log_alpha.kind();
        let cast = |t: &Tensor| t.to_kind(kind);
        let batch = Minibatch {
            obs: cast(&batch.obs),
            act: cast(&batch.act),
            reward: cast(&batch.reward),
            next_obs: cast(&batch.next_obs),
            terminated: cast(&batch.terminated),
        };
        let (eps_next, eps) = (cast(&noise.next), cast(&noise.now));
        // alpha = exp(log_alpha), as the last update's temperature step left it.
        let alpha = self.log_alpha.exp().double_value(&[0]);
        let policy = Policy { params: &self.actor, squash_epsilon: self.params.squash_epsilon as f64 };
        // 1-3. The soft target y (no gradient), then the critics' step on 1/2 sum_j MSE(Q_j, y).
        let critic_loss = critic_loss(&self.critic, &self.target, policy, &batch, &eps_next, alpha, self.params.gamma);
        self.critic_opt.zero_grad()?;
        critic_loss.backward();
        self.critic_opt.step()?;
        // 4. The Polyak step Q'_j <- (1 - tau) Q'_j + tau Q_j.
        tch::no_grad(|| {
            for (t, c) in self.target.iter().zip(&self.critic) {
                let _ = t.shallow_clone().lerp_(c, self.params.tau);
            }
        });
        // 5. The actor's step on E[alpha log pi - min_j Q_j] through the stepped critics.
        let critics: Vec<Tensor> = self.critic.iter().map(Tensor::detach).collect();
        let (actor_loss, logp_mean) = actor_loss(policy, &critics, &batch, &eps, alpha, None);
        self.actor_opt.zero_grad()?;
        actor_loss.backward();
        self.actor_opt.step()?;
        // 6. The temperature's step on -log_alpha (log pi + target entropy), log pi before the
        // actor's step.
        let alpha_loss = temperature_loss(&self.log_alpha, &logp_mean, self.target_entropy);
        self.alpha_opt.zero_grad()?;
        alpha_loss.backward();
        self.alpha_opt.step()?;
        Ok(UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            alpha_loss: alpha_loss.double_value(&[]),
            alpha: self.log_alpha.exp().double_value(&[0]),
            direction: 0.0,
        })
    }
}
