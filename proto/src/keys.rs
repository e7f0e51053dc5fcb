//! Zenoh key expressions, namespaced by run id (a learner process) and worker id.
//!
//! - `aerl/workers/<worker>/<version>/<env set>/<slots>`: a worker's liveliness token; the
//!   learner learns the worker set from these.
//! - `aerl/<run>/task/<worker>`: tasks the learner hands to one worker (only learners put here).
//! - `aerl/<run>/result/<worker>`: that worker's results (only workers put here).
//! - `aerl/<run>/blob/<blob id>`: blobs, served by the learner's queryable, fetched by workers.
//!
//! Run and worker ids are short lowercase ASCII words (`[a-z0-9-]`), so that they can never
//! hold key-expression syntax.

use crate::messages::BlobId;

/// First chunk of every key.
pub const ROOT: &str = "aerl";

/// Whether `id` may be a run or worker id: 1 to 64 characters of `[a-z0-9-]`.
pub fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len()) && id.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-')
}

/// What a worker advertises in its liveliness token.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WorkerAd {
    pub worker: String,
    pub version: u32,
    pub env_set: u64,
    /// Rollouts it runs at once.
    pub slots: usize,
}

impl WorkerAd {
    /// The liveliness token key.
    pub fn key(&self) -> String {
        format!("{ROOT}/workers/{}/v{}/{:016x}/{}", self.worker, self.version, self.env_set, self.slots)
    }

    /// Reads a liveliness key back; `None` if it is not a worker token.
    pub fn parse(key: &str) -> Option<WorkerAd> {
        let parts: Vec<&str> = key.split('/').collect();
        let [ROOT, "workers", worker, version, env_set, slots] = parts.as_slice() else { return None };
        let ad = WorkerAd {
            worker: worker.to_string(),
            version: version.strip_prefix('v')?.parse().ok()?,
            env_set: u64::from_str_radix(env_set, 16).ok()?,
            slots: slots.parse().ok()?,
        };
        (valid_id(worker) && (1..=1024).contains(&ad.slots)).then_some(ad)
    }
}

/// Every worker's liveliness token.
pub fn all_workers() -> String {
    format!("{ROOT}/workers/**")
}

/// Where the learner of `run` puts tasks for `worker`.
pub fn task(run: &str, worker: &str) -> String {
    format!("{ROOT}/{run}/task/{worker}")
}

/// What a worker subscribes to: its tasks from any run.
pub fn tasks_of(worker: &str) -> String {
    format!("{ROOT}/*/task/{worker}")
}

/// Where `worker` puts its results for `run`.
pub fn result(run: &str, worker: &str) -> String {
    format!("{ROOT}/{run}/result/{worker}")
}

/// What the learner of `run` subscribes to: every worker's results.
pub fn results(run: &str) -> String {
    format!("{ROOT}/{run}/result/*")
}

/// The key of one blob of `run`.
pub fn blob(run: &str, id: BlobId) -> String {
    format!("{ROOT}/{run}/blob/{id}")
}

/// What the learner of `run` serves: all its blobs.
pub fn blobs(run: &str) -> String {
    format!("{ROOT}/{run}/blob/*")
}

/// The run id in a key of the form `aerl/<run>/...`.
pub fn run_of(key: &str) -> Option<&str> {
    let mut parts = key.split('/');
    (parts.next() == Some(ROOT)).then(|| parts.next()).flatten().filter(|r| valid_id(r))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worker_tokens_round_trip() {
        let ad = WorkerAd { worker: "w-3f".into(), version: 1, env_set: 0xdead_beef, slots: 4 };
        assert_eq!(WorkerAd::parse(&ad.key()), Some(ad));
        for bad in [
            "aerl/workers/w/v1/00000000deadbeef",
            "aerl/workers/W/v1/00000000deadbeef/4",
            "aerl/workers/w/1/00000000deadbeef/4",
            "aerl/workers/w/v1/xyz/4",
            "aerl/workers/w/v1/00000000deadbeef/0",
            "aerl/run/task/w",
        ] {
            assert_eq!(WorkerAd::parse(bad), None, "{bad}");
        }
    }

    #[test]
    fn ids_and_runs() {
        assert!(valid_id("run-0a") && !valid_id("") && !valid_id("a/b") && !valid_id("*") && !valid_id("A"));
        assert_eq!(run_of(&task("r1", "w1")), Some("r1"));
        assert_eq!(run_of("aerl/**/task/w"), None);
        assert_eq!(run_of("other/r1/task"), None);
    }
}
