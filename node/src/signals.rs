//! Stopping as a value: a [`Stop`] is asked for by SIGINT/SIGTERM (once [`install`]ed) or by
//! its owner ([`Stop::request`]), and whoever holds a clone checks it at its next safe point
//! (the learner after a checkpoint, a worker after its running episodes). A second signal of
//! either kind ends the process at once with status 130, by `_exit` (async-signal-safe: no
//! atexit handlers, no locks, whatever the process was doing when the signal came).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The exit status of a process ended by a second signal.
pub const SECOND_SIGNAL_STATUS: i32 = 130;

/// Whether a stop was asked for; clones share one flag.
#[derive(Clone, Debug, Default)]
pub struct Stop(Arc<AtomicBool>);

impl Stop {
    /// A stop that only [`Stop::request`] sets (tests, embedded runs).
    pub fn new() -> Self {
        Stop::default()
    }

    /// Asks for the stop.
    pub fn request(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    /// Whether the stop was asked for.
    pub fn requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// Installs the handlers of SIGINT and SIGTERM (once per process; again returns the same stop)
/// and returns the [`Stop`] they set.
pub fn install() -> std::io::Result<Stop> {
    static SIGNALS: OnceLock<Stop> = OnceLock::new();
    if let Some(stop) = SIGNALS.get() {
        return Ok(stop.clone());
    }
    let stop = Stop::new();
    for sig in [SIGINT, SIGTERM] {
        // The shutdown hook first: it only fires when the flag is already set, by an earlier
        // signal; then the hook that sets it. Both only touch an atomic, or call `_exit`.
        signal_hook::flag::register_conditional_shutdown(sig, SECOND_SIGNAL_STATUS, stop.0.clone())?;
        signal_hook::flag::register(sig, stop.0.clone())?;
    }
    Ok(SIGNALS.get_or_init(|| stop).clone())
}
