//! The replay buffer: a preallocated ring of `(s, a, r, s', terminated)` in f32, sampled
//! uniformly with its own seeded stream so that runs repeat.

use aerl_proto::noise::NoiseRng;
use aerl_worker::Transitions;
use tch::{Device, Tensor};

use crate::algo::sac::Batch;

/// A fixed-capacity ring of transitions.
pub struct Replay {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    reward: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    /// Next slot to write.
    pos: usize,
    /// Transitions held (<= capacity).
    len: usize,
    rng: NoiseRng,
}

impl Replay {
    /// An empty buffer of `capacity` transitions, sampling from the stream of `seed`.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        Replay {
            capacity,
            obs_dim,
            act_dim,
            obs: vec![0.0; capacity * obs_dim],
            act: vec![0.0; capacity * act_dim],
            reward: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * obs_dim],
            terminated: vec![0.0; capacity],
            pos: 0,
            len: 0,
            rng: NoiseRng::new(seed),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The buffer's contents (the filled part, in slot order) and sampling stream, for a checkpoint.
    pub fn state(&self) -> ReplayState {
        let (o, a, n) = (self.obs_dim, self.act_dim, self.len);
        let held = Transitions {
            obs_dim: o,
            act_dim: a,
            obs: self.obs[..n * o].to_vec(),
            act: self.act[..n * a].to_vec(),
            reward: self.reward[..n].to_vec(),
            next_obs: self.next_obs[..n * o].to_vec(),
            terminated: self.terminated[..n].iter().map(|&t| t == 1.0).collect(),
        };
        ReplayState { capacity: self.capacity, held, pos: self.pos, rng: self.rng.clone() }
    }

    /// A buffer restored from [`Replay::state`].
    pub fn from_state(s: ReplayState) -> anyhow::Result<Self> {
        let h = &s.held;
        let n = h.len();
        anyhow::ensure!(
            n <= s.capacity && s.pos < s.capacity && h.obs.len() == n * h.obs_dim && h.next_obs.len() == n * h.obs_dim
                && h.act.len() == n * h.act_dim && h.terminated.len() == n,
            "inconsistent replay buffer in checkpoint"
        );
        let mut r = Replay::new(s.capacity, h.obs_dim, h.act_dim, 0);
        r.push(h);
        r.pos = s.pos;
        r.rng = s.rng;
        Ok(r)
    }

    /// Appends an episode's transitions, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transitions) {
        assert!(t.obs_dim == self.obs_dim && t.act_dim == self.act_dim, "transitions of another task");
        let (o, a) = (self.obs_dim, self.act_dim);
        for k in 0..t.len() {
            let i = self.pos;
            self.obs[i * o..(i + 1) * o].copy_from_slice(&t.obs[k * o..(k + 1) * o]);
            self.act[i * a..(i + 1) * a].copy_from_slice(&t.act[k * a..(k + 1) * a]);
            self.next_obs[i * o..(i + 1) * o].copy_from_slice(&t.next_obs[k * o..(k + 1) * o]);
            self.reward[i] = t.reward[k];
            self.terminated[i] = if t.terminated[k] { 1.0 } else { 0.0 };
            self.pos = (self.pos + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
        }
    }

    /// A uniform minibatch of `size` transitions (with replacement), as tensors on `device`.
    pub fn sample(&mut self, size: usize, device: Device) -> Batch {
        assert!(self.len > 0, "cannot sample an empty replay buffer");
        let (o, a) = (self.obs_dim, self.act_dim);
        let (mut obs, mut act, mut next) = (Vec::with_capacity(size * o), Vec::with_capacity(size * a), Vec::with_capacity(size * o));
        let (mut rew, mut term) = (Vec::with_capacity(size), Vec::with_capacity(size));
        for _ in 0..size {
            let i = (self.rng.uniform() * self.len as f64) as usize;
            obs.extend_from_slice(&self.obs[i * o..(i + 1) * o]);
            act.extend_from_slice(&self.act[i * a..(i + 1) * a]);
            next.extend_from_slice(&self.next_obs[i * o..(i + 1) * o]);
            rew.push(self.reward[i]);
            term.push(self.terminated[i]);
        }
        let t = |v: &[f32], w: usize| Tensor::from_slice(v).view([size as i64, w as i64]).to_device(device);
        let col = |v: &[f32]| Tensor::from_slice(v).to_device(device);
        Batch { obs: t(&obs, o), act: t(&act, a), reward: col(&rew), next_obs: t(&next, o), terminated: col(&term) }
    }
}

/// A replay buffer's checkpointed form: the transitions it holds, in slot order.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayState {
    pub capacity: usize,
    pub held: Transitions,
    /// Next slot to write.
    pub pos: usize,
    pub rng: NoiseRng,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode(n: usize, start: f32) -> Transitions {
        Transitions {
            obs_dim: 2,
            act_dim: 1,
            obs: (0..2 * n).map(|i| start + i as f32).collect(),
            act: (0..n).map(|i| start + i as f32).collect(),
            reward: (0..n).map(|i| start + i as f32).collect(),
            next_obs: (0..2 * n).map(|i| start + 2.0 + i as f32).collect(),
            terminated: (0..n).map(|i| i + 1 == n).collect(),
        }
    }

    #[test]
    fn ring_overwrites_oldest_and_samples_repeat_by_seed() {
        let mut r = Replay::new(5, 2, 1, 1);
        r.push(&episode(3, 0.0));
        r.push(&episode(4, 100.0));
        assert_eq!(r.len(), 5);
        // Slots now hold rewards 102, 103, 2, 100, 101 (positions 0..5).
        let mut held: Vec<f32> = r.reward.clone();
        held.sort_by(f32::total_cmp);
        assert_eq!(held, vec![2.0, 100.0, 101.0, 102.0, 103.0]);
        let a = r.sample(64, Device::Cpu);
        let mut r2 = Replay::new(5, 2, 1, 1);
        r2.push(&episode(3, 0.0));
        r2.push(&episode(4, 100.0));
        let b = r2.sample(64, Device::Cpu);
        assert_eq!(Vec::<f32>::try_from(&a.reward).unwrap(), Vec::<f32>::try_from(&b.reward).unwrap());
        // Rows stay together: the action of a sampled row equals its reward here.
        assert_eq!(Vec::<f32>::try_from(&a.act.view([-1])).unwrap(), Vec::<f32>::try_from(&a.reward).unwrap());
        let term = Vec::<f32>::try_from(&a.terminated).unwrap();
        let rew = Vec::<f32>::try_from(&a.reward).unwrap();
        for (t, r) in term.iter().zip(&rew) {
            assert_eq!(*t == 1.0, *r == 2.0 || *r == 103.0);
        }
    }
}
