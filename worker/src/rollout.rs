//! Rollouts: one episode of a policy rebuilt from a blob and a noise seed,
//! `theta = blob + s * lambda * eps(seed)`, returning the fitness (episode return), the number
//! of steps, and optionally the transitions `(s, a, r, s', terminated)` as `f32`.

use aerl_proto::layout::{PolicyLayout, scale_action};
pub use aerl_proto::messages::{Episode, Mode, Transitions};
use aerl_proto::noise::{NoiseRng, derive_seed, perturb};
pub use aerl_proto::rollout::{Rollout, RolloutRequest};

use crate::env::{Env, EnvError};
use crate::policy::{Policy, PolicyError};

/// Why a rollout could not run.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("mode Stochastic needs a SAC actor blob of {actor} values, got {got}")]
    NeedsActor { actor: usize, got: usize },
    #[error("sign must be +1 or -1, got {0}")]
    BadSign(f32),
    #[error("mutation rate lambda must be finite and >= 0, got {0}")]
    BadLambda(f32),
}

/// Runs rollouts of one task, reusing the environment, the policy and the buffers (one per thread).
pub struct Roller {
    env: Env,
    layout: PolicyLayout,
    policy: Option<Policy>,
    params: Vec<f32>,
    /// The forward pass's vector unit (every one gives the same bits).
    simd: crate::Simd,
}

impl Roller {
    /// A roller over `env` running policies of `layout` (see [`PolicyLayout::paper`]).
    pub fn new(env: Env, layout: PolicyLayout) -> Self {
        let id = env.id();
        assert!(
            layout.obs_dim == id.obs_dim() && layout.act_dim == id.act_dim(),
            "policy layout {layout:?} does not fit {id}"
        );
        Roller { env, layout, policy: None, params: Vec::new(), simd: crate::Simd::detect() }
    }

    /// Uses `simd` for the policies built from now on (benchmarks compare the vector units).
    pub fn set_simd(&mut self, simd: crate::Simd) {
        self.simd = simd;
        self.policy = None;
    }

    /// The policy layout rollouts use.
    pub fn layout(&self) -> PolicyLayout {
        self.layout
    }

    /// The environment.
    pub fn env_mut(&mut self) -> &mut Env {
        &mut self.env
    }

    /// Rolls out one episode (to termination or the 1,000-step limit): [`Roller::prepare`] then
    /// [`Roller::episode`].
    pub fn run<B: AsRef<[f32]>>(&mut self, req: &RolloutRequest<B>) -> Result<Rollout, RolloutError> {
        self.prepare(req)?;
        let e = req.episode;
        self.episode(e.mode, e.env_seed, e.record)
    }

    /// Checks the request and builds its policy `blob + s * lambda * eps(seed)` (nothing to build
    /// for `Random`).
    pub fn prepare<B: AsRef<[f32]>>(&mut self, req: &RolloutRequest<B>) -> Result<(), RolloutError> {
        let e = req.episode;
        if e.sign != 1.0 && e.sign != -1.0 {
            return Err(RolloutError::BadSign(e.sign));
        }
        if !e.lambda.is_finite() || e.lambda < 0.0 {
            return Err(RolloutError::BadLambda(e.lambda));
        }
        let l = self.layout;
        let blob = req.blob.as_ref();
        if e.mode == Mode::Stochastic && blob.len() != l.actor_len() {
            return Err(RolloutError::NeedsActor { actor: l.actor_len(), got: blob.len() });
        }
        if e.mode != Mode::Random {
            self.build_policy(req)?;
        }
        Ok(())
    }

    /// One episode with the policy the last [`Roller::prepare`] built.
    pub fn episode(&mut self, mode: Mode, env_seed: u64, record: bool) -> Result<Rollout, RolloutError> {
        self.episode_observed(mode, env_seed, record, |_| {})
    }

    /// [`Roller::episode`], showing `observe` the environment after its reset and after every
    /// step (for a video of the episode: its `qpos`).
    pub fn episode_observed(
        &mut self,
        mode: Mode,
        env_seed: u64,
        record: bool,
        mut observe: impl FnMut(&Env),
    ) -> Result<Rollout, RolloutError> {
        let l = self.layout;
        let ready = match mode {
            Mode::Random => true,
            Mode::Deterministic => self.policy.is_some(),
            Mode::Stochastic => self.policy.as_ref().is_some_and(Policy::has_log_std),
        };
        assert!(ready, "Roller::episode({mode:?}) before a Roller::prepare that built a policy for it");
        let (obs_dim, act_dim) = (l.obs_dim, l.act_dim);
        let mut rng = NoiseRng::new(derive_seed(env_seed, 1));
        let mut tr = record.then(|| Transitions {
            obs_dim,
            act_dim,
            obs: Vec::with_capacity(1000 * obs_dim),
            act: Vec::with_capacity(1000 * act_dim),
            reward: Vec::with_capacity(1000),
            next_obs: Vec::with_capacity(1000 * obs_dim),
            terminated: Vec::with_capacity(1000),
        });
        let (mut t, mut action, mut eps) = (vec![0f32; act_dim], vec![0f32; act_dim], vec![0f32; act_dim]);
        let low = self.env.action_low().to_vec();
        let high = self.env.action_high().to_vec();
        self.env.reset(Some(env_seed));
        observe(&self.env);
        let mut fitness = 0.0;
        loop {
            let obs = self.env.obs();
            match mode {
                Mode::Deterministic => self.policy.as_mut().unwrap().act_deterministic(obs, &mut t),
                Mode::Stochastic => {
                    eps.iter_mut().for_each(|e| *e = rng.standard_normal() as f32);
                    self.policy.as_mut().unwrap().act_stochastic(obs, &eps, &mut t)
                }
                Mode::Random => t.iter_mut().for_each(|a| *a = rng.uniform_in(-1.0, 1.0) as f32),
            }
            for i in 0..act_dim {
                action[i] = scale_action(t[i], low[i], high[i]);
            }
            if let Some(tr) = tr.as_mut() {
                tr.obs.extend(obs.iter().map(|&v| v as f32));
                tr.act.extend_from_slice(&t);
            }
            let out = self.env.step(&action)?;
            observe(&self.env);
            fitness += out.reward;
            if let Some(tr) = tr.as_mut() {
                tr.reward.push(out.reward as f32);
                tr.next_obs.extend(self.env.obs().iter().map(|&v| v as f32));
                tr.terminated.push(out.terminated);
            }
            if out.terminated || out.truncated {
                return Ok(Rollout {
                    fitness,
                    steps: self.env.elapsed_steps(),
                    terminated: out.terminated,
                    transitions: tr,
                });
            }
        }
    }

    fn build_policy(&mut self, req: &RolloutRequest<impl AsRef<[f32]>>) -> Result<(), RolloutError> {
        let blob = req.blob.as_ref();
        let n = self.layout.individual_len();
        if blob.len() != n && blob.len() != self.layout.actor_len() {
            let (individual, actor) = (n, self.layout.actor_len());
            return Err(PolicyError::BlobLength { got: blob.len(), individual, actor }.into());
        }
        // Deterministic runs the individual (trunk + mean); Stochastic keeps the log-std head.
        let e = req.episode;
        let keep = if e.mode == Mode::Stochastic { blob.len() } else { n };
        self.params.resize(keep, 0.0);
        if e.lambda == 0.0 {
            self.params[..n].copy_from_slice(&blob[..n]);
        } else {
            perturb(&blob[..n], e.noise_seed, e.sign * e.lambda, &mut self.params[..n]);
        }
        self.params[n..keep].copy_from_slice(&blob[n..keep]);
        match self.policy.as_mut() {
            Some(p) => p.load(&self.params)?,
            None => self.policy = Some(Policy::with_simd(self.layout, &self.params, self.simd)?),
        }
        Ok(())
    }
}
