//! The following-error monitor against a simulated rig with the bench's timing: a
//! command written in cycle k is read back as measured force at the start of cycle k+1
//! (as `InProcessActuators` in rt-runner does it).

use controller::{
    ActuatorLimits, ActuatorModel, BumplessEnable, CommandEnvelope, FollowingErrorMonitor,
    FollowingErrorTrip, LimitDetector, TripAction,
};

const DT: f64 = 1e-3;
const BAND_N: f64 = 500.0;
const PERSISTENCE: u32 = 5;

/// The rig: two actuators plus a fault that turns the true force into the measurement.
struct Rig {
    models: [ActuatorModel; 2],
    pending_n: [f64; 2],
    pending_enabled: [bool; 2],
}

impl Rig {
    fn new() -> Self {
        Self {
            models: [ActuatorModel::new(ActuatorLimits::PAPER, DT); 2],
            pending_n: [0.0; 2],
            pending_enabled: [false; 2],
        }
    }

    /// Start of a cycle: the actuators have run one period on the last command.
    fn read(&mut self) -> [f64; 2] {
        let mut f = [0.0; 2];
        for (i, m) in self.models.iter_mut().enumerate() {
            let cmd = if self.pending_enabled[i] {
                self.pending_n[i]
            } else {
                0.0
            };
            f[i] = m.step(cmd);
        }
        f
    }

    fn write(&mut self, force_n: [f64; 2], enabled: [bool; 2]) {
        self.pending_n = force_n;
        self.pending_enabled = enabled;
    }
}

fn monitor() -> FollowingErrorMonitor {
    FollowingErrorMonitor::new(
        ActuatorLimits::PAPER,
        DT,
        BAND_N,
        LimitDetector::new(PERSISTENCE, TripAction::Ramp),
    )
    .unwrap()
}

/// Linear chirp from 0 to 50 Hz over `duration_s`.
fn chirp(t: f64, duration_s: f64, amplitude_n: f64) -> f64 {
    let f1 = 50.0;
    let phase = 2.0 * core::f64::consts::PI * f1 * t * t / (2.0 * duration_s);
    amplitude_n * libm::sin(phase)
}

/// A request sequence that covers steps to both limits, ramps, a 0–50 Hz chirp at full
/// amplitude and enable toggles.
fn request(k: usize) -> ([f64; 2], [bool; 2]) {
    let t = k as f64 * DT;
    match k {
        0..=499 => ([5000.0, -5000.0], [true; 2]),
        500..=999 => ([-5000.0, 5000.0], [true; 2]),
        1000..=1499 => ([1000.0, 0.0], [true; 2]),
        1500..=2499 => {
            // Ramps at 5 kN/s and at the slew limit.
            let r = ((k - 1500) as f64 * 5.0) - 2500.0;
            ([r, if k % 400 < 200 { 5000.0 } else { -5000.0 }], [true; 2])
        }
        2500..=4499 => {
            let c = chirp(t - 2.5, 2.0, 5000.0);
            ([c, -c], [true; 2])
        }
        4500..=5499 => {
            // Rear disabled while it holds force: the rig decays, the monitor must model
            // that as a zero command.
            let c = chirp(t - 4.5, 1.0, 4000.0);
            ([c, 3000.0], [true, !(4600..=5200).contains(&k)])
        }
        _ => ([0.0, 0.0], [true; 2]),
    }
}

#[test]
fn a_nominal_rig_never_trips() {
    let mut rig = Rig::new();
    let mut env = CommandEnvelope::new(5000.0, 200_000.0, DT).unwrap();
    let mut mon = monitor();
    let mut sent = ([0.0; 2], [false; 2]);
    let mut max_error: f64 = 0.0;
    let mut max_force: f64 = 0.0;
    for k in 0..6000 {
        let measured = rig.read();
        // The command that produced `measured` is the one sent last cycle.
        let trip = mon.update(sent.0, sent.1, measured);
        assert_eq!(trip, None, "cycle {k}");
        for (e, f) in mon.error_n().iter().zip(measured) {
            max_error = max_error.max(e.abs());
            max_force = max_force.max(f.abs());
        }
        let (req, enabled) = request(k);
        let (cmd, _) = env.apply(req);
        rig.write(cmd, enabled);
        sent = (cmd, enabled);
    }
    // With the delay lined up the model matches the rig exactly; passing this cycle's
    // command instead would show errors of up to a slew step (200 N).
    assert!(max_error < 1e-9, "max following error {max_error} N");
    assert!(
        max_force > 4999.0,
        "the sequence should reach the force limit"
    );
}

#[test]
fn a_misaligned_command_shows_the_transport_delay() {
    // Guards the test above: it would notice a monitor fed one cycle off.
    let mut rig = Rig::new();
    let mut env = CommandEnvelope::new(5000.0, 200_000.0, DT).unwrap();
    let mut mon = monitor();
    let mut max_error: f64 = 0.0;
    for k in 0..6000 {
        let measured = rig.read();
        let (req, enabled) = request(k);
        let (cmd, _) = env.apply(req);
        mon.update(cmd, enabled, measured);
        max_error = max_error.max(mon.error_n()[0].abs());
        rig.write(cmd, enabled);
    }
    assert!(max_error > 100.0, "max following error {max_error} N");
}

/// Runs the rig with a fault applied to the measurement of axle 0 and returns the trip
/// with its cycle, and axle 0's following error and measurement per cycle.
fn run_faulty(fault: impl Fn(usize, f64, f64) -> f64, cycles: usize) -> Faulty {
    let mut rig = Rig::new();
    let mut env = CommandEnvelope::new(5000.0, 200_000.0, DT).unwrap();
    let mut mon = monitor();
    let mut sent = ([0.0; 2], [false; 2]);
    let mut frozen = 0.0;
    let mut first_trip = None;
    let mut errors = Vec::with_capacity(cycles);
    let mut measured_0 = Vec::with_capacity(cycles);
    for k in 0..cycles {
        let mut measured = rig.read();
        if k == 300 {
            frozen = measured[0];
        }
        measured[0] = fault(k, measured[0], frozen);
        if let Some(t) = mon.update(sent.0, sent.1, measured) {
            assert!(first_trip.is_none(), "reported twice");
            first_trip = Some((k, t));
        }
        errors.push(mon.error_n()[0]);
        measured_0.push(measured[0]);
        let t = k as f64 * DT;
        let req = [
            4000.0 * libm::sin(2.0 * core::f64::consts::PI * 3.0 * t),
            0.0,
        ];
        let (cmd, _) = env.apply(req);
        rig.write(cmd, [true; 2]);
        sent = (cmd, [true; 2]);
    }
    Faulty {
        trip: first_trip,
        errors,
        measured_0,
    }
}

struct Faulty {
    trip: Option<(usize, FollowingErrorTrip)>,
    errors: Vec<f64>,
    measured_0: Vec<f64>,
}

#[test]
fn a_stuck_measurement_trips_within_the_persistence() {
    let Faulty {
        trip,
        errors,
        measured_0,
    } = run_faulty(|k, f, frozen| if k >= 300 { frozen } else { f }, 1000);
    let first_exceeded = errors
        .iter()
        .position(|e| e.abs() > BAND_N)
        .expect("the scenario must exceed the band");
    assert!(first_exceeded > 300);
    // The error stays out of the band long enough for the persistence to run out.
    let p = PERSISTENCE as usize;
    assert!(errors[first_exceeded..first_exceeded + p]
        .iter()
        .all(|e| e.abs() > BAND_N));
    let (k, t) = trip.expect("a stuck measurement must trip");
    assert!(
        k >= first_exceeded && k <= first_exceeded + p,
        "tripped at {k}, error exceeded the band from {first_exceeded}"
    );
    // Exactly: the p-th consecutive exceeded cycle, counting the first.
    assert_eq!(k, first_exceeded + p - 1);
    assert_eq!(t.axle, 0);
    assert_eq!(t.measured_n, measured_0[300]);
    assert!(
        measured_0[300].abs() > 1000.0,
        "frozen while the force moves"
    );
    assert!(t.error_n.abs() > BAND_N);
    assert!((t.measured_n - t.expected_n - t.error_n).abs() < 1e-9);
}

#[test]
fn a_half_force_rig_trips() {
    let Faulty { trip, errors, .. } = run_faulty(|_, f, _| 0.5 * f, 1000);
    let (k, t) = trip.expect("a rig producing half the force must trip");
    assert_eq!(t.axle, 0);
    // Half the force: the error is minus half the expected force.
    assert!((t.error_n + 0.5 * t.expected_n).abs() < 1e-9);
    assert!(t.error_n.abs() > BAND_N);
    // It tripped on the first run of PERSISTENCE exceeded cycles, not before.
    let p = PERSISTENCE as usize;
    assert!(errors[k + 1 - p..=k].iter().all(|e| e.abs() > BAND_N));
    let earlier_run = (p - 1..k).any(|j| errors[j + 1 - p..=j].iter().all(|e| e.abs() > BAND_N));
    assert!(!earlier_run, "should have tripped before cycle {k}");
}

#[test]
fn reset_to_at_enable_removes_the_preload_error() {
    // The rig holds 800 N of preload at enable; the bumpless ramp takes it to zero.
    for use_reset in [true, false] {
        let mut rig = Rig::new();
        for m in &mut rig.models {
            m.reset_to(800.0);
        }
        rig.write([800.0; 2], [true; 2]);
        let mut mon = monitor();
        let mut bumpless = BumplessEnable::new(20_000.0, DT).unwrap();
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, DT).unwrap();
        let mut sent = None;
        let mut tripped = false;
        let mut max_error: f64 = 0.0;
        for k in 0..300 {
            let measured = rig.read();
            match sent {
                None => {
                    bumpless.start(measured);
                    if use_reset {
                        mon.reset_to(measured);
                    }
                    // The envelope must not step either: ramp it up to the preload.
                    while env.last_n() != measured {
                        env.apply(measured);
                    }
                }
                Some((cmd, enabled)) => {
                    tripped |= mon.update(cmd, enabled, measured).is_some();
                    max_error = max_error.max(mon.error_n()[0].abs());
                }
            }
            let out = bumpless.apply([0.0; 2]);
            if k == 0 {
                assert_eq!(out, measured);
            }
            let (cmd, _) = env.apply(out);
            rig.write(cmd, [true; 2]);
            sent = Some((cmd, [true; 2]));
        }
        assert!(bumpless.is_done());
        assert!(!tripped);
        // Without it the model starts at zero and sees the preload as a following error.
        // The model catches up within a few cycles, so the persistence hides it here;
        // with persistence 1 it would trip.
        if use_reset {
            assert!(max_error < 1e-9, "{max_error}");
        } else {
            assert!(max_error > BAND_N, "{max_error}");
        }
    }
}
