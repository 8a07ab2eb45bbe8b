//! Stop signals: SIGINT (Ctrl-C), SIGTERM, SIGHUP (the terminal or ssh session went away) and
//! SIGQUIT all request the same safe stop, a flag the loop polls each tick (the handler is
//! async-signal-safe: it only stores to an atomic).

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static LAST: AtomicI32 = AtomicI32::new(0);

/// The signals that request a safe stop.
pub const STOP_SIGNALS: [libc::c_int; 4] =
    [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT];

extern "C" fn on_signal(sig: libc::c_int) {
    LAST.store(sig, Ordering::SeqCst);
    STOP.store(true, Ordering::SeqCst);
}

/// Install the handler for every signal of [`STOP_SIGNALS`].
pub fn install() {
    for sig in STOP_SIGNALS {
        // SAFETY: a zeroed sigaction is a valid starting value; the handler only stores to
        // atomics, which is async-signal-safe; SA_RESTART keeps interrupted I/O going.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// True once a stop was requested by a signal.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Request a safe stop as a signal does (a stop input other than a signal: a key, a socket).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// Name of the last stop signal received, if any.
pub fn last_signal() -> Option<&'static str> {
    match LAST.load(Ordering::Relaxed) {
        libc::SIGINT => Some("SIGINT"),
        libc::SIGTERM => Some("SIGTERM"),
        libc::SIGHUP => Some("SIGHUP"),
        libc::SIGQUIT => Some("SIGQUIT"),
        _ => None,
    }
}
