//! SIGINT/SIGTERM as a flag: the first signal asks the process to stop at its next safe point
//! (the learner after a checkpoint, a worker after its running episodes); a second signal of
//! either kind ends the process at once with status 130, by `_exit` (async-signal-safe: no
//! atexit handlers, no locks, whatever the process was doing when the signal came).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use signal_hook::consts::{SIGINT, SIGTERM};

/// The exit status of a process ended by a second signal.
pub const SECOND_SIGNAL_STATUS: i32 = 130;

static STOP: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    STOP.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Installs the handlers of SIGINT and SIGTERM (once per process; again is a no-op).
pub fn install() -> std::io::Result<()> {
    static INSTALLED: OnceLock<()> = OnceLock::new();
    if INSTALLED.get().is_some() {
        return Ok(());
    }
    for sig in [SIGINT, SIGTERM] {
        // The shutdown hook first: it only fires when the flag is already set, by an earlier
        // signal; then the hook that sets it. Both only touch an atomic, or call `_exit`.
        signal_hook::flag::register_conditional_shutdown(sig, SECOND_SIGNAL_STATUS, flag().clone())?;
        signal_hook::flag::register(sig, flag().clone())?;
    }
    let _ = INSTALLED.set(());
    Ok(())
}

/// Whether a stop was asked for.
pub fn stop_requested() -> bool {
    flag().load(Ordering::SeqCst)
}
