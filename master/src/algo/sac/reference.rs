//! SAC's three losses in plain torch operations, for autograd: short enough to read beside
//! CleanRL's `sac_continuous_action.py` and the paper, and the oracle of the hand-written
//! gradients ([`super::Sac::update`] is checked against autograd of these in the tests).
//! Parameters are the networks' views (autograd leaves in the tests): the actor in proto's
//! order (`nn.Linear`: `y = x W^T + b`), each critic `[w1, b1, w2, b2, w3, b3]` with `y = x W + b`.

use tch::{Kind, Reduction, Tensor};

use super::{Direction, Minibatch};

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
    let log_std = log_std.clamp(LOG_STD_MIN as f64, LOG_STD_MAX as f64);
    let u = mean + log_std.exp() * eps;
    let log_normal = (eps.square() * -0.5 - &log_std - 0.5 * (2.0 * std::f64::consts::PI).ln()).sum_dim_intlist(
        -1,
        false,
        Kind::Float,
    );
    let a = u.tanh();
    let log_det = if squash_epsilon == 0.0 {
        // log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), exact where tanh(u)^2 rounds to 1.
        ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2).sum_dim_intlist(-1, false, Kind::Float) * -2.0
    } else {
        (a.square().neg() + 1.0 + squash_epsilon).log().sum_dim_intlist(-1, false, Kind::Float)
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
    let mut loss = (&logp * alpha - q).mean(Kind::Float);
    if let Some((best, direction, kappa)) = best {
        let individual: Vec<Tensor> = policy.params[..6].iter().map(|t| t.view([-1])).collect();
        let diff = Tensor::cat(&individual, 0) - best;
        match direction {
            Direction::L1 => loss += diff.abs().sum(Kind::Float) * kappa,
            Direction::L2 => loss += diff.norm() * kappa,
            Direction::None => {}
        }
    }
    (loss, logp.detach().mean(Kind::Float))
}

/// The temperature's loss `-log_alpha E[log pi + target_entropy]`, `log pi` a constant.
pub fn temperature_loss(log_alpha: &Tensor, logp: &Tensor, target_entropy: f64) -> Tensor {
    -(log_alpha * (logp.detach() + target_entropy)).mean(Kind::Float)
}
