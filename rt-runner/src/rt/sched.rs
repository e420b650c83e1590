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

use super::explain::*;
use super::memory::*;
pub use super::obtained::{ObtainedPolicy, RtObtained, StepOutcome};
use crate::config::{PolicyName, SchedulingSection};

/// `SCHED_DEADLINE` from `<linux/sched.h>`; the `libc` crate does not export it.
pub(super) const SCHED_DEADLINE: u32 = 6;
/// Policy flag for `sched_setscheduler` (`SCHED_RESET_ON_FORK` in `<linux/sched.h>`).
pub(super) const SCHED_RESET_ON_FORK: libc::c_int = 0x4000_0000;
/// `sched_attr.sched_flags` bit with the same meaning as [`SCHED_RESET_ON_FORK`].
const SCHED_FLAG_RESET_ON_FORK: u64 = 0x01;
/// The kernel rejects deadline runtimes below `1 << DL_SCALE` ns.
pub(super) const DL_MIN_RUNTIME_NS: u64 = 1 << 10;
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
pub(super) struct SchedAttr {
    pub(super) size: u32,
    pub(super) sched_policy: u32,
    pub(super) sched_flags: u64,
    pub(super) sched_nice: i32,
    pub(super) sched_priority: u32,
    pub(super) sched_runtime: u64,
    pub(super) sched_deadline: u64,
    pub(super) sched_period: u64,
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
pub(super) struct Ns(pub(super) u64);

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
                    runtime_ns: s.runtime_us_for(period_us) * 1000,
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

pub(super) fn last_errno() -> i32 {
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

pub(super) fn get_affinity() -> io::Result<Vec<usize>> {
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
