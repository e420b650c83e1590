//! The one monotonic clock of the crate: now, and an absolute sleep until a time.
//!
//! Every wait in the runner and its tools goes through these two functions, so the
//! real-time loop, the CAN tools and the shm peers agree on one time base. The wall clock
//! enters only through [`ClockAnchor`]: one reading at the start of a log, from which every
//! record's wall time is derived ([`WallClock`] is the seam a test fakes).

/// Current `CLOCK_MONOTONIC` time in ns (vDSO, no syscall, no allocation).
#[inline]
pub fn monotonic_now_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// Current time of `clock` in ns (e.g. `CLOCK_THREAD_CPUTIME_ID` for a thread's CPU time).
#[inline]
pub fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid out-pointer; the callers pass clocks that exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute `CLOCK_MONOTONIC` time `deadline_ns`.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // TIMER_ABSTIME makes a retry after a signal target the same instant.
    loop {
        // SAFETY: valid timespec; remaining-time pointer unused with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if rc != libc::EINTR {
            break;
        }
    }
}

/// Where a log's wall-clock time comes from: the monotonic clock the loop runs on, the
/// wall clock it is anchored to once, and the kernel's view of how good that wall clock is.
///
/// The logger asks it once, at start ([`ClockAnchor::measure`]); a test implements it to
/// fake a wall clock that steps in the middle of a run.
pub trait WallClock: Send + Sync + std::fmt::Debug {
    /// `CLOCK_MONOTONIC` now, ns: the time base of every record.
    fn monotonic_ns(&self) -> u64;
    /// The wall clock now, ns since the Unix epoch.
    fn realtime_ns(&self) -> u64;
    /// The kernel's synchronisation status of the wall clock; `None` if it cannot be read.
    fn sync(&self) -> Option<ClockSync>;
    /// Names the wall clock for the log's metadata, e.g. `CLOCK_REALTIME`.
    fn source(&self) -> &'static str;
}

/// This machine's clocks: `CLOCK_MONOTONIC`, `CLOCK_REALTIME` and `adjtimex`'s status.
#[derive(Clone, Copy, Debug, Default)]
pub struct SystemClock;

impl WallClock for SystemClock {
    fn monotonic_ns(&self) -> u64 {
        monotonic_now_ns()
    }

    fn realtime_ns(&self) -> u64 {
        clock_ns(libc::CLOCK_REALTIME)
    }

    fn sync(&self) -> Option<ClockSync> {
        ClockSync::read()
    }

    fn source(&self) -> &'static str {
        "CLOCK_REALTIME"
    }
}

/// The kernel's NTP/PTP discipline state of the wall clock, from `adjtimex(2)` (read only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClockSync {
    /// A time daemon (chrony, ntpd, ptp4l with phc2sys, systemd-timesyncd) disciplines the
    /// clock: `STA_UNSYNC` clear and the clock state not `TIME_ERROR`.
    pub synchronised: bool,
    /// The daemon's bound on the clock's error, µs (`maxerror`; grows while unsynchronised).
    pub max_error_us: i64,
    /// The daemon's estimate of the clock's error, µs (`esterror`).
    pub est_error_us: i64,
}

impl ClockSync {
    /// Reads the status with `adjtimex` and `modes = 0`, which changes nothing and needs no
    /// privilege; `None` if the call fails.
    pub fn read() -> Option<ClockSync> {
        // SAFETY: an all-zero timex is a valid argument; modes = 0 only reads.
        let mut tx: libc::timex = unsafe { std::mem::zeroed() };
        // SAFETY: valid out-pointer to an owned timex.
        let state = unsafe { libc::adjtimex(&mut tx) };
        if state < 0 {
            return None;
        }
        Some(ClockSync {
            synchronised: state != libc::TIME_ERROR && tx.status & libc::STA_UNSYNC == 0,
            max_error_us: tx.maxerror as i64,
            est_error_us: tx.esterror as i64,
        })
    }
}

/// One wall-clock reading taken between two monotonic readings: the fixed offset from
/// which every record's wall time is derived, so that a clock step (an NTP correction, an
/// operator's `date -s`) in the middle of a run can never reorder the log.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClockAnchor {
    /// Monotonic time of the reading (the middle of the tightest bracket), ns.
    pub mono_ns: u64,
    /// Wall time at [`mono_ns`](Self::mono_ns), ns since the Unix epoch.
    pub wall_ns: u64,
    /// The tightest bracket: monotonic time between the two reads around the wall
    /// reading, ns. Half of it bounds the anchor's own error.
    pub bracket_ns: u64,
    /// The wall clock's name ([`WallClock::source`]).
    pub source: &'static str,
    /// The wall clock's synchronisation at the reading.
    pub sync: Option<ClockSync>,
}

/// Bracketed readings [`ClockAnchor::measure`] takes; it keeps the tightest.
const ANCHOR_TRIES: usize = 16;

impl ClockAnchor {
    /// Reads `clock`'s wall time between two monotonic reads [`ANCHOR_TRIES`] times and
    /// keeps the tightest pair (a preemption between the reads widens only that one).
    pub fn measure(clock: &dyn WallClock) -> ClockAnchor {
        let mut best = (u64::MAX, 0, 0);
        for _ in 0..ANCHOR_TRIES {
            let before = clock.monotonic_ns();
            let wall = clock.realtime_ns();
            let after = clock.monotonic_ns().max(before);
            if after - before < best.0 {
                best = (after - before, before + (after - before) / 2, wall);
            }
        }
        ClockAnchor {
            mono_ns: best.1,
            wall_ns: best.2,
            bracket_ns: best.0,
            source: clock.source(),
            sync: clock.sync(),
        }
    }

    /// The wall time of the monotonic time `mono_ns`, ns since the Unix epoch: the anchor's
    /// wall time plus the monotonic time elapsed since it (clamped to 0 before the epoch).
    #[inline]
    pub fn wall_of(&self, mono_ns: u64) -> u64 {
        let wall = i128::from(self.wall_ns) + i128::from(mono_ns) - i128::from(self.mono_ns);
        wall.clamp(0, i128::from(u64::MAX)) as u64
    }

    /// The estimated error of the derived wall times against true time, ns: half the
    /// bracket, plus the time daemon's estimate when the clock is synchronised. `None`
    /// when the clock is not synchronised (or its status is unknown): then nothing bounds it.
    pub fn estimated_error_ns(&self) -> Option<u64> {
        let sync = self.sync.filter(|s| s.synchronised)?;
        Some(self.bracket_ns / 2 + sync.est_error_us.max(0) as u64 * 1_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_anchor_maps_monotonic_to_wall_time_at_a_fixed_offset() {
        let a = ClockAnchor::measure(&SystemClock);
        assert!(a.bracket_ns < 1_000_000, "a bracket of {} ns", a.bracket_ns);
        let wall = clock_ns(libc::CLOCK_REALTIME);
        let derived = a.wall_of(monotonic_now_ns());
        assert!(derived.abs_diff(wall) < 50_000_000, "{derived} vs {wall}");
        assert_eq!(a.wall_of(a.mono_ns + 1_000), a.wall_ns + 1_000);
        assert_eq!(a.wall_of(a.mono_ns - 1_000), a.wall_ns - 1_000);
        let before_epoch = ClockAnchor { wall_ns: 5, ..a };
        assert_eq!(before_epoch.wall_of(a.mono_ns - 10), 0);
    }

    #[test]
    fn adjtimex_reads_a_status_and_an_unsynchronised_clock_has_no_error_bound() {
        assert!(
            ClockSync::read().is_some(),
            "adjtimex(modes = 0) needs no privilege"
        );
        let a = ClockAnchor {
            mono_ns: 0,
            wall_ns: 0,
            bracket_ns: 400,
            source: "test",
            sync: Some(ClockSync {
                synchronised: false,
                max_error_us: 16_000_000,
                est_error_us: 16_000_000,
            }),
        };
        assert_eq!(a.estimated_error_ns(), None);
        let synced = ClockAnchor {
            sync: Some(ClockSync {
                synchronised: true,
                max_error_us: 30,
                est_error_us: 3,
            }),
            ..a
        };
        assert_eq!(synced.estimated_error_ns(), Some(200 + 3_000));
    }
}
