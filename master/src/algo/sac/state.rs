//! What a checkpoint holds of the SAC learner: the networks (the twin critic in its fused
//! `[2, in, out]` order), the optimizers' moments, the temperature, the sampling stream and the
//! update count; and putting it back, after checking every length.

use tch::Tensor;

use super::Sac;
use super::networks::{critic_len, reorder_critic, to_vec};
use crate::algo::adam::{Adam, AdamState};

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
    pub rng: aerl_proto::noise::NoiseRng,
    pub updates: u64,
}

impl Sac {
    /// Everything needed to continue exactly: parameters, target, optimizer moments, the
    /// sampling stream and the update count.
    pub fn state(&self) -> SacState {
        let temperature = &self.temperature;
        SacState {
            actor: to_vec(&self.actor.flat),
            critic: self.fused(&self.critic.flat),
            target: self.fused(&self.target.flat),
            log_alpha: self.log_alpha,
            actor_opt: self.actor_opt.state(),
            critic_opt: AdamState {
                m: self.fused(&self.critic_opt.m),
                v: self.fused(&self.critic_opt.v),
                t: self.critic_opt.t,
            },
            alpha_opt: AdamState { m: temperature.m.clone(), v: temperature.v.clone(), t: temperature.t },
            rng: self.rng.clone(),
            updates: self.updates,
        }
    }

    /// A twin-critic tensor's values in the fused order of checkpoints.
    fn fused(&self, t: &Tensor) -> Vec<f32> {
        reorder_critic(&self.layout, &to_vec(t), false)
    }

    /// Restores a [`Sac::state`] into a learner of the same layout; nothing is changed if any
    /// length is wrong.
    pub fn restore(&mut self, s: &SacState) -> anyhow::Result<()> {
        let check = |what: &str, got: usize, want: usize| {
            anyhow::ensure!(got == want, "checkpoint's {what} has {got} values, this network {want}");
            Ok(())
        };
        let critic = critic_len(&self.layout);
        check("actor", s.actor.len(), self.layout.actor_len())?;
        check("critic", s.critic.len(), critic)?;
        check("target critic", s.target.len(), critic)?;
        check("critic optimizer's m", s.critic_opt.m.len(), critic)?;
        check("critic optimizer's v", s.critic_opt.v.len(), critic)?;
        check("actor optimizer's m", s.actor_opt.m.len(), self.layout.actor_len())?;
        check("actor optimizer's v", s.actor_opt.v.len(), self.layout.actor_len())?;
        check("temperature optimizer's m", s.alpha_opt.m.len(), 1)?;
        check("temperature optimizer's v", s.alpha_opt.v.len(), 1)?;
        let dev = self.device;
        self.actor.flat.copy_(&Tensor::from_slice(&s.actor).to_device(dev));
        let blocks = |fused: &[f32]| Tensor::from_slice(&reorder_critic(&self.layout, fused, true)).to_device(dev);
        self.critic.flat.copy_(&blocks(&s.critic));
        self.target.flat.copy_(&blocks(&s.target));
        self.actor_opt.restore(&s.actor_opt, dev)?;
        let critic_opt = AdamState {
            m: reorder_critic(&self.layout, &s.critic_opt.m, true),
            v: reorder_critic(&self.layout, &s.critic_opt.v, true),
            t: s.critic_opt.t,
        };
        self.critic_opt.restore(&critic_opt, dev)?;
        self.log_alpha = s.log_alpha;
        self.temperature =
            Adam { lr: self.temperature.lr, m: s.alpha_opt.m.clone(), v: s.alpha_opt.v.clone(), t: s.alpha_opt.t };
        self.rng = s.rng.clone();
        self.updates = s.updates;
        Ok(())
    }
}
