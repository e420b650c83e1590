//! [`CyclePacer`]: the loop's absolute `CLOCK_MONOTONIC` grid.
//!
//! Latency is "actual wake minus programmed absolute wake", the same definition as
//! `cyclictest` in its default `clock_nanosleep(TIMER_ABSTIME)` mode, so the numbers of
//! `rt-runner jitter` and `cyclictest -m -p 80 -i 1000` compare 1:1.

use std::fmt;

use super::clock::{monotonic_now_ns, sleep_until_ns};
use super::sched::{SCHED_DEADLINE, SCHED_RESET_ON_FORK};

/// How [`CyclePacer::wait_next`] blocks until the next cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WakeMode {
    /// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` to the grid point,
    /// exactly like cyclictest. Works under every policy.
    AbsoluteSleep,
    /// `sched_yield()` at the end of each job under `SCHED_DEADLINE`: the
    /// kernel throttles the thread until its next period and releases it at
    /// the period boundary. See [`CyclePacer`] for how latency is measured.
    /// Falls back to [`WakeMode::AbsoluteSleep`] if the thread is not deadline.
    DeadlineYield,
}

impl WakeMode {
    /// Stable lower-case name for reports (`absolute_sleep`, `deadline_yield`).
    pub fn as_str(&self) -> &'static str {
        match self {
            WakeMode::AbsoluteSleep => "absolute_sleep",
            WakeMode::DeadlineYield => "deadline_yield",
        }
    }
}

impl fmt::Display for WakeMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One wake-up of the paced loop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Wake {
    /// Grid index of this wake: `scheduled_ns == epoch_ns + cycle * period_ns`.
    /// Jumps by `1 + missed`.
    pub cycle: u64,
    /// Grid time this wake belongs to, `CLOCK_MONOTONIC` ns.
    pub scheduled_ns: u64,
    /// When the thread actually ran again, `CLOCK_MONOTONIC` ns.
    pub actual_ns: u64,
    /// `actual_ns - scheduled_ns`; negative only in deadline-yield mode.
    pub latency_ns: i64,
    /// Grid points skipped since the previous wake (overrun policy `skip`).
    pub missed: u64,
}

/// Paces a loop on an absolute `CLOCK_MONOTONIC` grid `epoch_ns + k * period_ns`.
///
/// Overrun policy is `skip`: when [`wait_next`](Self::wait_next) is called a
/// full period or more after the grid point it was heading for, the grid
/// points in the past are dropped, the pacer sleeps to the next future grid
/// point and reports how many were dropped in [`Wake::missed`]. A call that is
/// late by less than a period returns at once for that grid point (late, not
/// skipped), so one slow cycle costs latency, not a control update. The grid
/// never shifts, so timing errors do not accumulate.
///
/// In [`WakeMode::DeadlineYield`] the kernel, not the pacer, chooses the wake
/// time: job releases follow the kernel's own period grid, anchored when
/// `SCHED_DEADLINE` was set and timed by the scheduler clock. [`CyclePacer::new`]
/// therefore yields 8 times to estimate that grid (earliest observed release)
/// and uses it as the pacer grid; latency is then measured against the pacer
/// grid anyway, because that is when the bench expects the cycle to run.
/// The kernel's grid does not stay put: when a job misses its deadline (a VM
/// stall, an overrun) the constant-bandwidth server resets the deadline to
/// "now + deadline", shifting every later release by an arbitrary phase (seen
/// here: +300 µs for good after one stall), and the scheduler clock drifts
/// slowly against `CLOCK_MONOTONIC`. So after any wake more than `period/8`
/// late, the next wait is one absolute sleep to the pacer grid instead of a
/// yield: the wake-up re-anchors the kernel's deadline to the pacer grid
/// (counted in [`resyncs`](Self::resyncs)). Consequences: latency in this mode
/// is relative to an estimated origin, so it can come out slightly negative
/// (counted, then clamped, by the statistics); a wake a period or more late is
/// attributed to the latest grid point at or before it (the kernel released a
/// later job), so `missed` counts whole periods lost. `new` costs about 8
/// periods here. [`WakeMode::AbsoluteSleep`] under `SCHED_DEADLINE` has none of
/// these issues and is the recommended combination.
#[derive(Clone, Debug)]
pub struct CyclePacer {
    period_ns: u64,
    requested_mode: WakeMode,
    mode: WakeMode,
    epoch_ns: u64,
    next_ns: u64,
    next_cycle: u64,
    resync_pending: bool,
    resyncs: u64,
}

impl CyclePacer {
    /// A pacer whose first wake is one period from now (like cyclictest), or,
    /// for [`WakeMode::DeadlineYield`] under `SCHED_DEADLINE`, at the next
    /// kernel period after calibration. Call it on the loop thread after
    /// [`apply_rt`].
    ///
    /// # Panics
    /// If `period_ns` is 0.
    pub fn new(period_ns: u64, mode: WakeMode) -> Self {
        assert!(period_ns > 0, "CyclePacer period must be positive");
        let effective = match mode {
            WakeMode::DeadlineYield if thread_is_deadline() => WakeMode::DeadlineYield,
            _ => WakeMode::AbsoluteSleep,
        };
        let epoch_ns = match effective {
            WakeMode::AbsoluteSleep => monotonic_now_ns() + period_ns,
            WakeMode::DeadlineYield => calibrate_deadline_grid(period_ns),
        };
        CyclePacer {
            period_ns,
            requested_mode: mode,
            mode: effective,
            epoch_ns,
            next_ns: epoch_ns,
            next_cycle: 0,
            resync_pending: false,
            resyncs: 0,
        }
    }

    /// Grid period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// Mode in use (deadline-yield degrades to absolute sleep off `SCHED_DEADLINE`).
    pub fn wake_mode(&self) -> WakeMode {
        self.mode
    }

    /// Mode passed to [`CyclePacer::new`].
    pub fn requested_wake_mode(&self) -> WakeMode {
        self.requested_mode
    }

    /// Grid point of cycle 0, `CLOCK_MONOTONIC` ns.
    pub fn epoch_ns(&self) -> u64 {
        self.epoch_ns
    }

    /// Grid point the next [`wait_next`](Self::wait_next) heads for (before skipping).
    pub fn next_scheduled_ns(&self) -> u64 {
        self.next_ns
    }

    /// Blocks until the next grid point and reports the wake. Allocation-,
    /// lock- and formatting-free; one or two `clock_gettime` plus the sleep.
    pub fn wait_next(&mut self) -> Wake {
        let (actual_ns, missed) = match self.mode {
            WakeMode::AbsoluteSleep => self.sleep_to_grid(),
            WakeMode::DeadlineYield if self.resync_pending => {
                self.resync_pending = false;
                self.resyncs += 1;
                self.sleep_to_grid()
            }
            WakeMode::DeadlineYield => self.yield_to_kernel_period(),
        };
        let latency_ns = actual_ns as i64 - self.next_ns as i64;
        if self.mode == WakeMode::DeadlineYield && latency_ns > (self.period_ns / 8) as i64 {
            self.resync_pending = true;
        }
        let wake = Wake {
            cycle: self.next_cycle,
            scheduled_ns: self.next_ns,
            actual_ns,
            latency_ns,
            missed,
        };
        self.next_ns += self.period_ns;
        self.next_cycle += 1;
        wake
    }

    /// Times [`WakeMode::DeadlineYield`] fell back to one absolute sleep to
    /// pull the kernel's period grid back onto the pacer grid.
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }

    #[inline]
    fn sleep_to_grid(&mut self) -> (u64, u64) {
        let now = monotonic_now_ns();
        let mut missed = 0;
        if now >= self.next_ns.saturating_add(self.period_ns) {
            missed = (now - self.next_ns) / self.period_ns + 1;
            self.skip(missed);
        }
        if now < self.next_ns {
            sleep_until_ns(self.next_ns);
        }
        (monotonic_now_ns(), missed)
    }

    #[inline]
    fn yield_to_kernel_period(&mut self) -> (u64, u64) {
        // SAFETY: no arguments; ends this job, the kernel throttles us until
        // our next period.
        unsafe { libc::sched_yield() };
        let now = monotonic_now_ns();
        if now >= self.next_ns.saturating_add(self.period_ns) {
            let missed = (now - self.next_ns) / self.period_ns;
            self.skip(missed);
            return (now, missed);
        }
        if now.saturating_add(self.period_ns / 2) < self.next_ns {
            // The yield did not throttle us (policy changed, or our grid
            // estimate is off); sleeping keeps the loop paced.
            sleep_until_ns(self.next_ns);
            return (monotonic_now_ns(), 0);
        }
        (now, 0)
    }

    #[inline]
    fn skip(&mut self, n: u64) {
        self.next_ns += n * self.period_ns;
        self.next_cycle += n;
    }
}

fn thread_is_deadline() -> bool {
    // SAFETY: query on the calling thread.
    let raw = unsafe { libc::sched_getscheduler(0) };
    raw >= 0 && (raw & !SCHED_RESET_ON_FORK) as u32 == SCHED_DEADLINE
}

/// Estimates the kernel's deadline release grid; returns the first grid point
/// after calibration.
fn calibrate_deadline_grid(period_ns: u64) -> u64 {
    const SAMPLES: usize = 8;
    let mut wakes_ns = [0u64; SAMPLES];
    for slot in &mut wakes_ns {
        // SAFETY: no arguments.
        unsafe { libc::sched_yield() };
        *slot = monotonic_now_ns();
    }
    let p = period_ns as i64;
    let t0 = wakes_ns[0] as i64;
    // Phase of each wake relative to the first, folded into (-P/2, P/2], so a
    // release that was a whole period late still lines up.
    let earliest_phase = wakes_ns
        .iter()
        .map(|&t| {
            let phase = (t as i64 - t0).rem_euclid(p);
            if phase > p / 2 {
                phase - p
            } else {
                phase
            }
        })
        .min()
        .unwrap_or(0);
    let origin = t0 + earliest_phase;
    let last = wakes_ns[SAMPLES - 1] as i64;
    let last_index = (last - origin + p / 2).div_euclid(p);
    (origin + (last_index + 1) * p) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs `f` on a fresh thread so policy changes never leak into the test harness.
    fn on_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        std::thread::spawn(f).join().expect("test thread panicked")
    }

    /// What [`CyclePacer::wait_next`] must report when called at `now_ns` while heading for
    /// the grid point `next_ns`: every grid point a full period or more in the past is
    /// skipped.
    fn expected_missed(next_ns: u64, period_ns: u64, now_ns: u64) -> u64 {
        if now_ns >= next_ns + period_ns {
            (now_ns - next_ns) / period_ns + 1
        } else {
            0
        }
    }

    /// The invariants of every wake of an absolute-sleep pacer. `before_ns` is a clock read
    /// taken just before the call, `heading_ns` and `prev_cycle` what the pacer was heading
    /// for. They hold whatever the machine does around the call (a VM stall only makes the
    /// call later), so none of them is timing-sensitive.
    fn assert_grid_invariants(
        pacer: &CyclePacer,
        w: &Wake,
        before_ns: u64,
        heading_ns: u64,
        next_cycle: u64,
    ) {
        let p = pacer.period_ns();
        assert_eq!(
            w.scheduled_ns,
            pacer.epoch_ns() + w.cycle * p,
            "on the grid: {w:?}"
        );
        assert_eq!(
            w.cycle,
            next_cycle + w.missed,
            "cycle jumps by 1 + missed: {w:?}"
        );
        assert_eq!(w.scheduled_ns, heading_ns + w.missed * p, "{w:?}");
        assert!(w.actual_ns >= w.scheduled_ns, "never wakes early: {w:?}");
        assert_eq!(w.latency_ns, (w.actual_ns - w.scheduled_ns) as i64, "{w:?}");
        assert!(
            w.missed >= expected_missed(heading_ns, p, before_ns),
            "every grid point a period past at the call is skipped: {w:?}, called at {before_ns}"
        );
        if w.missed > 0 {
            assert!(
                w.scheduled_ns > before_ns,
                "skips to a future grid point: {w:?}, called at {before_ns}"
            );
        }
        assert_eq!(pacer.next_scheduled_ns(), w.scheduled_ns + p);
    }

    /// Busy-waits until `until_ns`, then calls `wait_next` and checks the wake against a
    /// clock read taken just before the call. Returns the wake and the number of missed grid
    /// points that read predicts.
    fn late_wait(pacer: &mut CyclePacer, until_ns: u64) -> (Wake, u64) {
        while monotonic_now_ns() < until_ns {
            std::hint::spin_loop();
        }
        let heading_ns = pacer.next_scheduled_ns();
        let next_cycle = (heading_ns - pacer.epoch_ns()) / pacer.period_ns();
        let before_ns = monotonic_now_ns();
        let w = pacer.wait_next();
        assert_grid_invariants(pacer, &w, before_ns, heading_ns, next_cycle);
        (w, expected_missed(heading_ns, pacer.period_ns(), before_ns))
    }

    /// Runs `scenario` (which returns whether the machine kept to the intended timing, and
    /// asserts everything else) until one attempt kept to it. A stall of the machine (a VM
    /// descheduled for 10 ms) can move the busy-wait's end into another period; that attempt
    /// is then a different scenario, checked by the same exact assertions, and the intended
    /// one is tried again. Never passes without one attempt that kept to the intent.
    fn until_on_time(what: &str, mut scenario: impl FnMut() -> bool) {
        const ATTEMPTS: usize = 5;
        for _ in 0..ATTEMPTS {
            if scenario() {
                return;
            }
        }
        panic!("{what}: the machine stalled past the intended period in all {ATTEMPTS} attempts");
    }

    #[test]
    fn pacer_skips_to_the_next_future_grid_point_after_an_overrun() {
        // 20 ms period; the busy-wait ends mid-period, 2.5 periods after a grid point.
        const PERIOD_NS: u64 = 20_000_000;
        until_on_time("skip", || {
            let mut pacer = CyclePacer::new(PERIOD_NS, WakeMode::AbsoluteSleep);
            let (first, expected) = late_wait(&mut pacer, 0);
            assert_eq!(first.missed, expected, "{first:?}");
            let busy_until = first.scheduled_ns + PERIOD_NS * 5 / 2;
            let (late, expected) = late_wait(&mut pacer, busy_until);
            // Exact, from the clock read just before the call: a stall during the busy
            // wait only changes what is expected.
            assert_eq!(late.missed, expected, "{late:?}");
            assert!(late.scheduled_ns > busy_until, "{late:?}");
            // Intended: the call lands 1.5 periods after the grid point it heads for.
            expected == 2
        });
    }

    #[test]
    fn pacer_runs_a_slightly_late_cycle_instead_of_skipping_it() {
        const PERIOD_NS: u64 = 20_000_000;
        until_on_time("late", || {
            let mut pacer = CyclePacer::new(PERIOD_NS, WakeMode::AbsoluteSleep);
            let (first, expected) = late_wait(&mut pacer, 0);
            assert_eq!(first.missed, expected, "{first:?}");
            let busy_until = first.scheduled_ns + PERIOD_NS * 3 / 2;
            let heading_ns = pacer.next_scheduled_ns();
            let (late, expected) = late_wait(&mut pacer, busy_until);
            assert_eq!(late.missed, expected, "{late:?}");
            if expected != 0 {
                return false;
            }
            // Half a period late, less than a whole one: run it now, late, for its own
            // grid point.
            assert_eq!(late.cycle, first.cycle + 1, "{late:?}");
            assert_eq!(late.scheduled_ns, heading_ns);
            assert!(late.actual_ns >= busy_until);
            assert!(late.latency_ns >= (PERIOD_NS / 2) as i64, "{late:?}");
            true
        });
    }

    #[test]
    fn pacer_wakes_on_time_grid_points_in_order() {
        // No overrun: each call is early, so the pacer sleeps to the next grid point.
        const PERIOD_NS: u64 = 2_000_000;
        let mut pacer = CyclePacer::new(PERIOD_NS, WakeMode::AbsoluteSleep);
        let mut missed = 0;
        for _ in 0..20 {
            let (w, expected) = late_wait(&mut pacer, 0);
            assert_eq!(w.missed, expected, "{w:?}");
            missed += w.missed;
        }
        assert_eq!(
            pacer.next_scheduled_ns(),
            pacer.epoch_ns() + (20 + missed) * PERIOD_NS
        );
    }

    #[test]
    fn deadline_yield_degrades_to_sleep_off_deadline() {
        let pacer = on_thread(|| CyclePacer::new(1_000_000, WakeMode::DeadlineYield));
        assert_eq!(pacer.wake_mode(), WakeMode::AbsoluteSleep);
        assert_eq!(pacer.requested_wake_mode(), WakeMode::DeadlineYield);
    }
}
