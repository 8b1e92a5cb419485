//! # Ctrl-C: long loops end cleanly
//!
//! [`install`] replaces the default SIGINT action (kill the process, losing buffered output)
//! with a flag; long loops poll [`requested`] between steps, stop, flush what they wrote and
//! say where they stopped. A second Ctrl-C while the first is being served exits at once.

use std::sync::atomic::{AtomicBool, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_sigint(_: libc::c_int) {
    if REQUESTED.swap(true, Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe.
        unsafe { libc::_exit(130) };
    }
}

/// Route SIGINT to the flag (idempotent).
pub fn install() {
    // SAFETY: the handler only touches an atomic and calls the async-signal-safe _exit.
    unsafe {
        libc::signal(libc::SIGINT, on_sigint as *const () as libc::sighandler_t);
    }
}

/// Whether Ctrl-C was pressed since [`install`].
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}
