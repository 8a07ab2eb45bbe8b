//! Stop inputs that are not signals: a local unix socket an external E-stop script writes to
//! (`--stop-socket PATH`), and any key on the controlling terminal when stdin is one. Both
//! request the same safe stop as a signal ([`crate::signals::request_stop`]): damping, then
//! the motors off. They run on their own threads; the loop only polls the stop flag.

use std::io::Read;
use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::signals;

/// A stop input could not be set up.
#[derive(Debug, Error)]
pub enum StopInputError {
    /// The socket path is taken by something that is not a stale socket.
    #[error("--stop-socket {0}: the path exists and is not a socket")]
    NotASocket(PathBuf),
    /// Binding the socket failed.
    #[error("--stop-socket {path}: {source}")]
    Bind {
        /// The socket path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// The running stop inputs; dropping them restores the terminal and removes the socket.
pub struct StopInputs {
    socket: Option<PathBuf>,
    saved_termios: Option<libc::termios>,
}

impl StopInputs {
    /// Listen on `socket` (if given) and, when `tty_key` is set and stdin is a terminal, for
    /// any key on it. Writing anything to the socket, e.g.
    /// `echo stop | socat - UNIX-CONNECT:PATH`, requests the safe stop.
    pub fn start(socket: Option<&Path>, tty_key: bool) -> Result<Self, StopInputError> {
        let mut me = Self {
            socket: None,
            saved_termios: None,
        };
        if let Some(p) = socket {
            if let Ok(meta) = std::fs::symlink_metadata(p) {
                use std::os::unix::fs::FileTypeExt;
                if !meta.file_type().is_socket() {
                    return Err(StopInputError::NotASocket(p.to_path_buf()));
                }
                // A socket left behind by an earlier run that did not end cleanly.
                let _ = std::fs::remove_file(p);
            }
            let listener = UnixListener::bind(p).map_err(|source| StopInputError::Bind {
                path: p.to_path_buf(),
                source,
            })?;
            me.socket = Some(p.to_path_buf());
            std::thread::Builder::new()
                .name("stop-socket".into())
                .spawn(move || {
                    for conn in listener.incoming() {
                        let Ok(mut c) = conn else { continue };
                        let mut buf = [0u8; 64];
                        if matches!(c.read(&mut buf), Ok(n) if n > 0) {
                            signals::request_stop();
                        }
                    }
                })
                .map_err(|source| StopInputError::Bind {
                    path: p.to_path_buf(),
                    source,
                })?;
        }
        // SAFETY: isatty only inspects the descriptor.
        if tty_key && unsafe { libc::isatty(libc::STDIN_FILENO) } == 1 {
            me.saved_termios = key_mode();
            let _ = std::thread::Builder::new()
                .name("stop-key".into())
                .spawn(|| {
                    let mut b = [0u8; 1];
                    // A key gives one byte; end of input or an error (the terminal went away,
                    // which SIGHUP reports) does not.
                    if matches!(std::io::stdin().read(&mut b), Ok(1)) {
                        signals::request_stop();
                    }
                });
        }
        Ok(me)
    }

    /// Whether a terminal key stops the run.
    pub fn key_active(&self) -> bool {
        self.saved_termios.is_some()
    }
}

/// Put the terminal in single-key mode (no line buffering, no echo); returns the settings to
/// restore, `None` when they cannot be read or changed.
fn key_mode() -> Option<libc::termios> {
    // SAFETY: termios is plain data; tcgetattr fills it, tcsetattr reads it.
    unsafe {
        let mut t: libc::termios = std::mem::zeroed();
        if libc::tcgetattr(libc::STDIN_FILENO, &mut t) != 0 {
            return None;
        }
        let saved = t;
        t.c_lflag &= !(libc::ICANON | libc::ECHO);
        t.c_cc[libc::VMIN] = 1;
        t.c_cc[libc::VTIME] = 0;
        if libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &t) != 0 {
            return None;
        }
        Some(saved)
    }
}

impl Drop for StopInputs {
    fn drop(&mut self) {
        if let Some(t) = self.saved_termios.take() {
            // SAFETY: restoring settings read by tcgetattr.
            unsafe {
                libc::tcsetattr(libc::STDIN_FILENO, libc::TCSANOW, &t);
            }
        }
        if let Some(p) = self.socket.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}
