//! The process boundary: exit codes, the command result type, and the one place where
//! stop signals are installed.
//!
//! Architecture invariant: this module is a leaf. It imports nothing else from the crate,
//! so every command, transport peer and test can use it without an import cycle.

use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

/// How a command ended, as the process exit code. The same codes hold for every
/// subcommand, so scripts and CI can tell a refusal from a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// 0: the command ran to its end and every check passed.
    Completed,
    /// 1: a fault ended the run (after the safe state), or a check failed.
    Fault,
    /// 2: refused before anything ran: bad configuration or arguments, a resource in use.
    Refused,
    /// 130: stopped by a signal, after the safe state.
    Interrupted,
}

impl Exit {
    /// The numeric exit code.
    pub fn code(self) -> u8 {
        match self {
            Exit::Completed => 0,
            Exit::Fault => 1,
            Exit::Refused => 2,
            Exit::Interrupted => 130,
        }
    }
}

impl From<Exit> for std::process::ExitCode {
    fn from(e: Exit) -> Self {
        std::process::ExitCode::from(e.code())
    }
}

/// The exit status of a command that ran to its end and has printed its own report.
pub type Outcome = Exit;

/// A command that could not do its job: the exit code and the message for stderr.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CmdError {
    /// Exit code.
    pub exit: Exit,
    /// What went wrong, naming the key, flag or resource.
    pub msg: String,
}

impl CmdError {
    /// A refusal before anything ran (exit 2).
    pub fn refused(msg: impl Into<String>) -> Self {
        Self {
            exit: Exit::Refused,
            msg: msg.into(),
        }
    }

    /// A failure after start (exit 1).
    pub fn fault(msg: impl Into<String>) -> Self {
        Self {
            exit: Exit::Fault,
            msg: msg.into(),
        }
    }
}

impl fmt::Display for CmdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.msg)
    }
}

impl std::error::Error for CmdError {}

/// What every subcommand returns.
pub type CmdResult = Result<Outcome, CmdError>;

/// Set by a stop signal; every loop and every wait polls it.
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);
/// The signal that set [`STOP_REQUESTED`] (0 = none).
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // Only async-signal-safe work: two atomic stores.
    STOP_SIGNAL.store(sig, Ordering::Relaxed);
    STOP_REQUESTED.store(true, Ordering::Relaxed);
}

/// Installs the SIGINT and SIGTERM handlers that request a safe stop.
///
/// `SA_RESTART` is set so that ordinary blocking I/O (the log writer, a config read on
/// stdin) is not broken by the signal; the waits that must notice a stop (ppoll,
/// clock_nanosleep, the pacer) return EINTR or time out within a cycle and poll the flag.
pub fn install_stop_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to atomics, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// The flag the handlers set, for loops that take it by reference.
pub fn stop_flag() -> &'static AtomicBool {
    &STOP_REQUESTED
}

/// True once a stop signal arrived (after [`install_stop_handlers`]).
pub fn stop_requested() -> bool {
    STOP_REQUESTED.load(Ordering::Relaxed)
}

/// The signal that requested the stop, 0 if none.
pub fn stop_signal() -> i32 {
    STOP_SIGNAL.load(Ordering::Relaxed)
}
