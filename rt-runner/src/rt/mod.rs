//! Real time: the scheduling policy of a thread (with its fallbacks and the reasons
//! for them), the cycle pacer, the one monotonic clock, and the timing statistics.
//!
//! | file | what |
//! | --- | --- |
//! | `sched.rs` | [`RtRequest`], [`apply_rt`]: deadline → FIFO → OTHER, mlockall, affinity, explained fallbacks |
//! | `pacer.rs` | [`CyclePacer`]: the absolute `clock_nanosleep` grid, or `sched_yield` under deadline |
//! | `clock.rs` | [`monotonic_now_ns`], [`sleep_until_ns`]; [`ClockAnchor`], the wall time of a log |
//! | `timing.rs` | HDR histograms and the cyclictest-style summary |
//! | `guard.rs` | [`TimingGuard`]: overrun-ratio and time-base-slip limits (a collapse is a fault) |

pub(crate) mod clock;
mod explain;
pub(crate) mod guard;
mod memory;
mod obtained;
pub(crate) mod pacer;
pub(crate) mod sched;
pub mod timing;

pub use clock::{monotonic_now_ns, sleep_until_ns, ClockAnchor, ClockSync, SystemClock, WallClock};
pub use guard::{TimingGuard, TimingGuardSummary, TimingLimits};
pub use pacer::{CyclePacer, Wake, WakeMode};
pub use sched::{
    apply_rt, current_tid, format_cpu_list, CpuDmaLatencyGuard, ObtainedPolicy, RtObtained,
    RtRequest, SchedError, SchedPolicy, SchedulingOverrides, StepOutcome,
    DEFAULT_FALLBACK_FIFO_PRIORITY, DEFAULT_PREFAULT_STACK_BYTES,
};
pub use timing::{TimingStats, TimingSummary};
