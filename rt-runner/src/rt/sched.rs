//! Real-time setup of the loop thread and the absolute-time cycle pacer.
//!
//! [`apply_rt`] is called *on* the thread that will run the 1 kHz loop: Linux
//! scheduling policy, affinity and priority are per thread, so calling it from
//! the spawning thread would elevate the wrong task. It tries the requested
//! policy, falls back (deadline → FIFO → whatever the thread already had) and
//! records in plain words why each better policy was refused, then reads the
//! policy back from the kernel so the report is what the kernel enforces, not
//! what was asked for.
//!
//! [`CyclePacer`] paces the loop on an absolute `CLOCK_MONOTONIC` grid. Latency
//! is "actual wake minus programmed absolute wake", the same definition as
//! `cyclictest` in its default `clock_nanosleep(TIMER_ABSTIME)` mode, so the
//! numbers of `rt-runner jitter` and `cyclictest -m -p 80 -i 1000` compare 1:1.
//!
//! # SCHED_DEADLINE and CPU affinity
//!
//! With deadline bandwidth accounting on (the default), the kernel refuses
//! `sched_setattr(SCHED_DEADLINE)` with `EPERM` for a thread whose affinity
//! does not cover its whole root domain, and refuses `sched_setaffinity` on a
//! deadline thread with `EBUSY` for such a mask. [`apply_rt`] therefore sets
//! the deadline policy *first*, with the inherited mask, and only then tries
//! the requested affinity; if the kernel refuses, the policy is kept, the mask
//! is left as it was and [`RtObtained::affinity_outcome`] says why. Pinning a
//! deadline thread needs an exclusive cpuset partition (its own root domain).
//! When deadline fails and FIFO is used instead, the affinity is applied before
//! the FIFO switch, because FIFO has no such restriction.
//!
//! # Children of the real-time thread
//!
//! Both real-time policies are set with reset-on-fork: a deadline task without
//! it cannot create threads at all (`clone` fails with `EAGAIN`), and with it
//! any helper thread spawned from the loop thread starts as `SCHED_OTHER`
//! instead of silently competing at real-time priority.

use std::fmt;
use std::fs;
use std::io;

use crate::config::{PolicyName, SchedulingSection};

/// `SCHED_DEADLINE` from `<linux/sched.h>`; the `libc` crate does not export it.
pub(super) const SCHED_DEADLINE: u32 = 6;
/// Policy flag for `sched_setscheduler` (`SCHED_RESET_ON_FORK` in `<linux/sched.h>`).
pub(super) const SCHED_RESET_ON_FORK: libc::c_int = 0x4000_0000;
/// `sched_attr.sched_flags` bit with the same meaning as [`SCHED_RESET_ON_FORK`].
const SCHED_FLAG_RESET_ON_FORK: u64 = 0x01;
/// The kernel rejects deadline runtimes below `1 << DL_SCALE` ns.
const DL_MIN_RUNTIME_NS: u64 = 1 << 10;
const CPU_SETSIZE: usize = libc::CPU_SETSIZE as usize;
/// Priority used when a deadline request falls back to FIFO and the request
/// does not say otherwise; same as the `cyclictest -p 80` used for comparison.
pub const DEFAULT_FALLBACK_FIFO_PRIORITY: i32 = 80;
/// Stack pre-fault size used by the [`RtRequest`] constructors.
pub const DEFAULT_PREFAULT_STACK_BYTES: usize = 256 * 1024;

/// Mirror of the kernel's `struct sched_attr` (`SCHED_ATTR_SIZE_VER0`, 48 bytes).
///
/// Only the first version is used: the kernel accepts any size it knows, and
/// the utilisation-clamp fields added later are of no use for a fixed-rate loop.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
struct SchedAttr {
    size: u32,
    sched_policy: u32,
    sched_flags: u64,
    sched_nice: i32,
    sched_priority: u32,
    sched_runtime: u64,
    sched_deadline: u64,
    sched_period: u64,
}

const SCHED_ATTR_SIZE_VER0: u32 = std::mem::size_of::<SchedAttr>() as u32;
const _: () = assert!(SCHED_ATTR_SIZE_VER0 == 48);

/// Scheduling policy asked for by the configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchedPolicy {
    /// `SCHED_DEADLINE` (constant-bandwidth server): the kernel guarantees
    /// `runtime_ns` of CPU in every `period_ns`, finished by `deadline_ns`
    /// after the period start. Needs `runtime_ns <= deadline_ns <= period_ns`.
    Deadline {
        /// CPU budget per period, ns.
        runtime_ns: u64,
        /// Relative deadline within the period, ns.
        deadline_ns: u64,
        /// Period, ns; for the bench loop this equals the loop period.
        period_ns: u64,
    },
    /// `SCHED_FIFO` at a static priority, 1 (lowest) to 99.
    Fifo {
        /// Static real-time priority, 1..=99.
        priority: i32,
    },
    /// `SCHED_OTHER` (CFS/EEVDF, nice 0): no real-time guarantee.
    Other,
}

impl SchedPolicy {
    /// Whether this policy preempts ordinary tasks (deadline or FIFO).
    pub fn is_realtime(&self) -> bool {
        !matches!(self, SchedPolicy::Other)
    }
}

impl fmt::Display for SchedPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            SchedPolicy::Deadline {
                runtime_ns,
                deadline_ns,
                period_ns,
            } => write!(
                f,
                "deadline runtime={} deadline={} period={}",
                Ns(runtime_ns),
                Ns(deadline_ns),
                Ns(period_ns)
            ),
            SchedPolicy::Fifo { priority } => write!(f, "fifo {priority}"),
            SchedPolicy::Other => f.write_str("other"),
        }
    }
}

/// Formats a duration in ns as whole µs when exact, so summaries stay short.
struct Ns(u64);

impl fmt::Display for Ns {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.0.is_multiple_of(1000) {
            write!(f, "{}us", self.0 / 1000)
        } else {
            write!(f, "{}ns", self.0)
        }
    }
}

/// What the real-time thread should get; input of [`apply_rt`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtRequest {
    /// Policy to try first; see [`apply_rt`] for the fallback order.
    pub policy: SchedPolicy,
    /// CPUs the thread may run on, `None` to keep the inherited mask.
    pub cpu_affinity: Option<Vec<usize>>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` so the loop never takes a major
    /// page fault; process-wide, affects every thread.
    pub lock_memory: bool,
    /// Fail instead of running without a real-time policy.
    pub require_rt: bool,
    /// Bytes of this thread's stack to touch up front so that the first deep
    /// call in the loop does not fault in fresh stack pages. Clamped to the
    /// stack actually left on the thread.
    pub prefault_stack_bytes: usize,
    /// FIFO priority tried when a deadline request is refused.
    pub fallback_fifo_priority: i32,
}

impl Default for RtRequest {
    /// `SCHED_OTHER`, nothing locked or pinned: safe to use anywhere, e.g. tests.
    fn default() -> Self {
        RtRequest {
            policy: SchedPolicy::Other,
            cpu_affinity: None,
            lock_memory: false,
            require_rt: false,
            prefault_stack_bytes: 0,
            fallback_fifo_priority: DEFAULT_FALLBACK_FIFO_PRIORITY,
        }
    }
}

impl RtRequest {
    /// FIFO at `priority` with memory locked and the stack pre-faulted, like
    /// `cyclictest -m -p PRIORITY`.
    pub fn fifo(priority: i32) -> Self {
        RtRequest {
            policy: SchedPolicy::Fifo { priority },
            lock_memory: true,
            prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
            ..RtRequest::default()
        }
    }

    /// Deadline with implicit deadline (= period), memory locked and the stack
    /// pre-faulted; falls back to FIFO [`DEFAULT_FALLBACK_FIFO_PRIORITY`].
    pub fn deadline(runtime_ns: u64, period_ns: u64) -> Self {
        RtRequest {
            policy: SchedPolicy::Deadline {
                runtime_ns,
                deadline_ns: period_ns,
                period_ns,
            },
            lock_memory: true,
            prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
            ..RtRequest::default()
        }
    }
}

/// Command-line overrides of `[scheduling]`, shared by `run`, `jitter` and the shm peers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SchedulingOverrides {
    /// Policy instead of `scheduling.policy`.
    pub policy: Option<PolicyName>,
    /// FIFO priority instead of `scheduling.priority`.
    pub priority: Option<i32>,
    /// CPU instead of `scheduling.cpu`.
    pub cpu: Option<usize>,
    /// Refuse to run without a real-time policy (only ever tightens the config).
    pub require_rt: bool,
}

impl SchedulingOverrides {
    /// `section` with these overrides applied.
    pub fn apply(&self, section: &SchedulingSection) -> SchedulingSection {
        let mut s = section.clone();
        if let Some(p) = self.policy {
            s.policy = p;
        }
        if let Some(p) = self.priority {
            s.priority = p;
        }
        if self.cpu.is_some() {
            s.cpu = self.cpu;
        }
        s.require_rt |= self.require_rt;
        s
    }
}

impl RtRequest {
    /// The one builder of a scheduling request: `[scheduling]` with `overrides`, for a
    /// loop of `period_us`. `run`, `jitter` and the shm peers all come through here.
    pub fn from_scheduling(
        section: &SchedulingSection,
        period_us: u64,
        overrides: &SchedulingOverrides,
    ) -> RtRequest {
        let s = overrides.apply(section);
        let base = match s.policy {
            PolicyName::Deadline => RtRequest {
                policy: SchedPolicy::Deadline {
                    runtime_ns: s.runtime_us * 1000,
                    deadline_ns: s.deadline_us.unwrap_or(period_us) * 1000,
                    period_ns: period_us * 1000,
                },
                ..RtRequest::fifo(s.priority)
            },
            PolicyName::Fifo => RtRequest::fifo(s.priority),
            PolicyName::Other => RtRequest {
                prefault_stack_bytes: DEFAULT_PREFAULT_STACK_BYTES,
                ..RtRequest::default()
            },
        };
        RtRequest {
            cpu_affinity: s.cpu.map(|c| vec![c]),
            lock_memory: s.lock_memory,
            require_rt: s.require_rt,
            fallback_fifo_priority: s.priority,
            ..base
        }
    }
}

/// Policy the kernel reports for the thread (read back after setup).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObtainedPolicy {
    /// `SCHED_DEADLINE` with the kernel's view of the parameters.
    Deadline {
        /// CPU budget per period, ns.
        runtime_ns: u64,
        /// Relative deadline, ns.
        deadline_ns: u64,
        /// Period, ns.
        period_ns: u64,
    },
    /// `SCHED_FIFO`.
    Fifo {
        /// Static priority.
        priority: i32,
    },
    /// `SCHED_RR`, only seen when inherited from the parent.
    RoundRobin {
        /// Static priority.
        priority: i32,
    },
    /// `SCHED_OTHER`.
    Other {
        /// Nice value.
        nice: i32,
    },
    /// `SCHED_BATCH`.
    Batch {
        /// Nice value.
        nice: i32,
    },
    /// `SCHED_IDLE`.
    Idle,
    /// A policy number this code does not know.
    Unknown(u32),
}

impl ObtainedPolicy {
    /// Whether the thread now preempts ordinary tasks.
    pub fn is_realtime(&self) -> bool {
        matches!(
            self,
            ObtainedPolicy::Deadline { .. }
                | ObtainedPolicy::Fifo { .. }
                | ObtainedPolicy::RoundRobin { .. }
        )
    }

    /// Static priority for FIFO/RR, 0 otherwise (what cyclictest prints as `P:`).
    pub fn priority(&self) -> i32 {
        match *self {
            ObtainedPolicy::Fifo { priority } | ObtainedPolicy::RoundRobin { priority } => priority,
            _ => 0,
        }
    }

    fn matches_request(&self, req: &SchedPolicy) -> bool {
        match (req, self) {
            (
                SchedPolicy::Deadline {
                    runtime_ns,
                    deadline_ns,
                    period_ns,
                },
                ObtainedPolicy::Deadline {
                    runtime_ns: r,
                    deadline_ns: d,
                    period_ns: p,
                },
            ) => runtime_ns == r && deadline_ns == d && period_ns == p,
            (SchedPolicy::Fifo { priority }, ObtainedPolicy::Fifo { priority: p }) => priority == p,
            (SchedPolicy::Other, ObtainedPolicy::Other { .. }) => true,
            _ => false,
        }
    }

    fn from_attr(attr: &SchedAttr) -> Self {
        let nice = attr.sched_nice;
        let priority = attr.sched_priority as i32;
        match attr.sched_policy {
            SCHED_DEADLINE => ObtainedPolicy::Deadline {
                runtime_ns: attr.sched_runtime,
                deadline_ns: attr.sched_deadline,
                period_ns: attr.sched_period,
            },
            p if p == libc::SCHED_FIFO as u32 => ObtainedPolicy::Fifo { priority },
            p if p == libc::SCHED_RR as u32 => ObtainedPolicy::RoundRobin { priority },
            p if p == libc::SCHED_OTHER as u32 => ObtainedPolicy::Other { nice },
            p if p == libc::SCHED_BATCH as u32 => ObtainedPolicy::Batch { nice },
            p if p == libc::SCHED_IDLE as u32 => ObtainedPolicy::Idle,
            p => ObtainedPolicy::Unknown(p),
        }
    }
}

impl fmt::Display for ObtainedPolicy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ObtainedPolicy::Deadline {
                runtime_ns,
                deadline_ns,
                period_ns,
            } => write!(
                f,
                "SCHED_DEADLINE runtime={} deadline={} period={}",
                Ns(runtime_ns),
                Ns(deadline_ns),
                Ns(period_ns)
            ),
            ObtainedPolicy::Fifo { priority } => write!(f, "SCHED_FIFO {priority}"),
            ObtainedPolicy::RoundRobin { priority } => write!(f, "SCHED_RR {priority}"),
            ObtainedPolicy::Other { nice: 0 } => f.write_str("SCHED_OTHER"),
            ObtainedPolicy::Other { nice } => write!(f, "SCHED_OTHER nice={nice}"),
            ObtainedPolicy::Batch { nice } => write!(f, "SCHED_BATCH nice={nice}"),
            ObtainedPolicy::Idle => f.write_str("SCHED_IDLE"),
            ObtainedPolicy::Unknown(p) => write!(f, "policy #{p}"),
        }
    }
}

/// Result of one optional setup step.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StepOutcome {
    /// The request did not ask for this step.
    NotRequested,
    /// Done as asked.
    Done,
    /// Tried and refused or only partly done; the text says why.
    Failed(String),
}

impl StepOutcome {
    /// True only for [`StepOutcome::Done`].
    pub fn is_done(&self) -> bool {
        matches!(self, StepOutcome::Done)
    }

    /// The failure text, if any.
    pub fn failure(&self) -> Option<&str> {
        match self {
            StepOutcome::Failed(why) => Some(why),
            _ => None,
        }
    }
}

/// What [`apply_rt`] actually got, as read back from the kernel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtObtained {
    /// The policy that was asked for.
    pub requested: SchedPolicy,
    /// The policy the kernel reports for the thread now.
    pub policy: ObtainedPolicy,
    /// Whether children of this thread start as `SCHED_OTHER`.
    pub reset_on_fork: bool,
    /// One entry per refused attempt, `"<attempt>: <ERRNO>: <why>"`, in the
    /// order tried. Empty when the requested policy was obtained.
    pub fallbacks: Vec<String>,
    /// `mlockall` result.
    pub memory_locked: StepOutcome,
    /// Stack pre-fault result; failed if it had to be clamped.
    pub stack_prefault: StepOutcome,
    /// Bytes of stack actually touched.
    pub stack_prefaulted_bytes: usize,
    /// Affinity the kernel reports now (`None` if it could not be read).
    pub affinity: Option<Vec<usize>>,
    /// Result of applying [`RtRequest::cpu_affinity`].
    pub affinity_outcome: StepOutcome,
    /// Kernel thread id (what `ps -L`, `chrt -p` and cyclictest's `T:` line show).
    pub tid: i32,
}

impl RtObtained {
    /// Whether the thread runs under a real-time policy.
    pub fn is_realtime(&self) -> bool {
        self.policy.is_realtime()
    }

    /// Whether the requested policy (with its parameters) is in force.
    pub fn got_requested(&self) -> bool {
        self.policy.matches_request(&self.requested)
    }
}

impl fmt::Display for RtObtained {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let requested = self.requested.to_string();
        write!(f, "policy: {} (requested {requested}", self.policy)?;
        for (i, why) in self.fallbacks.iter().enumerate() {
            // Each entry names its attempt; don't repeat the requested policy.
            match why
                .strip_prefix(&requested)
                .and_then(|r| r.strip_prefix(": "))
            {
                Some(rest) if i == 0 => write!(f, ": {rest}")?,
                _ => write!(f, "; {why}")?,
            }
        }
        f.write_str(")")?;
        match &self.memory_locked {
            StepOutcome::NotRequested => f.write_str("; memory not locked (not requested)")?,
            StepOutcome::Done => f.write_str("; memory locked")?,
            StepOutcome::Failed(why) => write!(f, "; memory NOT locked: {why}")?,
        }
        match &self.stack_prefault {
            StepOutcome::NotRequested => {}
            StepOutcome::Done => write!(
                f,
                "; stack prefaulted {} KiB",
                self.stack_prefaulted_bytes / 1024
            )?,
            StepOutcome::Failed(why) => write!(f, "; stack prefault: {why}")?,
        }
        match &self.affinity {
            Some(cpus) => write!(f, "; affinity CPUs {}", format_cpu_list(cpus))?,
            None => f.write_str("; affinity unknown")?,
        }
        if let StepOutcome::Failed(why) = &self.affinity_outcome {
            write!(f, " ({why})")?;
        }
        Ok(())
    }
}

/// Why [`apply_rt`] gave up.
#[derive(Debug, thiserror::Error)]
pub enum SchedError {
    /// The request itself is inconsistent; nothing was changed.
    #[error("invalid real-time request: {0}")]
    InvalidRequest(String),
    /// `require_rt` was set and no real-time policy could be obtained.
    #[error("no real-time policy obtained (requested {requested}, running {obtained}): {}", reasons.join("; "))]
    NoRealTime {
        /// What was asked for.
        requested: SchedPolicy,
        /// What the thread runs under now.
        obtained: ObtainedPolicy,
        /// Why each attempt was refused.
        reasons: Vec<String>,
    },
    /// The policy could not even be read back.
    #[error("{call} failed: {source}")]
    Os {
        /// The system call that failed.
        call: &'static str,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

/// Sets up the calling thread for real-time work; call it on the loop thread
/// before allocating the loop's buffers (so `MCL_FUTURE` locks them).
///
/// Order: validate → `mlockall` → stack pre-fault → policy (+ affinity, see
/// the module docs for the deadline/affinity ordering) → read back.
/// Fallbacks: `Deadline` → `Fifo { fallback_fifo_priority }` → leave the
/// inherited policy; `Fifo` → inherited policy. Every refusal is explained in
/// [`RtObtained::fallbacks`]. Memory-lock and affinity failures are reported,
/// never fatal.
///
/// # Errors
/// [`SchedError::InvalidRequest`] for impossible parameters (nothing changed),
/// [`SchedError::NoRealTime`] when `require_rt` is set and the thread ends up
/// without a real-time policy, [`SchedError::Os`] if the policy cannot be read
/// back.
pub fn apply_rt(req: &RtRequest) -> Result<RtObtained, SchedError> {
    validate(req)?;

    let memory_locked = if req.lock_memory {
        lock_memory()
    } else {
        StepOutcome::NotRequested
    };
    let (stack_prefault, stack_prefaulted_bytes) = if req.prefault_stack_bytes > 0 {
        prefault_stack(req.prefault_stack_bytes)
    } else {
        (StepOutcome::NotRequested, 0)
    };

    let mut fallbacks = Vec::new();
    let mut affinity_outcome = StepOutcome::NotRequested;
    let mut affinity_pending = req.cpu_affinity.as_deref();
    // Applied at most once, at the point the module docs describe for each policy.
    fn apply_affinity(outcome: &mut StepOutcome, pending: &mut Option<&[usize]>) {
        if let Some(cpus) = pending.take() {
            *outcome = match set_affinity(cpus) {
                Ok(()) => StepOutcome::Done,
                Err(errno) => StepOutcome::Failed(explain_affinity(cpus, errno)),
            };
        }
    }

    let mut fifo_priority = None;
    match req.policy {
        SchedPolicy::Deadline {
            runtime_ns,
            deadline_ns,
            period_ns,
        } => match set_deadline(runtime_ns, deadline_ns, period_ns) {
            Ok(()) => apply_affinity(&mut affinity_outcome, &mut affinity_pending),
            Err(errno) => {
                fallbacks.push(explain(&req.policy, errno, &SchedContext::probe()));
                fifo_priority = Some(req.fallback_fifo_priority);
            }
        },
        SchedPolicy::Fifo { priority } => fifo_priority = Some(priority),
        SchedPolicy::Other => {
            apply_affinity(&mut affinity_outcome, &mut affinity_pending);
            if let Err(errno) = set_other() {
                fallbacks.push(explain(&req.policy, errno, &SchedContext::probe()));
            }
        }
    }
    if let Some(priority) = fifo_priority {
        apply_affinity(&mut affinity_outcome, &mut affinity_pending);
        if let Err(errno) = set_fifo(priority) {
            let attempt = SchedPolicy::Fifo { priority };
            fallbacks.push(explain(&attempt, errno, &SchedContext::probe()));
        }
    }

    let (policy, reset_on_fork) = read_policy().map_err(|source| SchedError::Os {
        call: "sched_getattr",
        source,
    })?;
    let obtained = RtObtained {
        requested: req.policy,
        policy,
        reset_on_fork,
        fallbacks,
        memory_locked,
        stack_prefault,
        stack_prefaulted_bytes,
        affinity: get_affinity().ok(),
        affinity_outcome,
        tid: current_tid(),
    };
    if req.require_rt && !obtained.is_realtime() {
        let mut reasons = obtained.fallbacks.clone();
        if reasons.is_empty() {
            reasons.push(format!("requested {}", req.policy));
        }
        return Err(SchedError::NoRealTime {
            requested: req.policy,
            obtained: obtained.policy,
            reasons,
        });
    }
    Ok(obtained)
}

fn validate(req: &RtRequest) -> Result<(), SchedError> {
    let bad = |msg: String| Err(SchedError::InvalidRequest(msg));
    if let SchedPolicy::Deadline {
        runtime_ns,
        deadline_ns,
        period_ns,
    } = req.policy
    {
        if !(runtime_ns <= deadline_ns && deadline_ns <= period_ns) {
            return bad(format!(
                "{}: need runtime <= deadline <= period",
                req.policy
            ));
        }
        if runtime_ns < DL_MIN_RUNTIME_NS {
            return bad(format!(
                "{}: runtime below the kernel minimum of {DL_MIN_RUNTIME_NS} ns",
                req.policy
            ));
        }
    }
    let priorities = match req.policy {
        SchedPolicy::Fifo { priority } => [priority, req.fallback_fifo_priority],
        _ => [req.fallback_fifo_priority; 2],
    };
    for p in priorities {
        if !(1..=99).contains(&p) {
            return bad(format!("FIFO priority {p} outside 1..=99"));
        }
    }
    if let Some(cpus) = &req.cpu_affinity {
        if cpus.is_empty() {
            return bad("empty CPU affinity list".into());
        }
        if let Some(&cpu) = cpus.iter().find(|&&c| c >= CPU_SETSIZE) {
            return bad(format!("CPU {cpu} beyond CPU_SETSIZE ({CPU_SETSIZE})"));
        }
    }
    Ok(())
}

fn last_errno() -> i32 {
    io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

fn set_deadline(runtime_ns: u64, deadline_ns: u64, period_ns: u64) -> Result<(), i32> {
    let attr = SchedAttr {
        size: SCHED_ATTR_SIZE_VER0,
        sched_policy: SCHED_DEADLINE,
        sched_flags: SCHED_FLAG_RESET_ON_FORK,
        sched_runtime: runtime_ns,
        sched_deadline: deadline_ns,
        sched_period: period_ns,
        ..SchedAttr::default()
    };
    // SAFETY: `attr` is a valid, initialised `struct sched_attr` whose `size`
    // matches its layout; pid 0 is the calling thread; flags argument must be 0.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_sched_setattr,
            0 as libc::pid_t,
            &attr as *const SchedAttr,
            0 as libc::c_uint,
        )
    };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_errno())
    }
}

fn set_fifo(priority: i32) -> Result<(), i32> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall wrapper with a valid pointer; pid 0 is this thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO | SCHED_RESET_ON_FORK, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_errno())
    }
}

fn set_other() -> Result<(), i32> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: as in `set_fifo`; lowering to SCHED_OTHER needs no privilege.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_errno())
    }
}

fn read_policy() -> io::Result<(ObtainedPolicy, bool)> {
    let mut attr = SchedAttr::default();
    // SAFETY: the kernel writes at most `SCHED_ATTR_SIZE_VER0` bytes into `attr`.
    let rc = unsafe {
        libc::syscall(
            libc::SYS_sched_getattr,
            0 as libc::pid_t,
            &mut attr as *mut SchedAttr,
            SCHED_ATTR_SIZE_VER0,
            0 as libc::c_uint,
        )
    };
    if rc == 0 {
        let reset = attr.sched_flags & SCHED_FLAG_RESET_ON_FORK != 0;
        return Ok((ObtainedPolicy::from_attr(&attr), reset));
    }
    if last_errno() != libc::ENOSYS {
        return Err(io::Error::last_os_error());
    }
    // Pre-3.14 kernels have no sched_getattr; they have no deadline class either.
    // SAFETY: query calls on the calling thread with a valid out-pointer.
    let raw = unsafe { libc::sched_getscheduler(0) };
    if raw < 0 {
        return Err(io::Error::last_os_error());
    }
    let mut param = libc::sched_param { sched_priority: 0 };
    // SAFETY: see above.
    if unsafe { libc::sched_getparam(0, &mut param) } != 0 {
        return Err(io::Error::last_os_error());
    }
    let fallback = SchedAttr {
        sched_policy: (raw & !SCHED_RESET_ON_FORK) as u32,
        sched_priority: param.sched_priority as u32,
        ..SchedAttr::default()
    };
    Ok((
        ObtainedPolicy::from_attr(&fallback),
        raw & SCHED_RESET_ON_FORK != 0,
    ))
}

fn set_affinity(cpus: &[usize]) -> Result<(), i32> {
    // SAFETY: cpu_set_t is plain bits; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &cpu in cpus {
        // SAFETY: `validate` guarantees cpu < CPU_SETSIZE.
        unsafe { libc::CPU_SET(cpu, &mut set) };
    }
    // SAFETY: valid set pointer and its exact size; pid 0 is this thread.
    let rc = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if rc == 0 {
        Ok(())
    } else {
        Err(last_errno())
    }
}

fn get_affinity() -> io::Result<Vec<usize>> {
    // SAFETY: see `set_affinity`.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: the kernel fills at most size_of::<cpu_set_t>() bytes.
    let rc =
        unsafe { libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) };
    if rc != 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: reading bits of an initialised set with in-range indices.
    Ok((0..CPU_SETSIZE)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect())
}

fn lock_memory() -> StepOutcome {
    // SAFETY: no pointers involved.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        return StepOutcome::Done;
    }
    let errno = last_errno();
    let limit = rlimit(libc::RLIMIT_MEMLOCK)
        .map(|l| format!("{} KiB", l / 1024))
        .unwrap_or_else(|| "unlimited".into());
    StepOutcome::Failed(match errno {
        libc::ENOMEM => format!(
            "mlockall: ENOMEM: RLIMIT_MEMLOCK ({limit}) is smaller than the process and there \
             is no CAP_IPC_LOCK; run as root or raise `ulimit -l`"
        ),
        libc::EPERM => "mlockall: EPERM: needs CAP_IPC_LOCK (or a non-zero RLIMIT_MEMLOCK)".into(),
        e => format!("mlockall: {}", errno_name(e)),
    })
}

/// Soft limit of `resource`, `None` when unlimited or unreadable.
fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: valid out-pointer.
    if unsafe { libc::getrlimit(resource, &mut lim) } != 0 || lim.rlim_cur == libc::RLIM_INFINITY {
        None
    } else {
        Some(lim.rlim_cur)
    }
}

/// Lowest usable address of the calling thread's stack, if glibc can tell.
fn stack_low_addr() -> Option<usize> {
    // SAFETY: attr is initialised by pthread_getattr_np and destroyed after use.
    unsafe {
        let mut attr: libc::pthread_attr_t = std::mem::zeroed();
        if libc::pthread_getattr_np(libc::pthread_self(), &mut attr) != 0 {
            return None;
        }
        let mut addr: *mut libc::c_void = std::ptr::null_mut();
        let mut size: libc::size_t = 0;
        let rc = libc::pthread_attr_getstack(&attr, &mut addr, &mut size);
        libc::pthread_attr_destroy(&mut attr);
        (rc == 0).then_some(addr as usize)
    }
}

/// Touches up to `bytes` of stack below the caller, clamped to what is left.
fn prefault_stack(bytes: usize) -> (StepOutcome, usize) {
    // Leave room for the frames of whatever the loop calls after setup and for
    // the guard page; a prefault that overflows would abort the process.
    const HEADROOM_BYTES: usize = 64 * 1024;
    let marker = 0u8;
    let sp = std::hint::black_box(&marker) as *const u8 as usize;
    let available = stack_low_addr()
        .and_then(|low| sp.checked_sub(low))
        .map(|left| left.saturating_sub(HEADROOM_BYTES));
    let (n, outcome) = match available {
        Some(left) if left < bytes => (
            left,
            StepOutcome::Failed(format!(
                "clamped to {} KiB of {} KiB requested: the thread stack is too small",
                left / 1024,
                bytes / 1024
            )),
        ),
        Some(_) => (bytes, StepOutcome::Done),
        None => (
            0,
            StepOutcome::Failed("stack bounds unknown (pthread_getattr_np failed)".into()),
        ),
    };
    touch_stack(n);
    (outcome, n)
}

/// One frame of [`touch_stack`]; small enough that a frame never skips a guard page.
const STACK_CHUNK_BYTES: usize = 16 * 1024;

/// Writes one byte per page into a local array, recursing for more; never
/// inlined so each call really gets a fresh frame below the previous one.
#[inline(never)]
fn touch_stack(bytes: usize) {
    const PAGE: usize = 4096;
    let mut frame = [0u8; STACK_CHUNK_BYTES];
    let mut i = 0;
    while i < STACK_CHUNK_BYTES.min(bytes) {
        // SAFETY: i < STACK_CHUNK_BYTES; volatile so the write is not elided.
        unsafe { std::ptr::write_volatile(frame.as_mut_ptr().add(i), 1) };
        i += PAGE;
    }
    if bytes > STACK_CHUNK_BYTES {
        touch_stack(bytes - STACK_CHUNK_BYTES);
    }
    // Using the frame after the recursive call keeps it from becoming a tail call.
    std::hint::black_box(&frame);
}

/// Facts about the system that turn an errno into an actionable reason.
#[derive(Clone, Debug, Default)]
struct SchedContext {
    /// euid 0 or CAP_SYS_NICE in the effective set.
    privileged: bool,
    /// RLIMIT_RTPRIO soft limit, `None` = unlimited.
    rtprio_limit: Option<u64>,
    /// /proc/sys/kernel/sched_rt_runtime_us (-1 = unlimited).
    rt_runtime_us: Option<i64>,
    /// /proc/sys/kernel/sched_rt_period_us.
    rt_period_us: Option<i64>,
    /// cgroup-v1 cpu controller path of this thread and its cpu.rt_runtime_us.
    cgroup_rt_runtime: Option<(String, i64)>,
    /// Current affinity of the thread.
    affinity: Option<Vec<usize>>,
    /// Online CPUs.
    online: Option<Vec<usize>>,
    /// sched_deadline_period_{min,max}_us.
    dl_period_bounds_us: Option<(u64, u64)>,
}

impl SchedContext {
    fn probe() -> Self {
        let read_i64 = |path: &str| fs::read_to_string(path).ok()?.trim().parse::<i64>().ok();
        let dl_min = read_i64("/proc/sys/kernel/sched_deadline_period_min_us");
        let dl_max = read_i64("/proc/sys/kernel/sched_deadline_period_max_us");
        SchedContext {
            // SAFETY: geteuid cannot fail.
            privileged: unsafe { libc::geteuid() } == 0 || has_capability(CAP_SYS_NICE),
            rtprio_limit: rlimit(libc::RLIMIT_RTPRIO),
            rt_runtime_us: read_i64("/proc/sys/kernel/sched_rt_runtime_us"),
            rt_period_us: read_i64("/proc/sys/kernel/sched_rt_period_us"),
            cgroup_rt_runtime: cgroup_rt_runtime(),
            affinity: get_affinity().ok(),
            online: fs::read_to_string("/sys/devices/system/cpu/online")
                .ok()
                .and_then(|s| parse_cpu_list(&s)),
            dl_period_bounds_us: dl_min.zip(dl_max).map(|(a, b)| (a as u64, b as u64)),
        }
    }

    fn affinity_covers_online(&self) -> Option<bool> {
        let (aff, online) = (self.affinity.as_ref()?, self.online.as_ref()?);
        Some(online.iter().all(|c| aff.contains(c)))
    }

    fn cpu_count(&self) -> usize {
        self.online.as_ref().map_or(1, |o| o.len().max(1))
    }
}

const CAP_SYS_NICE: u32 = 23;

fn has_capability(cap: u32) -> bool {
    let Ok(status) = fs::read_to_string("/proc/thread-self/status") else {
        return false;
    };
    status
        .lines()
        .find_map(|l| l.strip_prefix("CapEff:"))
        .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        .is_some_and(|bits| bits & (1 << cap) != 0)
}

/// cgroup-v1 `cpu.rt_runtime_us` of this thread's group (only exists with
/// CONFIG_RT_GROUP_SCHED, where a group with 0 refuses real-time tasks).
fn cgroup_rt_runtime() -> Option<(String, i64)> {
    let cgroups = fs::read_to_string("/proc/thread-self/cgroup").ok()?;
    let path = cgroups.lines().find_map(|line| {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        controllers
            .split(',')
            .any(|c| c == "cpu")
            .then(|| (controllers.to_string(), path.to_string()))
    })?;
    let (controllers, rel) = path;
    for mount in [
        format!("/sys/fs/cgroup/{controllers}"),
        "/sys/fs/cgroup/cpu".into(),
    ] {
        let file = format!("{}{}/cpu.rt_runtime_us", mount, rel.trim_end_matches('/'));
        if let Some(v) = fs::read_to_string(&file)
            .ok()
            .and_then(|s| s.trim().parse().ok())
        {
            return Some((file, v));
        }
    }
    None
}

/// Short symbolic name of an errno value.
fn errno_name(errno: i32) -> String {
    let name = match errno {
        libc::EPERM => "EPERM",
        libc::EBUSY => "EBUSY",
        libc::EINVAL => "EINVAL",
        libc::ENOSYS => "ENOSYS",
        libc::E2BIG => "E2BIG",
        libc::ESRCH => "ESRCH",
        libc::EAGAIN => "EAGAIN",
        libc::ENOMEM => "ENOMEM",
        libc::EACCES => "EACCES",
        libc::EFAULT => "EFAULT",
        e => return format!("errno {e}"),
    };
    name.to_string()
}

/// `"<attempt>: <ERRNO>: <human reason>"` for a refused policy switch.
fn explain(attempt: &SchedPolicy, errno: i32, ctx: &SchedContext) -> String {
    format!(
        "{attempt}: {}: {}",
        errno_name(errno),
        explain_reason(attempt, errno, ctx)
    )
}

fn explain_reason(attempt: &SchedPolicy, errno: i32, ctx: &SchedContext) -> String {
    let rt_group_zero = ctx
        .cgroup_rt_runtime
        .as_ref()
        .filter(|(_, v)| *v == 0)
        .map(|(file, _)| file.clone());
    match (attempt, errno) {
        (SchedPolicy::Deadline { .. }, libc::EPERM) => {
            if !ctx.privileged {
                "SCHED_DEADLINE needs root or CAP_SYS_NICE (RLIMIT_RTPRIO does not grant it)".into()
            } else if ctx.affinity_covers_online() == Some(false) {
                format!(
                    "the thread's CPU affinity ({}) does not cover the whole root domain \
                     (online CPUs {}); SCHED_DEADLINE needs it all, e.g. drop taskset/cpuset \
                     pinning or give the thread an exclusive cpuset partition",
                    format_cpu_list(ctx.affinity.as_deref().unwrap_or(&[])),
                    format_cpu_list(ctx.online.as_deref().unwrap_or(&[]))
                )
            } else if ctx.rt_runtime_us == Some(0) {
                "no deadline bandwidth: /proc/sys/kernel/sched_rt_runtime_us is 0".into()
            } else {
                "refused although privileged: a container, seccomp or LSM policy may forbid \
                 SCHED_DEADLINE, or the affinity is narrower than the root domain"
                    .into()
            }
        }
        (
            SchedPolicy::Deadline {
                runtime_ns,
                period_ns,
                ..
            },
            libc::EBUSY,
        ) => {
            let share = *runtime_ns as f64 / (*period_ns).max(1) as f64;
            let limit = match (ctx.rt_runtime_us, ctx.rt_period_us) {
                (Some(r), Some(p)) if r >= 0 && p > 0 => format!(
                    "{:.2} CPU ({} CPUs x sched_rt_runtime_us/sched_rt_period_us = {r}/{p})",
                    ctx.cpu_count() as f64 * r as f64 / p as f64,
                    ctx.cpu_count()
                ),
                _ => "the root domain's deadline bandwidth".into(),
            };
            format!(
                "deadline admission control refused: runtime/period = {share:.2} CPU on top of \
                 the deadline tasks and servers already admitted exceeds {limit}; lower the \
                 runtime or stop other deadline tasks"
            )
        }
        (SchedPolicy::Deadline { .. }, libc::EINVAL) => {
            let bounds = ctx
                .dl_period_bounds_us
                .map(|(lo, hi)| format!("{lo}..={hi} us"))
                .unwrap_or_else(|| "sched_deadline_period_{min,max}_us".into());
            format!(
                "invalid deadline parameters: need {DL_MIN_RUNTIME_NS} ns <= runtime <= deadline \
                 <= period and a period within {bounds}"
            )
        }
        (SchedPolicy::Deadline { .. }, libc::ENOSYS | libc::E2BIG) => {
            "this kernel has no usable sched_setattr (SCHED_DEADLINE needs Linux 3.14+)".into()
        }
        (SchedPolicy::Fifo { priority }, libc::EPERM) => {
            if !ctx.privileged {
                let limit = ctx
                    .rtprio_limit
                    .map_or_else(|| "unlimited".to_string(), |l| l.to_string());
                format!(
                    "need root or CAP_SYS_NICE, or RLIMIT_RTPRIO >= {priority} (now {limit}; \
                     raise it with `ulimit -r` or rtprio in /etc/security/limits.conf)"
                )
            } else if let Some(file) = rt_group_zero {
                format!(
                    "RT group scheduling: {file} is 0, so the kernel admits no real-time task \
                     in this cgroup; write a runtime there (and in its parents) or move the \
                     process to a cgroup that has one"
                )
            } else if ctx.rt_runtime_us == Some(0) {
                "RT throttling: /proc/sys/kernel/sched_rt_runtime_us is 0, no real-time runtime \
                 is available"
                    .into()
            } else {
                "refused although privileged: a container, seccomp or LSM policy may forbid \
                 real-time scheduling"
                    .into()
            }
        }
        (SchedPolicy::Fifo { priority }, libc::EINVAL) => {
            format!("priority {priority} outside the SCHED_FIFO range 1..=99")
        }
        (_, libc::ESRCH) => "thread not found".into(),
        (_, e) => format!("unexpected error ({})", io::Error::from_raw_os_error(e)),
    }
}

fn explain_affinity(cpus: &[usize], errno: i32) -> String {
    let list = format_cpu_list(cpus);
    match errno {
        libc::EBUSY | libc::EPERM => format!(
            "affinity {list} not applied: {}: a SCHED_DEADLINE thread must be allowed on every \
             CPU of its root domain; pin it with an exclusive cpuset partition instead",
            errno_name(errno)
        ),
        libc::EINVAL => format!(
            "affinity {list} not applied: EINVAL: none of these CPUs is online or allowed by \
             the cpuset"
        ),
        e => format!("affinity {list} not applied: {}", errno_name(e)),
    }
}

/// Parses a kernel CPU list such as `0-3,6,8-9`.
fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => out.extend(a.parse::<usize>().ok()?..=b.parse::<usize>().ok()?),
            None => out.push(part.parse().ok()?),
        }
    }
    Some(out)
}

/// Formats sorted CPU numbers the way the kernel does (`0-3,6`).
pub fn format_cpu_list(cpus: &[usize]) -> String {
    let mut out = String::new();
    let mut i = 0;
    while i < cpus.len() {
        let start = cpus[i];
        let mut end = start;
        while i + 1 < cpus.len() && cpus[i + 1] == end + 1 {
            i += 1;
            end = cpus[i];
        }
        if !out.is_empty() {
            out.push(',');
        }
        if end == start {
            out.push_str(&start.to_string());
        } else {
            out.push_str(&format!("{start}-{end}"));
        }
        i += 1;
    }
    out
}

/// Kernel thread id of the calling thread.
pub fn current_tid() -> i32 {
    // SAFETY: gettid cannot fail.
    unsafe { libc::gettid() }
}

/// Holds `/dev/cpu_dma_latency` open with a target, keeping CPUs out of deep
/// C-states for as long as it lives (cyclictest does this with 0 µs by default,
/// so a fair comparison needs it too).
#[derive(Debug)]
pub struct CpuDmaLatencyGuard {
    _file: fs::File,
}

impl CpuDmaLatencyGuard {
    /// Requests a maximum wake-up latency of `latency_us` (0 = stay in C0/C1).
    ///
    /// # Errors
    /// The file cannot be opened or written (needs root; absent in some VMs).
    pub fn request(latency_us: i32) -> io::Result<Self> {
        use std::io::Write;
        let mut file = fs::OpenOptions::new()
            .write(true)
            .open("/dev/cpu_dma_latency")?;
        // The PM QoS interface takes a raw native-endian s32, not text.
        file.write_all(&latency_us.to_ne_bytes())?;
        Ok(CpuDmaLatencyGuard { _file: file })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ctx_unprivileged() -> SchedContext {
        SchedContext {
            privileged: false,
            rtprio_limit: Some(0),
            rt_runtime_us: Some(950_000),
            rt_period_us: Some(1_000_000),
            cgroup_rt_runtime: None,
            affinity: Some(vec![0, 1]),
            online: Some(vec![0, 1]),
            dl_period_bounds_us: Some((100, 4_194_304)),
        }
    }

    fn ctx_root() -> SchedContext {
        SchedContext {
            privileged: true,
            rtprio_limit: None,
            ..ctx_unprivileged()
        }
    }

    const DL: SchedPolicy = SchedPolicy::Deadline {
        runtime_ns: 200_000,
        deadline_ns: 1_000_000,
        period_ns: 1_000_000,
    };
    const FIFO80: SchedPolicy = SchedPolicy::Fifo { priority: 80 };

    #[test]
    fn fifo_eperm_unprivileged_names_capability_and_rlimit() {
        let why = explain(&FIFO80, libc::EPERM, &ctx_unprivileged());
        assert!(why.starts_with("fifo 80: EPERM: "), "{why}");
        assert!(why.contains("CAP_SYS_NICE"), "{why}");
        assert!(why.contains("RLIMIT_RTPRIO >= 80 (now 0"), "{why}");
    }

    #[test]
    fn fifo_eperm_as_root_points_at_zero_rt_group_runtime() {
        let file = "/sys/fs/cgroup/cpu/bench/cpu.rt_runtime_us".to_string();
        let ctx = SchedContext {
            cgroup_rt_runtime: Some((file.clone(), 0)),
            ..ctx_root()
        };
        let why = explain(&FIFO80, libc::EPERM, &ctx);
        assert!(why.contains("RT group scheduling"), "{why}");
        assert!(why.contains(&file), "{why}");

        let ctx = SchedContext {
            rt_runtime_us: Some(0),
            ..ctx_root()
        };
        let why = explain(&FIFO80, libc::EPERM, &ctx);
        assert!(why.contains("sched_rt_runtime_us is 0"), "{why}");
    }

    #[test]
    fn deadline_ebusy_is_admission_control_with_bandwidth_figures() {
        let why = explain(&DL, libc::EBUSY, &ctx_root());
        assert!(
            why.starts_with("deadline runtime=200us deadline=1000us period=1000us: EBUSY: "),
            "{why}"
        );
        assert!(why.contains("admission control"), "{why}");
        // 200 µs / 1000 µs, and 2 CPUs × 950000/1000000.
        assert!(why.contains("0.20 CPU"), "{why}");
        assert!(why.contains("1.90 CPU"), "{why}");
    }

    #[test]
    fn deadline_eperm_distinguishes_privilege_and_affinity() {
        let why = explain(&DL, libc::EPERM, &ctx_unprivileged());
        assert!(why.contains("needs root or CAP_SYS_NICE"), "{why}");

        let pinned = SchedContext {
            affinity: Some(vec![1]),
            ..ctx_root()
        };
        let why = explain(&DL, libc::EPERM, &pinned);
        assert!(why.contains("root domain"), "{why}");
        assert!(why.contains("affinity (1)"), "{why}");
    }

    #[test]
    fn einval_and_unknown_errno_are_explained() {
        let why = explain(&DL, libc::EINVAL, &ctx_root());
        assert!(why.contains("100..=4194304 us"), "{why}");
        let why = explain(
            &SchedPolicy::Fifo { priority: 120 },
            libc::EINVAL,
            &ctx_root(),
        );
        assert!(why.contains("priority 120 outside"), "{why}");
        let why = explain(&FIFO80, 4242, &ctx_root());
        assert!(
            why.starts_with("fifo 80: errno 4242: unexpected error"),
            "{why}"
        );
    }

    #[test]
    fn cpu_lists_round_trip() {
        assert_eq!(
            parse_cpu_list("0-3,6,8-9\n"),
            Some(vec![0, 1, 2, 3, 6, 8, 9])
        );
        assert_eq!(format_cpu_list(&[0, 1, 2, 3, 6, 8, 9]), "0-3,6,8-9");
        assert_eq!(format_cpu_list(&[5]), "5");
        assert_eq!(parse_cpu_list("x"), None);
    }

    #[test]
    fn policy_display() {
        assert_eq!(
            DL.to_string(),
            "deadline runtime=200us deadline=1000us period=1000us"
        );
        assert_eq!(FIFO80.to_string(), "fifo 80");
        let obtained = ObtainedPolicy::Deadline {
            runtime_ns: 200_500,
            deadline_ns: 1_000_000,
            period_ns: 1_000_000,
        };
        assert_eq!(
            obtained.to_string(),
            "SCHED_DEADLINE runtime=200500ns deadline=1000us period=1000us"
        );
    }

    #[test]
    fn obtained_display_folds_the_first_reason_into_the_request() {
        let got = RtObtained {
            requested: DL,
            policy: ObtainedPolicy::Other { nice: 0 },
            reset_on_fork: false,
            fallbacks: vec![
                "deadline runtime=200us deadline=1000us period=1000us: EBUSY: full".into(),
                "fifo 80: EPERM: no".into(),
            ],
            memory_locked: StepOutcome::Failed("mlockall: EPERM".into()),
            stack_prefault: StepOutcome::NotRequested,
            stack_prefaulted_bytes: 0,
            affinity: Some(vec![0, 1]),
            affinity_outcome: StepOutcome::NotRequested,
            tid: 1,
        };
        assert_eq!(
            got.to_string(),
            "policy: SCHED_OTHER (requested deadline runtime=200us deadline=1000us \
             period=1000us: EBUSY: full; fifo 80: EPERM: no); memory NOT locked: mlockall: \
             EPERM; affinity CPUs 0-1"
        );
        assert!(!got.got_requested());
    }

    #[test]
    fn invalid_requests_are_rejected_before_touching_the_thread() {
        let bad_dl = RtRequest {
            policy: SchedPolicy::Deadline {
                runtime_ns: 2_000_000,
                deadline_ns: 1_000_000,
                period_ns: 1_000_000,
            },
            ..RtRequest::default()
        };
        assert!(matches!(
            apply_rt(&bad_dl),
            Err(SchedError::InvalidRequest(_))
        ));
        let bad_prio = RtRequest {
            policy: SchedPolicy::Fifo { priority: 0 },
            ..RtRequest::default()
        };
        assert!(matches!(
            apply_rt(&bad_prio),
            Err(SchedError::InvalidRequest(_))
        ));
        let bad_cpu = RtRequest {
            cpu_affinity: Some(vec![CPU_SETSIZE]),
            ..RtRequest::default()
        };
        assert!(matches!(
            apply_rt(&bad_cpu),
            Err(SchedError::InvalidRequest(_))
        ));
    }

    /// Runs `f` on a fresh thread so policy changes never leak into the test harness.
    fn on_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        std::thread::spawn(f).join().expect("test thread panicked")
    }

    #[test]
    fn apply_other_needs_no_privilege() {
        let got = on_thread(|| {
            apply_rt(&RtRequest {
                prefault_stack_bytes: 64 * 1024,
                ..RtRequest::default()
            })
        })
        .expect("SCHED_OTHER must always be obtainable");
        assert_eq!(got.policy, ObtainedPolicy::Other { nice: 0 });
        assert!(got.fallbacks.is_empty(), "{:?}", got.fallbacks);
        assert!(got.got_requested());
        assert!(!got.is_realtime());
        assert_eq!(got.memory_locked, StepOutcome::NotRequested);
        assert_eq!(got.stack_prefault, StepOutcome::Done);
        assert_eq!(got.stack_prefaulted_bytes, 64 * 1024);
        assert!(got
            .to_string()
            .starts_with("policy: SCHED_OTHER (requested other)"));
    }

    #[test]
    fn require_rt_turns_other_into_an_error() {
        let err = on_thread(|| {
            apply_rt(&RtRequest {
                require_rt: true,
                ..RtRequest::default()
            })
        })
        .expect_err("SCHED_OTHER is not real-time");
        assert!(matches!(err, SchedError::NoRealTime { .. }), "{err}");
    }

    #[test]
    fn oversized_prefault_is_clamped_not_fatal() {
        let (outcome, bytes) = on_thread(|| {
            let req = RtRequest {
                prefault_stack_bytes: 1 << 30,
                ..RtRequest::default()
            };
            let got = apply_rt(&req).expect("other");
            (got.stack_prefault, got.stack_prefaulted_bytes)
        });
        assert!(outcome.failure().is_some_and(|w| w.contains("clamped")));
        assert!(bytes < 1 << 30);
    }

    #[test]
    fn fifo_is_obtained_or_explained() {
        let got = on_thread(|| apply_rt(&RtRequest::fifo(10))).expect("not require_rt");
        if got.policy == (ObtainedPolicy::Fifo { priority: 10 }) {
            assert!(got.fallbacks.is_empty());
            assert!(got.reset_on_fork);
        } else {
            assert_eq!(got.fallbacks.len(), 1);
            assert!(
                got.fallbacks[0].starts_with("fifo 10: E"),
                "{:?}",
                got.fallbacks
            );
        }
    }
}
