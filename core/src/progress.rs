//! Progress and cancellation of long computations.
//!
//! A [`Progress`] is shared between the code doing the work (it advances the
//! count and checks for cancellation between steps) and whoever watches it
//! (a progress bar, the studio's job panel). The optional listener runs on
//! the working thread after every step, so a UI can wake itself up instead
//! of polling; it must be cheap.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use thiserror::Error;

/// The work was cancelled through its [`Progress`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("cancelled")]
pub struct Cancelled;

/// Called with `(done, total)` after every step.
type Listener = Box<dyn Fn(usize, usize) + Send + Sync>;

/// Steps done out of a total, and a cancel flag, for one long computation.
#[derive(Default)]
pub struct Progress {
    done: AtomicUsize,
    total: AtomicUsize,
    cancelled: AtomicBool,
    listener: Option<Listener>,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("done", &self.done())
            .field("total", &self.total())
            .field("cancelled", &self.is_cancelled())
            .finish_non_exhaustive()
    }
}

impl Progress {
    /// A fresh handle: nothing done, nothing to do, not cancelled.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A fresh handle that calls `listener(done, total)` after every step.
    #[must_use]
    pub fn with_listener(listener: impl Fn(usize, usize) + Send + Sync + 'static) -> Self {
        Self {
            listener: Some(Box::new(listener)),
            ..Self::default()
        }
    }

    /// Starts counting `total` steps from zero.
    pub fn start(&self, total: usize) {
        self.total.store(total, Ordering::Relaxed);
        self.done.store(0, Ordering::Relaxed);
        self.notify();
    }

    /// One more step is done.
    pub fn advance(&self) {
        self.done.fetch_add(1, Ordering::Relaxed);
        self.notify();
    }

    fn notify(&self) {
        if let Some(l) = &self.listener {
            l(self.done(), self.total());
        }
    }

    /// Steps done so far.
    #[must_use]
    pub fn done(&self) -> usize {
        self.done.load(Ordering::Relaxed)
    }

    /// Steps in all (0 before [`Progress::start`]).
    #[must_use]
    pub fn total(&self) -> usize {
        self.total.load(Ordering::Relaxed)
    }

    /// Share done, in 0..=1 (0 while the total is unknown).
    #[must_use]
    pub fn fraction(&self) -> f32 {
        let t = self.total();
        if t == 0 {
            0.0
        } else {
            (self.done() as f32 / t as f32).min(1.0)
        }
    }

    /// Asks the work to stop at its next check.
    pub fn cancel(&self) {
        self.cancelled.store(true, Ordering::Relaxed);
    }

    /// Whether [`Progress::cancel`] was called.
    #[must_use]
    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }

    /// `Err(Cancelled)` once cancelled: the check between two steps.
    pub fn check(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn counts_steps_and_tells_the_listener() {
        let seen = Arc::new(std::sync::Mutex::new(Vec::new()));
        let s = seen.clone();
        let p = Progress::with_listener(move |d, t| s.lock().expect("lock").push((d, t)));
        assert_eq!(p.fraction(), 0.0);
        p.start(4);
        p.advance();
        p.advance();
        assert_eq!((p.done(), p.total()), (2, 4));
        assert!((p.fraction() - 0.5).abs() < 1e-6);
        assert_eq!(*seen.lock().expect("lock"), vec![(0, 4), (1, 4), (2, 4)]);
    }

    #[test]
    fn cancel_is_seen_by_check() {
        let p = Progress::new();
        assert_eq!(p.check(), Ok(()));
        p.cancel();
        assert!(p.is_cancelled());
        assert_eq!(p.check(), Err(Cancelled));
    }
}
