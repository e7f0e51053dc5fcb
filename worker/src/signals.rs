//! SIGINT/SIGTERM as a flag: the first signal asks the process to stop at its next safe point
//! (the learner after a checkpoint, a worker after its running episodes); a second signal of
//! either kind ends the process at once.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// Installs the handlers of SIGINT and SIGTERM.
pub fn install() -> std::io::Result<()> {
    extern "C" fn on_signal(_: i32) {
        if STOP.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    }
    for sig in [2, 15] {
        // SAFETY: the handler only touches an atomic and may exit the process.
        let r = unsafe { libc_signal(sig, on_signal as extern "C" fn(i32) as usize) };
        if r == usize::MAX {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// Whether a stop was asked for.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

unsafe extern "C" {
    #[link_name = "signal"]
    fn libc_signal(signum: i32, handler: usize) -> usize;
}
