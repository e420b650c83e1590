//! Why the kernel refused a scheduling request, in plain words: the errno, the
//! privileges and limits of this process, and the cgroup and deadline-bandwidth
//! settings that explain it.

use std::fs;
use std::io;

use super::memory::rlimit;
use super::sched::{format_cpu_list, get_affinity, SchedPolicy, DL_MIN_RUNTIME_NS};

/// Facts about the system that turn an errno into an actionable reason.
#[derive(Clone, Debug, Default)]
pub(super) struct SchedContext {
    /// euid 0 or CAP_SYS_NICE in the effective set.
    pub(super) privileged: bool,
    /// RLIMIT_RTPRIO soft limit, `None` = unlimited.
    pub(super) rtprio_limit: Option<u64>,
    /// /proc/sys/kernel/sched_rt_runtime_us (-1 = unlimited).
    pub(super) rt_runtime_us: Option<i64>,
    /// /proc/sys/kernel/sched_rt_period_us.
    pub(super) rt_period_us: Option<i64>,
    /// cgroup-v1 cpu controller path of this thread and its cpu.rt_runtime_us.
    pub(super) cgroup_rt_runtime: Option<(String, i64)>,
    /// Current affinity of the thread.
    pub(super) affinity: Option<Vec<usize>>,
    /// Online CPUs.
    pub(super) online: Option<Vec<usize>>,
    /// sched_deadline_period_{min,max}_us.
    pub(super) dl_period_bounds_us: Option<(u64, u64)>,
}

impl SchedContext {
    pub(super) fn probe() -> Self {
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

    pub(super) fn affinity_covers_online(&self) -> Option<bool> {
        let (aff, online) = (self.affinity.as_ref()?, self.online.as_ref()?);
        Some(online.iter().all(|c| aff.contains(c)))
    }

    pub(super) fn cpu_count(&self) -> usize {
        self.online.as_ref().map_or(1, |o| o.len().max(1))
    }
}

pub(super) const CAP_SYS_NICE: u32 = 23;

pub(super) fn has_capability(cap: u32) -> bool {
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
pub(super) fn cgroup_rt_runtime() -> Option<(String, i64)> {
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
pub(super) fn errno_name(errno: i32) -> String {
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
pub(super) fn explain(attempt: &SchedPolicy, errno: i32, ctx: &SchedContext) -> String {
    format!(
        "{attempt}: {}: {}",
        errno_name(errno),
        explain_reason(attempt, errno, ctx)
    )
}

pub(super) fn explain_reason(attempt: &SchedPolicy, errno: i32, ctx: &SchedContext) -> String {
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

pub(super) fn explain_affinity(cpus: &[usize], errno: i32) -> String {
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
pub(super) fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in s.trim().split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => out.extend(a.parse::<usize>().ok()?..=b.parse::<usize>().ok()?),
            None => out.push(part.parse().ok()?),
        }
    }
    Some(out)
}
