//! The Zenoh configuration both processes build the same way: a config file when one is given
//! (clusters: TLS, access control; see `deploy/`), otherwise a plain TCP one; multicast
//! scouting is always off, so a session only ever talks to the endpoints it is told, and Zenoh
//! reassembles no message larger than the protocol's own limit for what this process receives.

use std::path::Path;

/// Zenoh's role for this process.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// The learner's own session: the router workers connect to (a config file may make it a
    /// client of a `zenohd` router instead).
    Router,
    /// A worker.
    Client,
}

/// Room for Zenoh's own framing and the key above a message's payload.
const FRAMING_HEADROOM: usize = 64 << 10;

impl Role {
    /// The largest message this process may receive: a learner results, a worker blobs (its tasks
    /// are smaller). Zenoh drops a larger one before it is reassembled (its default is 1 GiB).
    pub fn max_message_bytes(self) -> usize {
        use aerl_proto::messages::{MAX_BLOB_BYTES, MAX_RESULT_BYTES};
        FRAMING_HEADROOM
            + match self {
                Role::Router => MAX_RESULT_BYTES,
                Role::Client => MAX_BLOB_BYTES,
            }
    }
}

/// A Zenoh config: `file` if given (its mode and endpoints kept unless `connect`/`listen` are
/// given too), else `role` with the `connect` and `listen` endpoints.
pub fn config(file: Option<&Path>, role: Role, connect: &[String], listen: &[String]) -> anyhow::Result<zenoh::Config> {
    let err = |what: &str, e: zenoh::Error| anyhow::anyhow!("Zenoh config: {what}: {e}");
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f)
            .map_err(|e| anyhow::anyhow!("cannot read the Zenoh config {}: {e}", f.display()))?,
        None => {
            let mut c = zenoh::Config::default();
            let mode = match role {
                Role::Router => "\"router\"",
                Role::Client => "\"client\"",
            };
            c.insert_json5("mode", mode).map_err(|e| err("mode", e))?;
            // A client keeps trying to reach its router rather than giving up at start.
            if role == Role::Client {
                c.insert_json5("connect/timeout_ms", "-1").map_err(|e| err("connect/timeout_ms", e))?;
                c.insert_json5(
                    "connect/retry",
                    "{period_init_ms: 200, period_max_ms: 2000, period_increase_factor: 2}",
                )
                .map_err(|e| err("connect/retry", e))?;
            }
            c
        }
    };
    c.insert_json5("scouting/multicast/enabled", "false").map_err(|e| err("scouting/multicast/enabled", e))?;
    c.insert_json5("transport/link/rx/max_message_size", &role.max_message_bytes().to_string())
        .map_err(|e| err("transport/link/rx/max_message_size", e))?;
    let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
    if !connect.is_empty() {
        c.insert_json5("connect/endpoints", &list(connect))
            .map_err(|e| err(&format!("connect endpoints {connect:?}"), e))?;
    }
    if !listen.is_empty() {
        c.insert_json5("listen/endpoints", &list(listen))
            .map_err(|e| err(&format!("listen endpoints {listen:?}"), e))?;
    }
    Ok(c)
}

/// A fresh id for a run or a worker: `prefix` and 12 hex digits from the clock, the pid and an
/// address, mixed (valid as a key chunk, see `aerl_proto::keys::valid_id`).
pub fn fresh_id(prefix: char) -> String {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    let local = 0u8;
    let mix = t ^ (std::process::id() as u64).rotate_left(40) ^ (&local as *const u8 as u64).rotate_left(20);
    format!("{prefix}{:012x}", aerl_proto::noise::derive_seed(mix, 0x5eed) & 0xffff_ffff_ffff)
}

/// Logs to stderr: human-readable (coloured on a terminal) or JSON lines; `RUST_LOG` filters,
/// by default `info` with Zenoh's and MuJoCo's chatter at `warn`.
pub fn init_logs(json: bool) {
    use std::io::IsTerminal;
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info,zenoh=warn,mujoco=warn".into());
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    if json {
        builder.json().init();
    } else {
        builder.with_ansi(std::io::stderr().is_terminal()).init();
    }
}
