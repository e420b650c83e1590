//! [`TimingGuard`]: a timing collapse is a fault, not a statistic.
//!
//! Two limits from `[scheduling]`, checked once per cycle in O(1) without allocating:
//!
//! * **Overrun ratio** (`max_overrun_ratio`): the fraction of overrun cycles in each block of
//!   [`WINDOW_CYCLES`] cycles. A loop that is late every other cycle no longer runs the
//!   plant in real time, whatever the overrun policy.
//! * **Time-base slip** (`max_time_slip_ms`): how far plant time has fallen behind the wall
//!   clock since the first cycle. The plant advances one period per executed cycle, so
//!   every grid point the pacer skips under `overrun = "skip"` puts the simulation one
//!   period further behind the rig and the road; the slip is that backlog (plus the current
//!   wake-up latency).
//!
//! What crossing a limit does is `on_timing_fault`: `stop` (the default) takes the bench to
//! the safe state with reason `timing_collapse`; `report` only records it in the summary.

use serde::Serialize;

use super::pacer::Wake;
use crate::config::{SchedulingSection, TimingFaultAction};

/// Cycles per block of the overrun-ratio limit.
pub const WINDOW_CYCLES: u64 = 1000;

/// Which limit the timing crossed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TimingFault {
    /// More than `max_overrun_ratio` of a block's cycles overran.
    OverrunRatio,
    /// Plant time fell more than `max_time_slip_ms` behind the wall clock.
    TimeSlip,
}

impl TimingFault {
    /// Machine name.
    pub fn as_str(self) -> &'static str {
        match self {
            TimingFault::OverrunRatio => "overrun_ratio",
            TimingFault::TimeSlip => "time_slip",
        }
    }
}

/// The limits, from `[scheduling]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingLimits {
    /// Largest tolerated fraction of overrun cycles per block of [`WINDOW_CYCLES`].
    pub max_overrun_ratio: f64,
    /// Largest tolerated lag of plant time behind the wall clock, ns.
    pub max_time_slip_ns: u64,
    /// Go to the safe state when a limit is crossed (else only report it).
    pub stop: bool,
}

impl TimingLimits {
    /// The limits `[scheduling]` configures.
    pub fn from_scheduling(s: &SchedulingSection) -> Self {
        Self {
            max_overrun_ratio: s.max_overrun_ratio,
            max_time_slip_ns: (s.max_time_slip_ms * 1e6) as u64,
            stop: s.on_timing_fault == TimingFaultAction::Stop,
        }
    }
}

/// What the guard saw over a run (in the run summary under `timing_guard`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct TimingGuardSummary {
    /// Plant time behind the wall clock at the last cycle, ms.
    pub time_slip_ms: f64,
    /// The largest slip seen, ms.
    pub max_time_slip_ms: f64,
    /// The worst overrun ratio of a complete block.
    pub worst_overrun_ratio: f64,
    /// The first limit crossed, if any.
    pub fault: Option<TimingFault>,
    /// The cycle at which it was crossed.
    pub fault_cycle: Option<u64>,
}

/// Checks the timing of every cycle against [`TimingLimits`]. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct TimingGuard {
    limits: TimingLimits,
    period_ns: u64,
    first_wake_ns: Option<u64>,
    block_cycles: u64,
    block_overruns: u64,
    summary: TimingGuardSummary,
    max_slip_ns: i64,
    slip_ns: i64,
}

impl TimingGuard {
    /// A guard for a loop of `period_ns`.
    pub fn new(limits: TimingLimits, period_ns: u64) -> Self {
        Self {
            limits,
            period_ns,
            first_wake_ns: None,
            block_cycles: 0,
            block_overruns: 0,
            summary: TimingGuardSummary::default(),
            max_slip_ns: 0,
            slip_ns: 0,
        }
    }

    /// Once per cycle, after it ran: `wake` is this cycle's wake, `overrun` whether it
    /// overran, `plant_steps` the plant steps taken so far including this cycle's. Returns
    /// true when a limit was crossed just now and the configured action is `stop`.
    #[inline]
    pub fn observe(&mut self, wake: &Wake, overrun: bool, plant_steps: u64) -> bool {
        let first = *self.first_wake_ns.get_or_insert(wake.actual_ns);
        let wall = wake.actual_ns.saturating_sub(first) as i64;
        let plant = plant_steps.saturating_sub(1).saturating_mul(self.period_ns) as i64;
        self.slip_ns = wall - plant;
        self.max_slip_ns = self.max_slip_ns.max(self.slip_ns);
        let mut crossed = None;
        if self.slip_ns > self.limits.max_time_slip_ns as i64 {
            crossed = Some(TimingFault::TimeSlip);
        }
        self.block_cycles += 1;
        self.block_overruns += u64::from(overrun);
        if self.block_cycles == WINDOW_CYCLES {
            let ratio = self.block_overruns as f64 / WINDOW_CYCLES as f64;
            self.summary.worst_overrun_ratio = self.summary.worst_overrun_ratio.max(ratio);
            if ratio > self.limits.max_overrun_ratio {
                crossed = crossed.or(Some(TimingFault::OverrunRatio));
            }
            self.block_cycles = 0;
            self.block_overruns = 0;
        }
        match crossed {
            Some(f) if self.summary.fault.is_none() => {
                self.summary.fault = Some(f);
                self.summary.fault_cycle = Some(plant_steps);
                self.limits.stop
            }
            _ => false,
        }
    }

    /// The figures so far.
    pub fn summary(&self) -> TimingGuardSummary {
        TimingGuardSummary {
            time_slip_ms: self.slip_ns as f64 * 1e-6,
            max_time_slip_ms: self.max_slip_ns as f64 * 1e-6,
            ..self.summary
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    fn wake(k: u64, missed_so_far: u64) -> Wake {
        let t = 1_000_000_000 + (k + missed_so_far) * P;
        Wake {
            cycle: k + missed_so_far,
            scheduled_ns: t,
            actual_ns: t + 20_000,
            latency_ns: 20_000,
            missed: 0,
        }
    }

    fn limits(stop: bool) -> TimingLimits {
        TimingLimits {
            max_overrun_ratio: 0.2,
            max_time_slip_ns: 50 * P,
            stop,
        }
    }

    #[test]
    fn a_loop_on_time_is_never_a_fault() {
        let mut g = TimingGuard::new(limits(true), P);
        for k in 0..5000 {
            assert!(!g.observe(&wake(k, 0), k % 10 == 0, k + 1));
        }
        let s = g.summary();
        assert_eq!(s.fault, None);
        assert!(s.max_time_slip_ms < 0.1, "{s:?}");
        assert!((s.worst_overrun_ratio - 0.1).abs() < 1e-12, "{s:?}");
    }

    #[test]
    fn skipped_cycles_make_plant_time_slip_until_the_limit() {
        // Every 10th cycle skips 2 grid points: 0.2 periods of slip per cycle.
        let mut g = TimingGuard::new(limits(true), P);
        let mut missed = 0;
        let mut tripped = None;
        for k in 0..1000u64 {
            if k % 10 == 9 {
                missed += 2;
            }
            if g.observe(&wake(k, missed), false, k + 1) {
                tripped = Some(k);
                break;
            }
        }
        let k = tripped.expect("the slip limit trips");
        // 50 ms of slip at 0.2 ms per cycle: about cycle 250.
        assert!((240..=260).contains(&k), "tripped at {k}");
        let s = g.summary();
        assert_eq!(s.fault, Some(TimingFault::TimeSlip));
        assert!(s.time_slip_ms > 50.0, "{s:?}");
    }

    #[test]
    fn too_many_overruns_in_a_block_is_a_fault_and_report_only_does_not_stop() {
        let mut g = TimingGuard::new(limits(false), P);
        for k in 0..WINDOW_CYCLES {
            assert!(!g.observe(&wake(k, 0), k % 2 == 0, k + 1));
        }
        let s = g.summary();
        assert_eq!(s.fault, Some(TimingFault::OverrunRatio));
        assert_eq!(s.fault_cycle, Some(WINDOW_CYCLES));
        assert!((s.worst_overrun_ratio - 0.5).abs() < 1e-12);
    }
}
