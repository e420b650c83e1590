//! The process boundary: exit codes, the command result type, the one place where
//! stop signals are installed, and the one writer of a command's stdout output.
//!
//! Architecture invariant: this module is a leaf. It imports nothing else from the crate,
//! so every command, transport peer and test can use it without an import cycle.

use std::fmt;
use std::io::Write as _;
use std::sync::atomic::{AtomicBool, AtomicI32, AtomicU32, Ordering};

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
    /// 128 + the signal's number: stopped by a signal of [`STOP_SIGNALS`], after the safe
    /// state (the shell and systemd convention: 130 for SIGINT, 143 for SIGTERM, 129
    /// SIGHUP). 130 when no signal was recorded: a stop requested in process, or an
    /// operator stop from the live view (`run --live`, `/bench/stop`).
    Interrupted,
    /// 74 (`EX_IOERR`): the command did its job but its output could not be written to
    /// stdout (a closed pipe, a full disk). See [`emit`].
    OutputFailed,
}

impl Exit {
    /// The numeric exit code.
    pub fn code(self) -> u8 {
        match self {
            Exit::Completed => 0,
            Exit::Fault => 1,
            Exit::Refused => 2,
            Exit::Interrupted => interrupted_code(stop_signal()),
            Exit::OutputFailed => 74,
        }
    }
}

/// The exit code of a stop by signal `sig`: 128 + `sig`, or 130 (SIGINT's) for none.
pub fn interrupted_code(sig: i32) -> u8 {
    match u8::try_from(sig) {
        Ok(s @ 1..=127) => 128 + s,
        _ => 130,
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

    /// Stopped by a signal before the command got going (exit 128 + the signal).
    pub fn interrupted(msg: impl Into<String>) -> Self {
        Self {
            exit: Exit::Interrupted,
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
/// The first signal that set [`STOP_REQUESTED`] (0 = none): the exit code's.
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);
/// How many stop signals arrived (a second one abandons a slow log finalisation).
static STOP_COUNT: AtomicU32 = AtomicU32::new(0);

/// The signals that request a safe stop: every catchable signal whose default action
/// would end the process with the actuators enabled. Each ends a command after the safe
/// state with exit code 128 + its number ([`Exit::Interrupted`]): SIGINT (Ctrl-C),
/// SIGTERM (kill, systemd), SIGHUP (the terminal or ssh session went away), SIGQUIT
/// (Ctrl-\, which would otherwise dump core), SIGUSR1 and SIGUSR2 (an operator's or a
/// supervisor's explicit stop), SIGALRM, SIGVTALRM and SIGPROF (a stray timer),
/// SIGXCPU (the CPU-time limit, `ulimit -t`: the kernel's SIGKILL follows at the hard
/// limit), SIGPWR (a UPS's power failure) and SIGSTKFLT.
///
/// Not here: SIGKILL and SIGSTOP cannot be caught (the rig's own watchdog covers them);
/// SIGSEGV, SIGBUS, SIGFPE, SIGILL and SIGABRT report a broken process that must not run
/// on; SIGPIPE is ignored by the Rust runtime, so a closed output is an EPIPE error
/// ([`write_stdout`]); SIGXFSZ is ignored by [`install_stop_handlers`], so a write past
/// `ulimit -f` fails with EFBIG and takes the log-failure path of a full disk.
pub const STOP_SIGNALS: [libc::c_int; 12] = [
    libc::SIGINT,
    libc::SIGTERM,
    libc::SIGHUP,
    libc::SIGQUIT,
    libc::SIGUSR1,
    libc::SIGUSR2,
    libc::SIGALRM,
    libc::SIGVTALRM,
    libc::SIGPROF,
    libc::SIGXCPU,
    libc::SIGPWR,
    libc::SIGSTKFLT,
];

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // Only async-signal-safe work: lock-free atomics. The first signal is the exit code's.
    let _ = STOP_SIGNAL.compare_exchange(0, sig, Ordering::Relaxed, Ordering::Relaxed);
    STOP_COUNT.fetch_add(1, Ordering::Relaxed);
    STOP_REQUESTED.store(true, Ordering::Relaxed);
}

/// Installs the handlers of [`STOP_SIGNALS`], which request a safe stop, and ignores
/// SIGXFSZ (a write past the file-size limit then fails with EFBIG, which the log writer
/// reports like a full disk, instead of the signal killing the loop). `cli::main`
/// calls it first thing, before parsing the arguments, so a signal at any point after
/// start ends in the safe state and a clean exit; nothing else installs them (an
/// embedder of `cli::main_with` calls it itself). Calling it again is harmless.
///
/// `SA_RESTART` is set so that ordinary blocking I/O (the log writer) is not broken by the
/// signal; the waits that must notice a stop (ppoll, poll, clock_nanosleep, the pacer, the
/// handshakes, reading a config from stdin) time out within a cycle or a few tens of ms
/// and poll the flag.
pub fn install_stop_handlers() {
    for sig in STOP_SIGNALS {
        // SAFETY: the handler only stores to atomics, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
    // SAFETY: setting a disposition to SIG_IGN has no handler to be unsafe in.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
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

/// Set by [`request_operator_stop`].
static OPERATOR_STOP: AtomicBool = AtomicBool::new(false);

/// Requests the same safe stop as SIGINT, from the live view's `/bench/stop` service
/// (`run --live`): the loop ramps to zero and disables, and the run ends with 130 like a
/// signal. Not counted as a signal ([`stop_count`]), so it never makes a log finalisation
/// abandon its backlog.
pub fn request_operator_stop() {
    OPERATOR_STOP.store(true, Ordering::Relaxed);
    STOP_REQUESTED.store(true, Ordering::Relaxed);
}

/// True once [`request_operator_stop`] was called.
pub fn operator_stop_requested() -> bool {
    OPERATOR_STOP.load(Ordering::Relaxed)
}

/// The signal that requested the stop, 0 if none.
pub fn stop_signal() -> i32 {
    STOP_SIGNAL.load(Ordering::Relaxed)
}

/// How many stop signals arrived so far.
pub fn stop_count() -> u32 {
    STOP_COUNT.load(Ordering::Relaxed)
}

/// Writes a command's output to stdout and flushes it: the one way commands print.
///
/// A failed write (EPIPE: `rt-runner run … --json | true`; ENOSPC: `> /dev/full`) never
/// panics: it is an [`Exit::OutputFailed`] error (exit code 74), silent for a closed pipe
/// (the reader chose to stop reading) and one line on stderr otherwise.
pub fn write_stdout(text: &str) -> Result<(), CmdError> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())
        .and_then(|()| out.flush())
        .map_err(|e| CmdError {
            exit: Exit::OutputFailed,
            msg: if e.kind() == std::io::ErrorKind::BrokenPipe {
                String::new()
            } else {
                format!("cannot write the output to stdout: {e}")
            },
        })
}

/// Prints `text` with [`write_stdout`] and returns `outcome`. If the output cannot be
/// written, a command that completed exits 74 ([`Exit::OutputFailed`]); a fault (1) or a
/// stop by a signal (128 + N) keeps its own code, which matters more, and the write error is
/// reported on stderr (unless the pipe was closed).
pub fn emit(text: &str, outcome: Outcome) -> CmdResult {
    match write_stdout(text) {
        Ok(()) => Ok(outcome),
        Err(e) if outcome == Exit::Completed => Err(e),
        Err(e) => {
            if !e.msg.is_empty() {
                let _ = writeln!(std::io::stderr(), "rt-runner: {}", e.msg);
            }
            Ok(outcome)
        }
    }
}

/// A closing message for stderr, `rt-runner: MSG` (e.g. why a completed command exits 1).
/// Unlike `eprintln!`, a stderr that cannot be written is ignored, never a panic.
pub fn note(msg: &str) {
    stderr_line(format_args!("rt-runner: {msg}"));
}

/// One line on stderr exactly as formatted (a peer's own prefix, a progress line): the
/// crate's `eprintln!` (which clippy.toml forbids, because it panics on a closed stderr).
/// A stderr that cannot be written is ignored: the safe stop and the log never depend on
/// it.
pub fn stderr_line(line: fmt::Arguments<'_>) {
    let _ = writeln!(std::io::stderr(), "{line}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_are_stable() {
        let codes: Vec<u8> = [
            Exit::Completed,
            Exit::Fault,
            Exit::Refused,
            Exit::Interrupted,
            Exit::OutputFailed,
        ]
        .iter()
        .map(|e| e.code())
        .collect();
        assert_eq!(codes, [0, 1, 2, interrupted_code(stop_signal()), 74]);
    }

    #[test]
    fn a_stop_by_signal_exits_128_plus_its_number() {
        assert_eq!(interrupted_code(libc::SIGINT), 130);
        assert_eq!(interrupted_code(libc::SIGTERM), 143);
        assert_eq!(interrupted_code(libc::SIGHUP), 129);
        assert_eq!(interrupted_code(libc::SIGUSR2), 140);
        assert_eq!(interrupted_code(0), 130, "no signal recorded");
        // Every stop signal has a code of its own, none of them a plain fault or refusal.
        let mut codes: Vec<u8> = STOP_SIGNALS.iter().map(|&s| interrupted_code(s)).collect();
        codes.sort_unstable();
        codes.dedup();
        assert_eq!(codes.len(), STOP_SIGNALS.len());
        assert!(codes.iter().all(|&c| c > 128));
    }
}
