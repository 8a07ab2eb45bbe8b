//! A `leg-driver` child process driven from a test: started, waited for until it says it is
//! running (a handshake on its stderr, not a sleep), stopped, and waited for; every wait has a
//! deadline and a failure kills the child.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The `leg-driver` binary of this build.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_leg-driver"))
}

/// Wait for `child` to exit within `deadline`; kill it and fail otherwise.
pub fn wait_within(child: &mut Child, deadline: Duration, what: &str) -> ExitStatus {
    let end = Instant::now() + deadline;
    loop {
        if let Some(s) = child.try_wait().expect("try_wait") {
            return s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {deadline:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A driver run that has said it is running.
pub struct Running {
    /// The child; its stdout is piped and read by [`Running::finish`].
    pub child: Child,
    stderr: JoinHandle<String>,
    what: String,
}

/// Spawn `cmd` (stdout and stderr piped) and wait, at most 30 s, for the driver's
/// `leg-driver: running:` line on stderr.
pub fn spawn_running(cmd: &mut Command, what: &str) -> Running {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn leg-driver");
    let stderr = child.stderr.take().expect("stderr");
    let (tx, rx) = mpsc::channel::<String>();
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines() {
            let Ok(line) = line else { break };
            all.push_str(&line);
            all.push('\n');
            let _ = tx.send(line);
        }
        all
    });
    let end = Instant::now() + Duration::from_secs(30);
    loop {
        let left = end.saturating_duration_since(Instant::now());
        match rx.recv_timeout(left) {
            Ok(l) if l.starts_with("leg-driver: running:") => break,
            Ok(_) => {}
            Err(_) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!(
                    "{what}: the driver never said it was running\n{}",
                    reader.join().unwrap_or_default()
                );
            }
        }
    }
    Running {
        child,
        stderr: reader,
        what: what.to_owned(),
    }
}

impl Running {
    /// Send `sig` to the child.
    pub fn signal(&self, sig: libc::c_int) {
        // SAFETY: signalling our own child.
        unsafe {
            libc::kill(self.child.id() as i32, sig);
        }
    }

    /// Wait (at most `deadline`) for the exit; returns the status, stdout and stderr.
    pub fn finish(mut self, deadline: Duration) -> (ExitStatus, String, String) {
        let status = wait_within(&mut self.child, deadline, &self.what);
        let mut stdout = String::new();
        if let Some(mut out) = self.child.stdout.take() {
            out.read_to_string(&mut stdout).expect("read stdout");
        }
        let stderr = self.stderr.join().expect("stderr reader");
        (status, stdout, stderr)
    }
}
