//! The replay buffer: a preallocated ring of `(s, a, r, s', terminated)` in f32, sampled
//! uniformly with its own seeded stream so that runs repeat, and the source of every
//! transition it holds (for the metrics' replay shares).

use aerl_proto::messages::Transitions;
use aerl_proto::noise::NoiseRng;
use tch::{Device, Tensor};

use crate::algo::sac::Minibatch;

/// Which rollouts a transition came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Source {
    /// A SAC phase's exploration episode.
    Exploration = 0,
    /// An RL individual (SAC actor + mutation).
    Rl = 1,
    /// An ES individual (ES mean + mutation).
    Es = 2,
    /// A crossover child (+ mutation).
    Cx = 3,
}

impl Source {
    /// The sources, in the order of [`Replay::shares`].
    pub const ALL: [Source; 4] = [Source::Exploration, Source::Rl, Source::Es, Source::Cx];
}

impl From<crate::algo::population::Kind> for Source {
    /// The source of a population individual's transitions.
    fn from(k: crate::algo::population::Kind) -> Self {
        use crate::algo::population::Kind;
        match k {
            Kind::Rl => Source::Rl,
            Kind::Es => Source::Es,
            Kind::Crossover => Source::Cx,
        }
    }
}

/// A fixed-capacity ring of transitions, each slot one row `[s | a | s' | r | terminated]`: a
/// minibatch's rows are random slots of a buffer far larger than the caches, and a row read
/// whole costs three or four cache lines where five separate arrays cost seven.
pub struct Replay {
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    /// `capacity` rows of [`Replay::width`] values.
    rows: Vec<f32>,
    /// Next slot to write.
    pos: usize,
    /// Transitions held (<= capacity).
    len: usize,
    /// The [`Source`] of each slot's transition, and how many of the held transitions came
    /// from each.
    sources: Vec<u8>,
    held_by: [usize; 4],
    rng: NoiseRng,
}

/// How many rows ahead of the one it copies [`Replay::sample`] asks for a row's cache lines:
/// enough misses in flight to hide the memory's latency, few enough for the core to track.
const PREFETCH_AHEAD: usize = 8;

impl Replay {
    /// An empty buffer of `capacity` transitions, sampling from the stream of `seed`.
    pub fn new(capacity: usize, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        Replay {
            capacity,
            obs_dim,
            act_dim,
            rows: vec![0.0; capacity * (2 * obs_dim + act_dim + 2)],
            pos: 0,
            len: 0,
            sources: vec![0; capacity],
            held_by: [0; 4],
            rng: NoiseRng::new(seed),
        }
    }

    /// Values in a slot's row: `s` and `s'` of `obs_dim`, `a` of `act_dim`, `r`, `terminated`.
    fn width(&self) -> usize {
        2 * self.obs_dim + self.act_dim + 2
    }

    /// Slot `i`'s row.
    fn row(&self, i: usize) -> &[f32] {
        let w = self.width();
        &self.rows[i * w..(i + 1) * w]
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds none.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The share of the held transitions that came from each [`Source`], in [`Source::ALL`]'s
    /// order (all 0 while empty).
    pub fn shares(&self) -> [f64; 4] {
        self.held_by.map(|n| if self.len == 0 { 0.0 } else { n as f64 / self.len as f64 })
    }

    /// The buffer's contents (the filled part, in slot order) and sampling stream, for a checkpoint.
    pub fn state(&self) -> ReplayState {
        let [obs, act, next_obs, reward, terminated] = self.gather(&(0..self.len).collect::<Vec<_>>());
        let terminated = terminated.iter().map(|&t| t == 1.0).collect();
        let held = Transitions { obs_dim: self.obs_dim, act_dim: self.act_dim, obs, act, reward, next_obs, terminated };
        let sources = self.sources[..self.len].to_vec();
        ReplayState { capacity: self.capacity, held, sources, pos: self.pos, rng: self.rng.clone() }
    }

    /// A buffer restored from [`Replay::state`].
    pub fn from_state(s: ReplayState) -> anyhow::Result<Self> {
        let h = &s.held;
        let n = h.len();
        anyhow::ensure!(
            n <= s.capacity
                && s.pos < s.capacity
                && h.obs.len() == n * h.obs_dim
                && h.next_obs.len() == n * h.obs_dim
                && h.act.len() == n * h.act_dim
                && h.terminated.len() == n
                && s.sources.len() == n
                && s.sources.iter().all(|&k| (k as usize) < Source::ALL.len()),
            "inconsistent replay buffer in checkpoint"
        );
        let mut r = Replay::new(s.capacity, h.obs_dim, h.act_dim, 0);
        r.push(h, Source::Exploration);
        r.sources[..n].copy_from_slice(&s.sources);
        r.held_by = [0; 4];
        s.sources.iter().for_each(|&k| r.held_by[k as usize] += 1);
        r.pos = s.pos;
        r.rng = s.rng;
        Ok(r)
    }

    /// Appends an episode's transitions from `source`, overwriting the oldest when full.
    pub fn push(&mut self, t: &Transitions, source: Source) {
        assert!(t.obs_dim == self.obs_dim && t.act_dim == self.act_dim, "transitions of another task");
        let (o, a, w) = (self.obs_dim, self.act_dim, self.width());
        for k in 0..t.len() {
            let row = &mut self.rows[self.pos * w..(self.pos + 1) * w];
            row[..o].copy_from_slice(&t.obs[k * o..(k + 1) * o]);
            row[o..o + a].copy_from_slice(&t.act[k * a..(k + 1) * a]);
            row[o + a..2 * o + a].copy_from_slice(&t.next_obs[k * o..(k + 1) * o]);
            row[2 * o + a] = t.reward[k];
            row[2 * o + a + 1] = if t.terminated[k] { 1.0 } else { 0.0 };
            if self.len == self.capacity {
                self.held_by[self.sources[self.pos] as usize] -= 1;
            }
            self.sources[self.pos] = source as u8;
            self.held_by[source as usize] += 1;
            self.pos = (self.pos + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
        }
    }

    /// A uniform minibatch of `size` transitions (with replacement), as tensors on `device`: the
    /// slots are drawn first, then gathered.
    pub fn sample(&mut self, size: usize, device: Device) -> Minibatch {
        let mut rng = self.rng.clone();
        let batch = self.sample_with(&mut rng, size, device);
        self.rng = rng;
        batch
    }

    /// [`Replay::sample`] with the slots drawn from `rng`, leaving the replay's own stream as it
    /// is (for draws that must not shift SAC's minibatches).
    pub fn sample_with(&self, rng: &mut NoiseRng, size: usize, device: Device) -> Minibatch {
        assert!(self.len > 0, "cannot sample an empty replay buffer");
        let slots: Vec<usize> = (0..size).map(|_| (rng.uniform() * self.len as f64) as usize).collect();
        let [obs, act, next_obs, reward, terminated] = self.gather(&slots);
        let (o, a) = (self.obs_dim as i64, self.act_dim as i64);
        let t = |v: &[f32], w: i64| Tensor::from_slice(v).view([size as i64, w]).to_device(device);
        let col = |v: &[f32]| Tensor::from_slice(v).to_device(device);
        Minibatch {
            obs: t(&obs, o),
            act: t(&act, a),
            reward: col(&reward),
            next_obs: t(&next_obs, o),
            terminated: col(&terminated),
        }
    }

    /// The rows of `slots`, field by field: `[s, a, s', r, terminated (0 or 1)]`, each row's cache
    /// lines asked for [`PREFETCH_AHEAD`] rows before it is copied.
    fn gather(&self, slots: &[usize]) -> [Vec<f32>; 5] {
        let (o, a, n) = (self.obs_dim, self.act_dim, slots.len());
        let mut fields = [n * o, n * a, n * o, n, n].map(Vec::with_capacity);
        for &i in slots.iter().take(PREFETCH_AHEAD) {
            self.prefetch(i);
        }
        for (k, &i) in slots.iter().enumerate() {
            if let Some(&ahead) = slots.get(k + PREFETCH_AHEAD) {
                self.prefetch(ahead);
            }
            let row = self.row(i);
            let [obs, act, next_obs, reward, terminated] = &mut fields;
            obs.extend_from_slice(&row[..o]);
            act.extend_from_slice(&row[o..o + a]);
            next_obs.extend_from_slice(&row[o + a..2 * o + a]);
            reward.push(row[2 * o + a]);
            terminated.push(row[2 * o + a + 1]);
        }
        fields
    }

    /// Asks the CPU to bring slot `i`'s row into its caches (a hint: no effect on any value).
    #[inline]
    fn prefetch(&self, i: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            let row = self.row(i);
            // One hint per 64-byte line the row touches, the last line included.
            let (first, last) = (row.as_ptr() as usize / 64, (row.as_ptr() as usize + 4 * row.len() - 1) / 64);
            for line in first..=last {
                // SAFETY: a prefetch only hints; the address lies within the row (its first
                // line's start clamped to the row's first value).
                unsafe {
                    std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                        (line * 64).max(row.as_ptr() as usize) as *const i8,
                    )
                };
            }
        }
    }
}

/// A replay buffer's checkpointed form: the transitions it holds, in slot order.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReplayState {
    pub capacity: usize,
    pub held: Transitions,
    /// The [`Source`] of each held transition (as `u8`), in slot order.
    pub sources: Vec<u8>,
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
        r.push(&episode(3, 0.0), Source::Rl);
        r.push(&episode(4, 100.0), Source::Exploration);
        assert_eq!(r.len(), 5);
        // The second episode overwrote two of the first's three transitions.
        assert_eq!(r.shares(), [0.8, 0.2, 0.0, 0.0]);
        // Slots now hold rewards 102, 103, 2, 100, 101 (positions 0..5).
        let mut held: Vec<f32> = r.state().held.reward;
        held.sort_by(f32::total_cmp);
        assert_eq!(held, vec![2.0, 100.0, 101.0, 102.0, 103.0]);
        let a = r.sample(64, Device::Cpu);
        let mut r2 = Replay::new(5, 2, 1, 1);
        r2.push(&episode(3, 0.0), Source::Rl);
        r2.push(&episode(4, 100.0), Source::Exploration);
        let b = r2.sample(64, Device::Cpu);
        assert_eq!(Vec::<f32>::try_from(&a.reward).unwrap(), Vec::<f32>::try_from(&b.reward).unwrap());
        // Rows stay together: the action of a sampled row equals its reward here.
        assert_eq!(Vec::<f32>::try_from(&a.act.view([-1])).unwrap(), Vec::<f32>::try_from(&a.reward).unwrap());
        let term = Vec::<f32>::try_from(&a.terminated).unwrap();
        let rew = Vec::<f32>::try_from(&a.reward).unwrap();
        for (t, r) in term.iter().zip(&rew) {
            assert_eq!(*t == 1.0, *r == 2.0 || *r == 103.0);
        }
        // And the states: transition k of the episode from `start` has s = (start + 2k, start +
        // 2k + 1), s' = s + 2, and reward start + k.
        let (obs, next) =
            (Vec::<f32>::try_from(&a.obs.view([-1])).unwrap(), Vec::<f32>::try_from(&a.next_obs.view([-1])).unwrap());
        for (row, &r) in rew.iter().enumerate() {
            let start = if r >= 100.0 { 100.0 } else { 0.0 };
            let s0 = start + 2.0 * (r - start);
            assert_eq!(&obs[2 * row..2 * row + 2], &[s0, s0 + 1.0], "s of row {row}");
            assert_eq!(&next[2 * row..2 * row + 2], &[s0 + 2.0, s0 + 3.0], "s' of row {row}");
        }
    }

    /// A buffer restored from its checkpointed state holds the same transitions in the same
    /// slots, writes its next slot where the original would, and samples what it would.
    #[test]
    fn a_restored_buffer_continues_the_original() {
        let mut r = Replay::new(5, 2, 1, 3);
        r.push(&episode(3, 0.0), Source::Cx);
        r.push(&episode(1, 100.0), Source::Es);
        let _ = r.sample(7, Device::Cpu);
        let mut restored = Replay::from_state(r.state()).unwrap();
        assert_eq!(restored.state(), r.state());
        assert_eq!(restored.shares(), r.shares());
        for b in [&mut r, &mut restored] {
            b.push(&episode(2, 50.0), Source::Rl);
        }
        assert_eq!(restored.state(), r.state());
        // Full now: one Cx transition overwritten by the second Rl one.
        assert_eq!(restored.shares(), [0.0, 0.4, 0.2, 0.4]);
        let rewards = |b: &mut Replay| Vec::<f32>::try_from(&b.sample(32, Device::Cpu).reward).unwrap();
        assert_eq!(rewards(&mut restored), rewards(&mut r));
    }
}
