//! What the kernel gave the thread, read back after [`super::apply_rt`]: the policy it
//! enforces, each step's outcome and, in plain words, why a better policy was refused.

use std::fmt;

use super::sched::{format_cpu_list, Ns, SchedAttr, SchedPolicy, SCHED_DEADLINE};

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

    pub(super) fn matches_request(&self, req: &SchedPolicy) -> bool {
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

    pub(super) fn from_attr(attr: &SchedAttr) -> Self {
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
