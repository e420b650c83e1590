//! Starting `rt-runner rig-sim` (or `ecu-sim`) as a child process (for `latency
//! --spawn-rig`, `slew-verify --spawn-rig` and the vcan tests).

use std::ffi::OsString;
use std::io::{BufRead, BufReader};
use std::os::unix::process::CommandExt as _;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use super::rig_sim::READY_PREFIX;

/// Why a child emulator did not get ready.
#[derive(Debug, thiserror::Error)]
pub enum ChildError {
    /// It could not be started at all.
    #[error("cannot start `{command}`: {source}")]
    Start {
        /// The command line.
        command: String,
        /// What `exec` said.
        source: std::io::Error,
    },
    /// A stop signal ended the wait (the child was stopped): the caller's stop, not a
    /// fault.
    #[error("stopped by a signal while waiting for `{0}` to be ready")]
    Interrupted(String),
    /// It exited before its ready line.
    #[error("`{command}` exited ({status}) before it was ready")]
    Exited {
        /// The command line.
        command: String,
        /// Its exit status.
        status: String,
    },
    /// No ready line within the timeout (the child was killed).
    #[error("`{command}` not ready after {timeout_s:.1} s")]
    NotReady {
        /// The command line.
        command: String,
        /// The timeout, s.
        timeout_s: f64,
    },
}

/// A running rig-sim child. Dropping it stops it (SIGTERM, then SIGKILL).
pub struct RigProcess {
    child: Child,
    /// The child's `ready` line.
    pub ready_line: String,
    output: Arc<Mutex<String>>,
}

impl RigProcess {
    /// Runs `exe rig-sim ARGS…` and waits up to `timeout` for its ready line. The child
    /// gets SIGTERM if this process dies, so a crashed test never leaves a rig running.
    /// A stop signal ([`crate::process::stop_flag`]) ends the wait: see
    /// [`spawn_until`](Self::spawn_until).
    pub fn spawn<I, A>(exe: &Path, args: I, timeout: Duration) -> Result<Self, ChildError>
    where
        I: IntoIterator<Item = A>,
        A: Into<OsString>,
    {
        Self::spawn_until(exe, args, timeout, crate::process::stop_flag())
    }

    /// [`spawn`](Self::spawn), with the wait for the ready line also ended (the child
    /// stopped, an error returned) as soon as `stop` is set.
    pub fn spawn_until<I, A>(
        exe: &Path,
        args: I,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<Self, ChildError>
    where
        I: IntoIterator<Item = A>,
        A: Into<OsString>,
    {
        Self::spawn_peer(exe, "rig-sim", READY_PREFIX, args, timeout, stop)
    }

    /// Runs `exe SUBCOMMAND ARGS…` (an emulator: `rig-sim`, `ecu-sim`) and waits up to
    /// `timeout` for a stdout line starting with `ready_prefix`, or `stop`.
    pub fn spawn_peer<I, A>(
        exe: &Path,
        subcommand: &str,
        ready_prefix: &'static str,
        args: I,
        timeout: Duration,
        stop: &AtomicBool,
    ) -> Result<Self, ChildError>
    where
        I: IntoIterator<Item = A>,
        A: Into<OsString>,
    {
        let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
        let mut cmd = Command::new(exe);
        cmd.arg(subcommand)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let shown = || {
            format!(
                "{} {subcommand} {}",
                exe.display(),
                args.iter()
                    .map(|a| a.to_string_lossy())
                    .collect::<Vec<_>>()
                    .join(" ")
            )
        };
        let mut child = cmd.spawn().map_err(|source| ChildError::Start {
            command: shown(),
            source,
        })?;
        let stdout = child.stdout.take().expect("stdout is piped");
        let output = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel::<String>();
        let sink = output.clone();
        // Keeps reading after the ready line so the child never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                if line.starts_with(ready_prefix) {
                    let _ = tx.send(line.clone());
                }
                if let Ok(mut o) = sink.lock() {
                    o.push_str(&line);
                    o.push('\n');
                }
            }
        });
        let t0 = Instant::now();
        loop {
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(line) => {
                    return Ok(Self {
                        child,
                        ready_line: line,
                        output,
                    })
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if stop.load(Ordering::Relaxed) {
                        // SAFETY: signalling our own child by its pid.
                        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
                        let _ = child.wait();
                        return Err(ChildError::Interrupted(shown()));
                    }
                    if let Ok(Some(status)) = child.try_wait() {
                        return Err(ChildError::Exited {
                            command: shown(),
                            status: status.to_string(),
                        });
                    }
                    if t0.elapsed() > timeout {
                        let _ = child.kill();
                        let _ = child.wait();
                        return Err(ChildError::NotReady {
                            command: shown(),
                            timeout_s: timeout.as_secs_f64(),
                        });
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let status = child.wait().map(|s| s.to_string()).unwrap_or_default();
                    return Err(ChildError::Exited {
                        command: shown(),
                        status,
                    });
                }
            }
        }
    }

    /// The child's process id.
    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// Everything the child printed on stdout so far.
    pub fn output(&self) -> String {
        self.output.lock().map(|o| o.clone()).unwrap_or_default()
    }

    /// True if the child has exited.
    pub fn has_exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    /// Waits up to `timeout` for the child to exit on its own (e.g. `--max-frames`).
    pub fn wait_timeout(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let t0 = Instant::now();
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if t0.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// SIGTERM, up to 2 s to exit, then SIGKILL. Returns the exit status.
    pub fn stop(&mut self) -> Option<ExitStatus> {
        if let Ok(Some(s)) = self.child.try_wait() {
            return Some(s);
        }
        // SAFETY: signalling our own child by its pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        if let Some(s) = self.wait_timeout(Duration::from_secs(2)) {
            return Some(s);
        }
        let _ = self.child.kill();
        self.child.wait().ok()
    }
}

impl Drop for RigProcess {
    fn drop(&mut self) {
        self.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_ends_the_wait_for_a_rig_that_never_gets_ready() {
        // A stand-in "rig" that never prints its ready line.
        let dir = std::env::temp_dir().join(format!("halfcar-child-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let exe = dir.join("never-ready");
        std::fs::write(&exe, "#!/bin/sh\nexec sleep 30\n").unwrap();
        std::fs::set_permissions(&exe, std::os::unix::fs::PermissionsExt::from_mode(0o755))
            .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(200));
            flag.store(true, Ordering::Relaxed);
        });
        let t0 = Instant::now();
        let mut r = RigProcess::spawn_until(&exe, ["x"], Duration::from_secs(20), &stop);
        // Another test thread forking while the script was open for writing makes exec
        // fail with ETXTBSY for a moment.
        for _ in 0..20 {
            match &r {
                Err(ChildError::Start { source, .. })
                    if source.raw_os_error() == Some(libc::ETXTBSY) =>
                {
                    std::thread::sleep(Duration::from_millis(20));
                    r = RigProcess::spawn_until(&exe, ["x"], Duration::from_secs(20), &stop);
                }
                _ => break,
            }
        }
        let e = r.err().expect("must give up");
        assert!(matches!(e, ChildError::Interrupted(_)), "{e}");
        assert!(e.to_string().contains("stopped by a signal"), "{e}");
        assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
        std::fs::remove_dir_all(&dir).ok();
    }
}
