//! The loop delay a link measured, as the designed loop sees it: the extra delay the
//! `delay_margin` detector compares with `safety.delay_margin.share` × the design's
//! delay margin (issue 25 item 4; docs/safety.md, "Loop delay").
//!
//! The design assumes the in-process path: the command written in cycle k acts, and its
//! effect is read, in cycle k+1 — one cycle, which the design already contains. A link
//! (CAN, shm) pairs answers with commands strictly: the answer read in cycle k+1 is the
//! answer to the command written in cycle k, or the cycle has no fresh feedback (late
//! answers are stale, and the feedback timeout's business). So an answer whose round
//! trip (command sent → answer received, on one monotonic clock) fits in one period was
//! there when cycle k+1 began, as in process: no extra delay. One that took longer made
//! cycle k+1 wait, and its command goes out that much later; the discrete loop sees
//! that as a whole cycle more. With P the period and RTT the round trip:
//!
//! extra cycles = ⌈RTT / P⌉ − 1 (0 for RTT ≤ P), extra ms = extra cycles × P.
//!
//! The links stamp an answer when they read it, so one that was already queued when the
//! read began (in time) would measure P − (the cycle's time before its write) + (the
//! wake-up latency), a little over P on a loaded machine: they count such an answer as
//! one period at most ([`crate::transport::measured_round_trip_ns`]).
//!
//! A fresh answer arrives by its cycle's deadline (wake-up + 0.8 P over CAN; the shm
//! feedback budget), so a link measures at most one extra cycle; a loop whose margin is
//! a few cycles is protected by this detector, one whose margin is many cycles by the
//! feedback timeout, which trips long before that much delay.

/// The extra loop delay of an answer with round trip `round_trip_ns` on a loop of
/// `period_ns`, whole cycles: ⌈RTT / P⌉ − 1, and 0 for RTT ≤ P.
pub fn extra_loop_delay_cycles(round_trip_ns: u64, period_ns: u64) -> u64 {
    round_trip_ns.saturating_sub(1) / period_ns.max(1)
}

/// The same in ms.
pub fn extra_loop_delay_ms(round_trip_ns: u64, period_ns: u64) -> f64 {
    extra_loop_delay_cycles(round_trip_ns, period_ns) as f64 * period_ns as f64 * 1e-6
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: u64 = 1_000_000;

    #[test]
    fn a_round_trip_within_the_period_adds_nothing_and_each_started_period_one_cycle() {
        // (round trip, extra cycles): by hand from ⌈RTT / P⌉ − 1.
        for (rtt, want) in [
            (0, 0),
            (1, 0),
            (250_000, 0),
            (P, 0),
            (P + 1, 1),
            (1_800_000, 1),
            (2 * P, 1),
            (2 * P + 1, 2),
            (7 * P + 300, 7),
        ] {
            assert_eq!(extra_loop_delay_cycles(rtt, P), want, "rtt {rtt} ns");
        }
        // 5 ms loop, a 7 ms round trip: one cycle = 5 ms more than the design assumed.
        assert_eq!(extra_loop_delay_ms(7_000_000, 5_000_000), 5.0);
        assert_eq!(extra_loop_delay_ms(2_600_000, 5_000_000), 0.0);
        assert_eq!(extra_loop_delay_ms(5_000_000, 5_000_000), 0.0);
        // As the links measure: a queued answer (read at once) is in time, one the read
        // waited for keeps its stamp.
        use crate::transport::measured_round_trip_ns as rtt;
        let (sent, start) = (10 * P, 11 * P + 200_000);
        assert_eq!(rtt(sent, start + 5_000, start, P), P);
        assert_eq!(rtt(sent, start + 100_000, start, P), P);
        assert_eq!(rtt(sent, start + 100_001, start, P), 1_300_001);
        assert_eq!(rtt(sent, sent + 300_000, sent + 250_000, P), 300_000);
        // A zero period (never configured) does not divide by zero.
        assert_eq!(extra_loop_delay_cycles(10, 0), 9);
    }
}
