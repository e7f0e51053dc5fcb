//! The messages between learner and workers, and the checks every receiver runs on them.
//!
//! Per generation the learner publishes each distinct blob once, content-addressed (workers
//! fetch the ones they miss and cache them): the ES mean and the SAC actor. Then it sends small
//! [`TaskSpec`]s that name a base, as a [`Recipe`] over blobs (a crossover child is its elite,
//! the mean and a mask seed), and a mutation. A worker builds the base and
//! `base + sign * lambda * eps(noise_seed)` itself, rolls out one episode and answers with a
//! [`TaskResult`]. Everything a result depends on is in the task, so a re-issued task gives the
//! same result on any worker.
//!
//! On the wire every message is `(PROTOCOL_VERSION, run id, body)` in the [`crate::codec`]
//! encoding; [`decode`] reads the version before anything else so that a message of another
//! version is refused as such, not as garbage.

use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::PROTOCOL_VERSION;
use crate::codec::{self, CodecError};
use crate::layout::PolicyLayout;
use crate::recipe::Recipe;

/// Episodes end at this many steps (Gymnasium's `TimeLimit` for the v5 MuJoCo tasks).
pub const MAX_EPISODE_STEPS: u32 = 1000;

/// Largest task message, in bytes (a task is ~100 bytes).
pub const MAX_TASK_BYTES: usize = 4 << 10;
/// Largest blob message: a network of 1024x1024 hidden units on a 400-dim task fits.
pub const MAX_BLOB_BYTES: usize = 16 << 20;
/// Largest result message: 1,000 transitions of a 400-dim observation fit.
pub const MAX_RESULT_BYTES: usize = 8 << 20;

/// How actions are chosen during a rollout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Mode {
    /// `tanh(mean)` of the individual (population evaluation).
    Deterministic,
    /// tanh-Gaussian samples of the SAC actor (exploration episodes; blob must be an actor blob).
    Stochastic,
    /// Uniform random actions in the bounds (SAC warm-up before `start_steps`; blob ignored).
    Random,
}

/// Transitions of one episode, structure-of-arrays, `f32`. `act` is the normalised action in
/// [-1, 1] (before scaling to the task's bounds), as the SAC actor produces it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transitions {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `len * obs_dim` states `s`.
    pub obs: Vec<f32>,
    /// `len * act_dim` actions `a`.
    pub act: Vec<f32>,
    /// `len` rewards `r`.
    pub reward: Vec<f32>,
    /// `len * obs_dim` next states `s'`.
    pub next_obs: Vec<f32>,
    /// `len` flags: `s'` is terminal (not a truncation).
    pub terminated: Vec<bool>,
}

impl Transitions {
    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.reward.len()
    }
    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }
}

/// Content address of a blob: XXH3-128 of its little-endian `f32` bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct BlobId(pub u128);

impl BlobId {
    /// The address of `values`.
    pub fn of(values: &[f32]) -> Self {
        BlobId(xxhash_rust::xxh3::xxh3_128(&codec::le_bytes(values)))
    }

    /// The address under which a worker caches what `recipe` builds for `layout` (the hash of
    /// both, encoded; a domain of its own, apart from the blobs' values).
    pub fn of_recipe(recipe: &Recipe<BlobId>, layout: &PolicyLayout) -> Result<Self, CodecError> {
        Ok(BlobId(xxhash_rust::xxh3::xxh3_128(&codec::encode(&("recipe", recipe, layout))?)))
    }
}

impl std::fmt::Display for BlobId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:032x}", self.0)
    }
}

impl std::str::FromStr for BlobId {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s.len() != 32 {
            return Err(format!("blob id {s:?} is not 32 hex digits"));
        }
        u128::from_str_radix(s, 16).map(BlobId).map_err(|_| format!("blob id {s:?} is not 32 hex digits"))
    }
}

/// A base parameter vector: an individual, or a SAC actor blob (see [`crate::layout`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Blob {
    pub id: BlobId,
    /// On the wire as one byte string (see [`codec::f32_bytes`]).
    #[serde(with = "crate::codec::f32_bytes")]
    pub values: Vec<f32>,
}

/// One rollout to run. `id` is unique within the run; re-issuing a task re-sends the same spec.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    pub id: u64,
    /// Gymnasium id of the environment, e.g. `HalfCheetah-v5`.
    pub env: String,
    /// Identity of the worker's task implementations the learner expects (see the worker's
    /// `env_set_id`): a worker with other physics would break reproducibility.
    pub env_set: u64,
    pub layout: PolicyLayout,
    /// The base parameters: a blob, or how to make them from blobs.
    pub base: Recipe<BlobId>,
    /// The episode to run of the policy made from the base.
    pub episode: Episode,
}

/// One episode of a policy made from a base `b`: `theta = b + s * lambda * eps(noise_seed)`,
/// its actions chosen by `mode`, from the episode seed `env_seed`. The same settings travel in a
/// [`TaskSpec`] and drive the worker's rollout. (On the wire its fields follow the task's
/// others in this order, as they always have.)
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// Seed of the mutation noise `eps`.
    pub noise_seed: u64,
    /// Mirror sign `s`, +1 or -1.
    pub sign: f32,
    /// Mutation rate `lambda`; 0 runs the base as it is.
    pub lambda: f32,
    /// How actions are chosen.
    pub mode: Mode,
    /// Seed of the episode: the reset noise, and the action noise of `Stochastic`/`Random`.
    pub env_seed: u64,
    /// Whether to return the transitions.
    pub record: bool,
}

impl Episode {
    /// An episode of the base as it is (no mutation).
    pub fn unmutated(mode: Mode, env_seed: u64, record: bool) -> Self {
        Episode { noise_seed: 0, sign: 1.0, lambda: 0.0, mode, env_seed, record }
    }
}

/// A worker's answer to one task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskResult {
    pub task: u64,
    /// The worker that ran it (for logs).
    pub worker: String,
    pub outcome: Outcome,
}

/// What became of a task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Outcome {
    /// The episode ran.
    Done {
        /// Episode return.
        fitness: f64,
        steps: u32,
        /// Ended by termination, not the time limit.
        terminated: bool,
        transitions: Option<Transitions>,
        /// Wall-clock seconds the worker spent on the task (utilisation accounting only).
        seconds: f32,
    },
    /// The worker cannot run this task (unknown environment, another environment set, a blob that does
    /// not fit); another worker may.
    Refused { reason: String },
}

/// Why a received message was rejected; each has a metrics counter of its own.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error("protocol version {got}, this side speaks {PROTOCOL_VERSION}")]
    Version { got: u32 },
    #[error("message of run {got:?}, this is run {want:?}")]
    OtherRun { got: String, want: String },
    #[error("invalid content: {0}")]
    Invalid(String),
}

impl WireError {
    /// Short name for counters and logs: `malformed`, `oversized`, `version`, `run`, `invalid`.
    pub fn kind(&self) -> &'static str {
        match self {
            WireError::Codec(CodecError::TooLarge { .. }) => "oversized",
            WireError::Codec(_) => "malformed",
            WireError::Version { .. } => "version",
            WireError::OtherRun { .. } => "run",
            WireError::Invalid(_) => "invalid",
        }
    }
}

/// Encodes `body` as a message of `run`.
pub fn encode<T: Serialize>(run: &str, body: &T) -> Result<Vec<u8>, CodecError> {
    codec::encode(&(PROTOCOL_VERSION, run, body))
}

/// Decodes a message of at most `limit` bytes; refuses another protocol version first, then
/// anything malformed, then a message of a run other than `run` (`None`: any run, which is
/// returned with the body).
pub fn decode<T: DeserializeOwned>(bytes: &[u8], limit: usize, run: Option<&str>) -> Result<(String, T), WireError> {
    if bytes.len() > limit {
        return Err(CodecError::TooLarge { len: bytes.len(), limit }.into());
    }
    let version = bincode::serde::decode_from_slice::<u32, _>(bytes, bincode::config::standard())
        .map_err(|e| CodecError::Malformed(e.to_string()))?
        .0;
    if version != PROTOCOL_VERSION {
        return Err(WireError::Version { got: version });
    }
    let (_, got, body): (u32, String, T) = codec::decode(bytes, limit)?;
    match run {
        Some(want) if want != got => Err(WireError::OtherRun { got, want: want.to_string() }),
        _ => Ok((got, body)),
    }
}

impl TaskSpec {
    /// The length a base must have for this task's mode: the actor blob for `Stochastic`, an
    /// individual or an actor blob otherwise.
    pub fn base_fits(&self, len: usize) -> bool {
        let l = self.layout;
        match self.episode.mode {
            Mode::Stochastic => len == l.actor_len(),
            _ => len == l.individual_len() || len == l.actor_len(),
        }
    }

    /// Checks the fields a receiver cannot trust: sign, lambda, layout size, the base's recipe.
    pub fn check(&self) -> Result<(), WireError> {
        let bad = |m: String| Err(WireError::Invalid(m));
        let e = &self.episode;
        if e.sign != 1.0 && e.sign != -1.0 {
            return bad(format!("task {}: sign must be +1 or -1, got {}", self.id, e.sign));
        }
        if !e.lambda.is_finite() || e.lambda < 0.0 {
            return bad(format!("task {}: lambda must be finite and >= 0, got {}", self.id, e.lambda));
        }
        let l = self.layout;
        let dims_ok = (1..=4096).contains(&l.obs_dim) && (1..=256).contains(&l.act_dim);
        if !dims_ok || l.hidden.iter().any(|h| !(1..=4096).contains(h)) || l.actor_len() * 4 > MAX_BLOB_BYTES {
            return bad(format!("task {}: policy layout {l:?} is out of range", self.id));
        }
        self.base.check().map_err(|e| WireError::Invalid(format!("task {}: {e}", self.id)))
    }
}

impl Outcome {
    /// Checks a `Done` outcome against the task it answers: finite fitness, a step count within
    /// the episode limit, and, when transitions were asked for, exactly `steps` finite
    /// transitions of the task's dimensions with actions in [-1, 1]. The replay buffer only ever
    /// sees transitions that passed this check.
    pub fn check(&self, task: &TaskSpec) -> Result<(), WireError> {
        let Outcome::Done { fitness, steps, transitions, seconds, .. } = self else { return Ok(()) };
        let bad = |m: String| Err(WireError::Invalid(format!("result of task {}: {m}", task.id)));
        if !fitness.is_finite() {
            return bad(format!("fitness {fitness} is not finite"));
        }
        if !(seconds.is_finite() && *seconds >= 0.0) {
            return bad(format!("{seconds} seconds of work"));
        }
        if *steps == 0 || *steps > MAX_EPISODE_STEPS {
            return bad(format!("{steps} steps; an episode has 1..={MAX_EPISODE_STEPS}"));
        }
        match (task.episode.record, transitions) {
            (false, None) => Ok(()),
            (false, Some(_)) => bad("transitions that were not asked for".into()),
            (true, None) => bad("no transitions, though they were asked for".into()),
            (true, Some(t)) => {
                let (o, a, n) = (task.layout.obs_dim, task.layout.act_dim, *steps as usize);
                if t.obs_dim != o || t.act_dim != a {
                    return bad(format!("transitions of dims ({}, {}), the task has ({o}, {a})", t.obs_dim, t.act_dim));
                }
                let lens = [t.obs.len(), t.next_obs.len(), t.act.len(), t.reward.len(), t.terminated.len()];
                if lens != [n * o, n * o, n * a, n, n] {
                    return bad(format!("transition arrays of lengths {lens:?} do not hold {n} steps"));
                }
                let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
                if !(finite(&t.obs) && finite(&t.next_obs) && finite(&t.reward)) {
                    return bad("non-finite values in the transitions".into());
                }
                if !t.act.iter().all(|x| x.is_finite() && (-1.0..=1.0).contains(x)) {
                    return bad("actions outside [-1, 1] in the transitions".into());
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(record: bool) -> TaskSpec {
        TaskSpec {
            id: 9,
            env: "Hopper-v5".into(),
            env_set: 1,
            layout: PolicyLayout { obs_dim: 3, act_dim: 2, hidden: [4, 4] },
            base: Recipe::crossover(
                Recipe::blob(BlobId::of(&[1.0, 2.0])).mutated(3, 0.02),
                Recipe::blob(BlobId::of(&[3.0])),
                4,
            ),
            episode: Episode {
                noise_seed: 5,
                sign: -1.0,
                lambda: 0.01,
                mode: Mode::Deterministic,
                env_seed: 7,
                record,
            },
        }
    }

    fn done(steps: u32, t: Option<Transitions>) -> Outcome {
        Outcome::Done { fitness: 1.5, steps, terminated: false, transitions: t, seconds: 0.1 }
    }

    fn transitions(n: usize) -> Transitions {
        Transitions {
            obs_dim: 3,
            act_dim: 2,
            obs: vec![0.1; 3 * n],
            act: vec![0.5; 2 * n],
            reward: vec![1.0; n],
            next_obs: vec![0.2; 3 * n],
            terminated: vec![false; n],
        }
    }

    #[test]
    fn round_trip_and_refusals() {
        let s = spec(false);
        let bytes = encode("run-a", &s).unwrap();
        let (run, back): (String, TaskSpec) = decode(&bytes, MAX_TASK_BYTES, Some("run-a")).unwrap();
        assert_eq!((run.as_str(), &back), ("run-a", &s));
        assert!(matches!(decode::<TaskSpec>(&bytes, MAX_TASK_BYTES, Some("run-b")), Err(WireError::OtherRun { .. })));
        assert!(matches!(decode::<TaskSpec>(&bytes, 10, None), Err(WireError::Codec(CodecError::TooLarge { .. }))));
        let other = codec::encode(&(PROTOCOL_VERSION + 1, "run-a", &s)).unwrap();
        assert!(
            matches!(decode::<TaskSpec>(&other, MAX_TASK_BYTES, None), Err(WireError::Version { got }) if got == PROTOCOL_VERSION + 1)
        );
        // A task is not a result.
        assert!(decode::<TaskResult>(&bytes, MAX_TASK_BYTES, None).is_err());
        for n in 0..bytes.len() {
            assert!(decode::<TaskSpec>(&bytes[..n], MAX_TASK_BYTES, None).is_err(), "prefix of {n} bytes accepted");
        }
    }

    #[test]
    fn blob_ids_address_content() {
        let a = BlobId::of(&[1.0, 2.0, 3.0]);
        assert_eq!(a, BlobId::of(&[1.0, 2.0, 3.0]));
        assert_ne!(a, BlobId::of(&[1.0, 2.0, 3.0000002]));
        assert_ne!(BlobId::of(&[0.0]), BlobId::of(&[-0.0]));
        // The address is the hash of the values' little-endian byte string.
        let long: Vec<f32> = (0..2500).map(|i| i as f32 * 0.5).collect();
        let bytes: Vec<u8> = long.iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(BlobId::of(&long).0, xxhash_rust::xxh3::xxh3_128(&bytes));
        assert_eq!(a.to_string().parse::<BlobId>().unwrap(), a);
        assert!("xyz".parse::<BlobId>().is_err());
    }

    /// A blob crosses the wire as its values' bytes: every value back bit for bit (negative
    /// zero, a NaN's payload, subnormals), and a byte string that is not whole values, or any
    /// prefix of the message, refused.
    #[test]
    fn blobs_cross_the_wire_bit_for_bit() {
        let mut values: Vec<f32> = (0..1001).map(|i| (i as f32 * 0.37).sin() * 1e3).collect();
        values.extend([-0.0, f32::from_bits(0x7fc0_1234), f32::from_bits(1), f32::MAX, f32::NEG_INFINITY]);
        let blob = Blob { id: BlobId::of(&values), values };
        let bytes = encode("run-a", &blob).unwrap();
        assert!(bytes.len() < 4 * blob.values.len() + 64, "{} bytes for {} values", bytes.len(), blob.values.len());
        let (_, back): (String, Blob) = decode(&bytes, MAX_BLOB_BYTES, Some("run-a")).unwrap();
        assert_eq!(back.id, blob.id);
        assert_eq!(
            back.values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            blob.values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(BlobId::of(&back.values), blob.id);
        for n in [0, 1, 17, bytes.len() / 2, bytes.len() - 1] {
            assert!(decode::<Blob>(&bytes[..n], MAX_BLOB_BYTES, None).is_err(), "prefix of {n} bytes accepted");
        }
        // Three values and two bytes: no whole number of f32s.
        let ragged = codec::encode(&(PROTOCOL_VERSION, "run-a", blob.id, serde_bytes_of(&[0u8; 14]))).unwrap();
        let err = decode::<Blob>(&ragged, MAX_BLOB_BYTES, None).unwrap_err().to_string();
        assert!(err.contains("14 bytes are not a whole number of f32 values"), "{err}");
    }

    /// A byte string in serde's bytes form.
    fn serde_bytes_of(bytes: &[u8]) -> impl Serialize + '_ {
        struct Bytes<'a>(&'a [u8]);
        impl Serialize for Bytes<'_> {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_bytes(self.0)
            }
        }
        Bytes(bytes)
    }

    #[test]
    fn outcome_checks() {
        assert!(done(10, None).check(&spec(false)).is_ok());
        assert!(done(10, Some(transitions(10))).check(&spec(true)).is_ok());
        assert!(done(0, None).check(&spec(false)).is_err());
        assert!(done(1001, None).check(&spec(false)).is_err());
        assert!(done(10, None).check(&spec(true)).is_err());
        assert!(done(10, Some(transitions(10))).check(&spec(false)).is_err());
        assert!(done(9, Some(transitions(10))).check(&spec(true)).is_err());
        let nan = Outcome::Done { fitness: f64::NAN, steps: 10, terminated: false, transitions: None, seconds: 0.1 };
        assert!(nan.check(&spec(false)).is_err());
        let inf =
            Outcome::Done { fitness: f64::INFINITY, steps: 10, terminated: false, transitions: None, seconds: 0.1 };
        assert!(inf.check(&spec(false)).is_err());
        let mut t = transitions(10);
        t.next_obs[4] = f32::NAN;
        assert!(done(10, Some(t)).check(&spec(true)).is_err());
        let mut t = transitions(10);
        t.act[0] = 1.5;
        assert!(done(10, Some(t)).check(&spec(true)).is_err());
        let mut t = transitions(10);
        t.reward[3] = f32::NEG_INFINITY;
        assert!(done(10, Some(t)).check(&spec(true)).is_err());
    }

    #[test]
    fn task_checks() {
        assert!(spec(false).check().is_ok());
        let mut s = spec(false);
        s.episode.sign = 0.5;
        assert!(s.check().is_err());
        let mut s = spec(false);
        s.episode.lambda = f32::NAN;
        assert!(s.check().is_err());
        let mut s = spec(false);
        s.layout.hidden = [1 << 20, 4];
        assert!(s.check().is_err());
        let mut s = spec(false);
        s.base.steps.pop();
        assert!(s.check().unwrap_err().to_string().contains("leave 2 vectors"));
    }
}
