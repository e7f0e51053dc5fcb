//! The six Gymnasium v5 MuJoCo tasks: their constants and the per-step semantics (observation,
//! reward terms, termination) of `gymnasium/envs/mujoco/*_v5.py` at gymnasium 1.4.0, with the
//! default constructor arguments. [`crate::Env`] runs the physics; this module only reads it.

use std::fmt;
use std::str::FromStr;

/// One of the supported environments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum EnvId {
    HalfCheetah,
    Hopper,
    Walker2d,
    Swimmer,
    InvertedPendulum,
    Ant,
}

/// Gymnasium's `max_episode_steps` for every task here (the `TimeLimit` wrapper).
pub use aerl_proto::messages::MAX_EPISODE_STEPS;

/// Identity of this build's task implementations (task ids, dimensions, frame skips and the
/// worker's version): learner and worker must agree on it for runs to be reproducible.
pub fn env_set_id() -> u64 {
    let mut text = format!("aerl-worker {}", env!("CARGO_PKG_VERSION"));
    for t in EnvId::ALL {
        text.push_str(&format!(";{}:{}:{}:{}", t.id(), t.obs_dim(), t.act_dim(), t.frame_skip()));
    }
    // FNV-1a, 64 bits.
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// How the reset noise on `qvel` is drawn (`qpos` always gets `uniform(-scale, scale)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VelNoise {
    /// `init_qvel + uniform(-scale, scale)`.
    Uniform,
    /// `init_qvel + scale * standard_normal()`.
    Normal,
}

/// The reward terms of one step, as Gymnasium's `info["reward_*"]` (costs are negative).
/// A term a task does not have is 0.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardTerms {
    /// `reward_forward`: forward weight x velocity along x.
    pub forward: f64,
    /// `reward_ctrl`: minus control cost.
    pub ctrl: f64,
    /// `reward_contact`: minus contact cost (Ant).
    pub contact: f64,
    /// `reward_survive`: the healthy reward (Hopper, Walker2d, Ant, InvertedPendulum).
    pub survive: f64,
}

/// Gymnasium's names of the reward terms this task reports, in `info`.
pub fn reward_term_names(env: EnvId) -> &'static [&'static str] {
    match env {
        EnvId::HalfCheetah | EnvId::Swimmer => &["reward_forward", "reward_ctrl"],
        EnvId::Hopper | EnvId::Walker2d => &["reward_forward", "reward_ctrl", "reward_survive"],
        EnvId::Ant => &["reward_forward", "reward_ctrl", "reward_contact", "reward_survive"],
        EnvId::InvertedPendulum => &["reward_survive"],
    }
}

impl RewardTerms {
    /// The term of Gymnasium's name `name` (see [`reward_term_names`]).
    pub fn get(&self, name: &str) -> Option<f64> {
        match name {
            "reward_forward" => Some(self.forward),
            "reward_ctrl" => Some(self.ctrl),
            "reward_contact" => Some(self.contact),
            "reward_survive" => Some(self.survive),
            _ => None,
        }
    }
}

impl EnvId {
    /// Every task, in the paper's order then the two extra ones.
    pub const ALL: [EnvId; 6] =
        [EnvId::HalfCheetah, EnvId::Hopper, EnvId::Walker2d, EnvId::Swimmer, EnvId::InvertedPendulum, EnvId::Ant];

    /// Gymnasium's id, e.g. `"HalfCheetah-v5"`.
    pub const fn id(self) -> &'static str {
        match self {
            EnvId::HalfCheetah => "HalfCheetah-v5",
            EnvId::Hopper => "Hopper-v5",
            EnvId::Walker2d => "Walker2d-v5",
            EnvId::Swimmer => "Swimmer-v5",
            EnvId::InvertedPendulum => "InvertedPendulum-v5",
            EnvId::Ant => "Ant-v5",
        }
    }

    /// The MJCF file in Gymnasium's asset directory.
    pub const fn xml_file(self) -> &'static str {
        match self {
            EnvId::HalfCheetah => "half_cheetah.xml",
            EnvId::Hopper => "hopper.xml",
            EnvId::Walker2d => "walker2d_v5.xml",
            EnvId::Swimmer => "swimmer.xml",
            EnvId::InvertedPendulum => "inverted_pendulum.xml",
            EnvId::Ant => "ant.xml",
        }
    }

    /// `mj_step`s per environment step.
    pub const fn frame_skip(self) -> usize {
        match self {
            EnvId::HalfCheetah | EnvId::Ant => 5,
            EnvId::Hopper | EnvId::Walker2d | EnvId::Swimmer => 4,
            EnvId::InvertedPendulum => 2,
        }
    }

    /// Observation size.
    pub const fn obs_dim(self) -> usize {
        match self {
            EnvId::HalfCheetah | EnvId::Walker2d => 17,
            EnvId::Hopper => 11,
            EnvId::Swimmer => 8,
            EnvId::InvertedPendulum => 4,
            EnvId::Ant => 105,
        }
    }

    /// Action size (`model.nu`).
    pub const fn act_dim(self) -> usize {
        match self {
            EnvId::HalfCheetah | EnvId::Walker2d => 6,
            EnvId::Hopper => 3,
            EnvId::Swimmer => 2,
            EnvId::InvertedPendulum => 1,
            EnvId::Ant => 8,
        }
    }

    /// `reset_noise_scale` and how `qvel` noise is drawn.
    pub const fn reset_noise(self) -> (f64, VelNoise) {
        match self {
            EnvId::HalfCheetah => (0.1, VelNoise::Normal),
            EnvId::Ant => (0.1, VelNoise::Normal),
            EnvId::Hopper | EnvId::Walker2d => (5e-3, VelNoise::Uniform),
            EnvId::Swimmer => (0.1, VelNoise::Uniform),
            EnvId::InvertedPendulum => (0.01, VelNoise::Uniform),
        }
    }

    /// `ctrl_cost_weight`.
    const fn ctrl_cost_weight(self) -> f64 {
        match self {
            EnvId::HalfCheetah => 0.1,
            EnvId::Hopper | EnvId::Walker2d => 1e-3,
            EnvId::Swimmer => 1e-4,
            EnvId::Ant => 0.5,
            EnvId::InvertedPendulum => 0.0,
        }
    }

    /// Writes the observation of the current state into `obs` (`obs.len() == obs_dim`).
    pub(crate) fn observe(self, s: &State<'_>, obs: &mut [f64]) {
        let clip10 = |v: f64| v.clamp(-10.0, 10.0);
        let mut out = obs.iter_mut();
        let mut put = |v: f64| *out.next().expect("observation buffer matches obs_dim") = v;
        match self {
            EnvId::HalfCheetah => s.qpos[1..].iter().chain(s.qvel).for_each(|&v| put(v)),
            EnvId::Hopper | EnvId::Walker2d => {
                s.qpos[1..].iter().for_each(|&v| put(v));
                s.qvel.iter().for_each(|&v| put(clip10(v)));
            }
            EnvId::Swimmer => s.qpos[2..].iter().chain(s.qvel).for_each(|&v| put(v)),
            EnvId::InvertedPendulum => s.qpos.iter().chain(s.qvel).for_each(|&v| put(v)),
            EnvId::Ant => {
                s.qpos[2..].iter().chain(s.qvel).for_each(|&v| put(v));
                s.cfrc_ext[1..].iter().flatten().for_each(|&v| put(contact_clip(v)));
            }
        }
    }

    /// The forward position the velocity reward differentiates: `qpos[0]`, or for Ant the
    /// torso's `xpos[:2]` (Gymnasium's `main_body = 1`), for Swimmer `qpos[0:2]`. Only x enters
    /// the reward.
    pub(crate) fn forward_position(self, s: &State<'_>) -> f64 {
        match self {
            EnvId::Ant => s.xpos[1][0],
            _ => s.qpos[0],
        }
    }

    /// Gymnasium's `is_healthy` (always true for tasks that never terminate).
    pub(crate) fn is_healthy(self, s: &State<'_>, obs: &[f64]) -> bool {
        // Comparisons written as Gymnasium writes them, so NaN is unhealthy where it is there.
        let open = |lo: f64, x: f64, hi: f64| lo < x && x < hi;
        match self {
            EnvId::HalfCheetah | EnvId::Swimmer => true,
            EnvId::Hopper => {
                let (z, angle) = (s.qpos[1], s.qpos[2]);
                let state_ok = s.qpos[2..].iter().chain(s.qvel).all(|&v| open(-100.0, v, 100.0));
                state_ok && open(0.7, z, f64::INFINITY) && open(-0.2, angle, 0.2)
            }
            EnvId::Walker2d => open(0.8, s.qpos[1], 2.0) && open(-1.0, s.qpos[2], 1.0),
            EnvId::Ant => {
                let finite = s.qpos.iter().chain(s.qvel).all(|v| v.is_finite());
                finite && 0.2 <= s.qpos[2] && s.qpos[2] <= 1.0
            }
            EnvId::InvertedPendulum => obs.iter().all(|v| v.is_finite()) && obs[1].abs() <= 0.2,
        }
    }

    /// Reward, its terms, and `terminated` of a step, from the state after the step and the
    /// forward velocity `x_velocity = (x_after - x_before) / dt`.
    pub(crate) fn reward(
        self,
        s: &State<'_>,
        obs: &[f64],
        action: &[f32],
        x_velocity: f64,
    ) -> (f64, RewardTerms, bool) {
        let healthy = self.is_healthy(s, obs);
        let ctrl_cost = self.ctrl_cost_weight() * action.iter().map(|&a| (a as f64) * (a as f64)).sum::<f64>();
        let survive = if healthy { 1.0 } else { 0.0 };
        match self {
            EnvId::HalfCheetah | EnvId::Swimmer => {
                let t = RewardTerms { forward: x_velocity, ctrl: -ctrl_cost, ..Default::default() };
                (x_velocity - ctrl_cost, t, false)
            }
            EnvId::Hopper | EnvId::Walker2d => {
                let t = RewardTerms { forward: x_velocity, ctrl: -ctrl_cost, survive, ..Default::default() };
                ((x_velocity + survive) - ctrl_cost, t, !healthy)
            }
            EnvId::Ant => {
                let contact_cost =
                    5e-4 * s.cfrc_ext.iter().flatten().map(|&v| contact_clip(v) * contact_clip(v)).sum::<f64>();
                let t = RewardTerms { forward: x_velocity, ctrl: -ctrl_cost, contact: -contact_cost, survive };
                ((x_velocity + survive) - (ctrl_cost + contact_cost), t, !healthy)
            }
            EnvId::InvertedPendulum => {
                // reward = int(not terminated): 0 on the step that falls.
                (survive, RewardTerms { survive, ..Default::default() }, !healthy)
            }
        }
    }
}

/// Ant's `contact_force_range` clip, `np.clip(cfrc_ext, -1, 1)` (NaN stays NaN).
fn contact_clip(v: f64) -> f64 {
    v.clamp(-1.0, 1.0)
}

/// The parts of `mjData` the task semantics read, borrowed after a step.
pub(crate) struct State<'a> {
    pub qpos: &'a [f64],
    pub qvel: &'a [f64],
    pub xpos: &'a [[f64; 3]],
    pub cfrc_ext: &'a [[f64; 6]],
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

/// A task name that is not one of [`EnvId::ALL`].
#[derive(Debug, thiserror::Error)]
#[error("unknown environment {given:?}; expected one of: {}", EnvId::ALL.map(EnvId::id).join(", "))]
pub struct UnknownTask {
    /// What was given.
    pub given: String,
}

impl FromStr for EnvId {
    type Err = UnknownTask;
    /// Accepts Gymnasium's id (`HalfCheetah-v5`), case-insensitively, with or without `-v5`.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let want = s.trim().to_ascii_lowercase();
        EnvId::ALL
            .into_iter()
            .find(|t| {
                let id = t.id().to_ascii_lowercase();
                want == id || Some(want.as_str()) == id.strip_suffix("-v5")
            })
            .ok_or_else(|| UnknownTask { given: s.to_string() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_ids() {
        for t in EnvId::ALL {
            assert_eq!(t.id().parse::<EnvId>().unwrap(), t);
        }
        assert_eq!("halfcheetah".parse::<EnvId>().unwrap(), EnvId::HalfCheetah);
        let e = "HalfCheetah-v4".parse::<EnvId>().unwrap_err().to_string();
        assert!(e.contains("HalfCheetah-v4") && e.contains("Ant-v5"), "{e}");
    }
}
