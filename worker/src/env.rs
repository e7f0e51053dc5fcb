//! One environment: a MuJoCo model and data for a [`EnvId`], stepped as Gymnasium's `MujocoEnv`
//! steps it (`ctrl = action`, `frame_skip` x `mj_step`, `mj_rnePostConstraint`), with seeded
//! resets and the 1,000-step `TimeLimit`.

use std::path::{Path, PathBuf};

use aerl_proto::noise::NoiseRng;
use mujoco_rs::prelude::*;

use crate::envs::{EnvId, MAX_EPISODE_STEPS, RewardTerms, State, VelNoise};

/// The environment variable naming the directory of the MJCF assets (Gymnasium's
/// `gymnasium/envs/mujoco/assets`); `scripts/setup.sh` sets it.
pub const ASSETS_ENV: &str = "AERL_ASSETS";

/// Why an environment could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error(
        "no asset directory given: set {ASSETS_ENV} to Gymnasium's envs/mujoco/assets directory (scripts/setup.sh does)"
    )]
    NoAssetDir,
    #[error(
        "MJCF asset {path} of {id} not found (the asset directory must be Gymnasium 1.4.0's envs/mujoco/assets; set {ASSETS_ENV})"
    )]
    MissingAsset { id: EnvId, path: PathBuf },
    #[error("MuJoCo could not load {path} for {id}: {reason}")]
    BrokenAsset { id: EnvId, path: PathBuf, reason: String },
    #[error("{path} loaded, but it is not Gymnasium's {id} model: {what}")]
    UnexpectedModel { id: EnvId, path: PathBuf, what: String },
    #[error("{id} takes {expected} action values, got {got}")]
    ActionLength { id: EnvId, expected: usize, got: usize },
    #[error("action[{index}] = {value} is not finite; {id} takes finite actions")]
    NonFiniteAction { id: EnvId, index: usize, value: f32 },
    #[error("{id} state needs qpos of length {nq} and qvel of length {nv}, got {got_q} and {got_v}")]
    StateLength { id: EnvId, nq: usize, nv: usize, got_q: usize, got_v: usize },
}

/// What one [`Env::step`] returns besides the observation ([`Env::obs`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// The step's reward.
    pub reward: f64,
    /// The episode ended in a terminal state (unhealthy): no bootstrapping past it.
    pub terminated: bool,
    /// The episode hit the 1,000-step limit.
    pub truncated: bool,
    /// The reward's terms, as Gymnasium's `info`.
    pub terms: RewardTerms,
    /// `(x_after - x_before) / dt`.
    pub x_velocity: f64,
}

/// A MuJoCo environment of one of the six tasks.
pub struct Env {
    id: EnvId,
    data: MjData<Box<MjModel>>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    /// `model.opt.timestep * frame_skip`.
    dt: f64,
    action_low: Vec<f32>,
    action_high: Vec<f32>,
    elapsed: u32,
    rng: NoiseRng,
    obs: Vec<f64>,
}

impl Env {
    /// Loads `id`'s model from the asset directory `assets`.
    pub fn new(id: EnvId, assets: &Path) -> Result<Self, EnvError> {
        crate::mujoco_log::install();
        let path = assets.join(id.xml_file());
        if !path.is_file() {
            return Err(EnvError::MissingAsset { id, path });
        }
        let model = MjModel::from_xml(&path).map_err(|e| EnvError::BrokenAsset {
            id,
            path: path.clone(),
            reason: e.to_string(),
        })?;
        let (nq, nv, nu) = (model.ffi().nq as usize, model.ffi().nv as usize, model.ffi().nu as usize);
        let expected_obs = match id {
            EnvId::HalfCheetah | EnvId::Hopper | EnvId::Walker2d => nq - 1 + nv,
            EnvId::Swimmer => nq - 2 + nv,
            EnvId::InvertedPendulum => nq + nv,
            EnvId::Ant => nq - 2 + nv + 6 * (model.ffi().nbody as usize - 1),
        };
        if nu != id.act_dim() || expected_obs != id.obs_dim() {
            let what = format!(
                "it has {nu} actuators and {expected_obs} observation values, {id} has {} and {}",
                id.act_dim(),
                id.obs_dim()
            );
            return Err(EnvError::UnexpectedModel { id, path, what });
        }
        let ctrlrange = model.actuator_ctrlrange();
        // Gymnasium's action space: actuator_ctrlrange as float32.
        let action_low = ctrlrange.iter().map(|r| r[0] as f32).collect();
        let action_high = ctrlrange.iter().map(|r| r[1] as f32).collect();
        let dt = model.ffi().opt.timestep * id.frame_skip() as f64;
        let data = MjData::new(Box::new(model));
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        let mut env = Env {
            id,
            data,
            init_qpos,
            init_qvel,
            dt,
            action_low,
            action_high,
            elapsed: 0,
            rng: NoiseRng::new(0),
            obs: vec![0.0; id.obs_dim()],
        };
        env.observe();
        Ok(env)
    }

    /// Loads `id` from the directory named by `AERL_ASSETS`.
    pub fn from_env_var(id: EnvId) -> Result<Self, EnvError> {
        let dir = std::env::var_os(ASSETS_ENV).ok_or(EnvError::NoAssetDir)?;
        Env::new(id, Path::new(&dir))
    }

    /// The id.
    pub fn id(&self) -> EnvId {
        self.id
    }

    /// Lower action bounds (`actuator_ctrlrange[:, 0]` as f32).
    pub fn action_low(&self) -> &[f32] {
        &self.action_low
    }

    /// Upper action bounds.
    pub fn action_high(&self) -> &[f32] {
        &self.action_high
    }

    /// Seconds of simulated time per step.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The current observation.
    pub fn obs(&self) -> &[f64] {
        &self.obs
    }

    /// Steps taken since the last reset.
    pub fn elapsed_steps(&self) -> u32 {
        self.elapsed
    }

    /// `qpos` of the current state.
    pub fn qpos(&self) -> &[f64] {
        self.data.qpos()
    }

    /// `qvel` of the current state.
    pub fn qvel(&self) -> &[f64] {
        self.data.qvel()
    }

    /// Gymnasium's `is_healthy` of the current state (InvertedPendulum: the negation of its
    /// termination test); always true for HalfCheetah and Swimmer.
    pub fn is_healthy(&self) -> bool {
        self.id.is_healthy(&self.state(), &self.obs)
    }

    /// Gymnasium's `reset(seed=...)`: `mj_resetData`, then `init_qpos`/`init_qvel` plus the id's
    /// reset noise. `Some(seed)` reseeds the noise stream; `None` continues it.
    pub fn reset(&mut self, seed: Option<u64>) -> &[f64] {
        if let Some(seed) = seed {
            self.rng = NoiseRng::new(seed);
        }
        let (scale, vel_noise) = self.id.reset_noise();
        let qpos: Vec<f64> = self.init_qpos.iter().map(|&q| q + self.rng.uniform_in(-scale, scale)).collect();
        let qvel: Vec<f64> = match vel_noise {
            VelNoise::Uniform => self.init_qvel.iter().map(|&v| v + self.rng.uniform_in(-scale, scale)).collect(),
            VelNoise::Normal => self.init_qvel.iter().map(|&v| v + scale * self.rng.standard_normal()).collect(),
        };
        self.load_state(&qpos, &qvel);
        &self.obs
    }

    /// Starts an episode from an exact state: `mj_resetData`, then Gymnasium's `set_state`
    /// (`qpos`, `qvel`, `mj_forward`).
    pub fn reset_to(&mut self, qpos: &[f64], qvel: &[f64]) -> Result<&[f64], EnvError> {
        let (nq, nv) = (self.init_qpos.len(), self.init_qvel.len());
        if qpos.len() != nq || qvel.len() != nv {
            let (id, got_q, got_v) = (self.id, qpos.len(), qvel.len());
            return Err(EnvError::StateLength { id, nq, nv, got_q, got_v });
        }
        self.load_state(qpos, qvel);
        Ok(&self.obs)
    }

    fn load_state(&mut self, qpos: &[f64], qvel: &[f64]) {
        self.data.reset();
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.elapsed = 0;
        self.observe();
    }

    /// One environment step with `action` (Gymnasium's `step`): the new observation is in
    /// [`Env::obs`]. An action of the wrong length or holding NaN/inf is refused and nothing
    /// is simulated. Actions outside the bounds are passed on as Gymnasium does (MuJoCo clamps
    /// `ctrl` to `ctrlrange`, the control cost uses the action as given).
    pub fn step(&mut self, action: &[f32]) -> Result<StepOutcome, EnvError> {
        let id = self.id;
        if action.len() != id.act_dim() {
            return Err(EnvError::ActionLength { id, expected: id.act_dim(), got: action.len() });
        }
        if let Some((index, &value)) = action.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { id, index, value });
        }
        let x_before = id.forward_position(&self.state());
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = a as f64;
        }
        self.simulate(id.frame_skip());
        // Gymnasium calls mj_rnePostConstraint after every step; of its outputs only Ant's
        // observation and contact cost read one (cfrc_ext), so the others skip it.
        if id == EnvId::Ant {
            self.data.rne_post_constraint();
        }
        let x_after = id.forward_position(&self.state());
        let x_velocity = (x_after - x_before) / self.dt;
        self.observe();
        let (reward, terms, terminated) = id.reward(&self.state(), &self.obs, action, x_velocity);
        self.elapsed += 1;
        let truncated = self.elapsed >= MAX_EPISODE_STEPS;
        Ok(StepOutcome { reward, terminated, truncated, terms, x_velocity })
    }

    /// `n` bare `mj_step`s with the current `ctrl` and nothing else: the physical limit a
    /// rollout is measured against.
    pub fn simulate(&mut self, n: usize) {
        for _ in 0..n {
            self.data.step();
        }
    }

    /// Sets `ctrl` without validation (for benchmarks and fault tests).
    pub fn set_ctrl_unchecked(&mut self, ctrl: &[f64]) {
        self.data.ctrl_mut().copy_from_slice(ctrl);
    }

    fn state(&self) -> State<'_> {
        State { qpos: self.data.qpos(), qvel: self.data.qvel(), xpos: self.data.xpos(), cfrc_ext: self.data.cfrc_ext() }
    }

    fn observe(&mut self) {
        let mut obs = std::mem::take(&mut self.obs);
        self.id.observe(&self.state(), &mut obs);
        self.obs = obs;
    }
}
