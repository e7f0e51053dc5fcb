//! The SAC update's second thread: a [`Helper`] that lives as long as its learner and runs the
//! halves of [`join`]s it is sent, one at a time. An update's independent halves (the actor on
//! `s` and on `s'`, the two target critics, each critic's fit and step, each critic's `dQ/da`,
//! two products of the actor's backward, the halves of an Adam step) run on this thread and on
//! the helper at once. Torch runs single-threaded in the learner, so each half is the same
//! operations wherever it runs, and a run's bits do not depend on whether there is a helper.

use std::sync::{Arc, Mutex, mpsc};

/// A half of a [`join`] sent to the helper: whichever thread takes it first runs it.
pub(super) type Half = Arc<Mutex<Option<Box<dyn FnOnce() + Send>>>>;

/// The second thread. A thread spawned per half would cost about as much as a small product.
pub struct Helper {
    pub(super) jobs: mpsc::Sender<Half>,
}

impl Helper {
    /// The smallest product of the two hidden widths for which the update runs on two threads.
    /// A join costs a wake-up of the other core (up to ~0.2 ms on a virtual machine), so small
    /// networks are faster on one: measured with `bench_sac --hidden`, two threads took 1.7x as
    /// long at 64 wide, as long at 128, and 0.6-0.7x as long at 192 and 256.
    pub const MIN_WIDTHS: usize = 160 * 160;

    /// How long a side of a [`join`] polls for the other before it sleeps: a short half often
    /// ends within it, so that its partner need not wake a sleeping core (tens of microseconds
    /// on a virtual machine). It yields the core while it polls, and it is short, because a
    /// worker process may share the machine: a longer poll there holds the core that the other
    /// side, or the worker, is waiting for.
    const SPIN: std::time::Duration = std::time::Duration::from_micros(100);

    /// Starts the thread; it ends when the learner drops the helper.
    pub fn new() -> Self {
        let (jobs, queue) = mpsc::channel::<Half>();
        std::thread::Builder::new()
            .name("sac-helper".into())
            .spawn(move || {
                // OpenMP's and MKL's thread counts are per thread: without this, a product
                // that reaches MKL before any other torch operation on this thread runs on the
                // default count, starting a team of OpenMP threads that then also slows every
                // later parallel region in the process (libgomp stops spinning once it
                // manages more threads than there are cores).
                tch::set_num_threads(1);
                while let Ok(half) = Helper::wait(&queue) {
                    // Empty when the learner's thread took it back (see `join`).
                    let job = half.lock().expect("a half is never taken mid-panic").take();
                    if let Some(job) = job {
                        job()
                    }
                }
            })
            .expect("cannot start the SAC update's second thread");
        Helper { jobs }
    }

    /// The next message on `rx`: polling for up to [`Helper::SPIN`], then sleeping.
    fn wait<T>(rx: &mpsc::Receiver<T>) -> Result<T, mpsc::RecvError> {
        let start = std::time::Instant::now();
        loop {
            match rx.try_recv() {
                Ok(v) => return Ok(v),
                Err(mpsc::TryRecvError::Disconnected) => return Err(mpsc::RecvError),
                Err(mpsc::TryRecvError::Empty) if start.elapsed() < Self::SPIN => std::thread::yield_now(),
                Err(mpsc::TryRecvError::Empty) => return rx.recv(),
            }
        }
    }
}

impl Default for Helper {
    fn default() -> Self {
        Helper::new()
    }
}

/// Runs `a` here and `b` on `helper` at the same time, or `a` then `b` without a helper: the
/// same operations in the same order on each side either way, so results do not depend on it.
/// When `a` is done and the helper has not started `b` (its core taken by a worker process, or
/// its wake-up late), this thread takes `b` back and runs it itself rather than wait for the
/// helper's turn. A panic in `b` comes back as a panic here.
pub fn join<A, B: Send + 'static>(
    helper: Option<&Helper>,
    a: impl FnOnce() -> A,
    b: impl FnOnce() -> B + Send + 'static,
) -> (A, B) {
    let Some(helper) = helper else {
        let a = a();
        return (a, b());
    };
    let (done, result) = mpsc::sync_channel(1);
    let job = move || {
        let _ = done.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(b)));
    };
    let half: Half = Arc::new(Mutex::new(Some(Box::new(job))));
    helper.jobs.send(half.clone()).expect("the SAC update's second thread is gone");
    let a = a();
    let unstarted = half.lock().expect("a half is never taken mid-panic").take();
    if let Some(job) = unstarted {
        job()
    }
    let b = Helper::wait(&result).expect("the SAC update's second thread is gone");
    (a, b.unwrap_or_else(|e| std::panic::resume_unwind(e)))
}
