//! The one monotonic clock of the crate: now, and an absolute sleep until a time.
//!
//! Every wait in the runner and its tools goes through these two functions, so the
//! real-time loop, the CAN tools and the shm peers agree on one time base.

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
