//! vcan suite: the CAN link's per-cycle path (`write_command` + `read_feedback` on a
//! real SocketCAN socket, with rig-sim answering) must not allocate. A counting global
//! allocator watches the test thread during the steady state.
#![cfg(feature = "vcan")]

mod vcan_common;

use controller::{ActuatorCommand, CommandEnvelope};
use rt_runner::log::record::RawCanRecord;
use rt_runner::rt::monotonic_now_ns;
use rt_runner::testing::{start_counting, stop_counting, CountingAllocator};
use rt_runner::transport::can::CanActuators;
use rt_runner::transport::ActuatorLink;
use vcan_common::*;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn link_cycle_does_not_allocate() {
    let cfg = config(0x600);
    let _rig = rig(&cfg, &[]);
    let mut link = CanActuators::open(&cfg).unwrap_or_else(|e| panic!("{e}"));
    let a = &cfg.actuator;
    let mut env = CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, cfg.dt_s()).unwrap();
    // Read once: the environment lookup behind it allocates.
    let budget = budget_ns();
    let mut drained = 0u64;
    let mut ok = 0u64;
    let mut cycle = |k: u64, link: &mut CanActuators| {
        if link.read_feedback(k, monotonic_now_ns() + budget).is_ok() {
            ok += 1;
        }
        let req = 3000.0 * (k as f64 * 0.01).sin();
        let (force_n, _) = env.apply([req, -req]);
        let _ = link.write_command(
            k,
            &ActuatorCommand {
                force_n,
                enabled: [true; 2],
            },
        );
        // What the MCAP hand-off does each cycle, minus the channel.
        link.drain_frames(|r: RawCanRecord| drained += u64::from(r.dlc));
    };
    // Warm-up: first frames, the E2E state machines reaching Valid, a rig status.
    for k in 0..200 {
        cycle(k, &mut link);
    }
    start_counting();
    for k in 200..1200 {
        cycle(k, &mut link);
    }
    let n = stop_counting();
    assert_eq!(n, 0, "{n} allocations in 1000 link cycles");
    assert!(
        ok >= 1150,
        "only {ok} of 1200 cycles had feedback: {}",
        link.counters().summary_line()
    );
    assert!(drained > 0);
}
