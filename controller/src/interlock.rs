//! Building blocks of the rig safety layer (interlocks): limit detectors with a
//! persistence and an action, in the style of MTS FlexTest, a following-error monitor in
//! the style of Moog servo controllers, the bumpless enable ramp and the hydraulic
//! pressure states.
//!
//! Pure logic, no I/O and no clock: the bench supervisor owns the cycle and decides what
//! to do with a trip. Keeping the decisions (has it persisted? which action wins?)
//! separate from their consequences is what lets them be tested exhaustively here and
//! run unchanged on an actuator ECU.

use crate::{ActuatorLimits, ActuatorModel, LimitError};

/// What the supervisor does when a detector trips.
///
/// Variants are ordered by severity, so when several detectors trip in the same cycle
/// the one to carry out is simply the `max` of their actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum TripAction {
    /// Count and log only. For limits that are worth knowing about during tuning but
    /// must not end a run.
    Indicate,
    /// Freeze the command at its last value and stop the controller. Keeps the specimen
    /// loaded where it was, for faults where moving at all is the risk.
    Hold,
    /// The safe state: ramp to zero at the slew limit, then disable. No force step, so
    /// nothing is shocked on the way down.
    Ramp,
    /// Disable at once. For faults where the command path itself can no longer be
    /// trusted, so a controlled ramp is not possible.
    Disable,
}

impl TripAction {
    /// Stable machine name, the same as in config files and logs, so that log
    /// consumers do not depend on `Debug` formatting.
    pub const fn as_str(self) -> &'static str {
        match self {
            TripAction::Indicate => "indicate",
            TripAction::Hold => "hold",
            TripAction::Ramp => "ramp",
            TripAction::Disable => "disable",
        }
    }
}

impl core::fmt::Display for TripAction {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Converts a persistence in milliseconds into whole cycles of `dt_s`, rounding up so the
/// persistence is never shorter than asked.
///
/// A quotient within a relative 1e-9 of a whole number counts as that number: 3 ms at
/// 1 ms is 2.9999999999999996 or 3.0000000000000004 in binary floating point, and must
/// be 3 cycles, not 4. Values too large for `u32` saturate.
///
/// Nonsense (a non-finite or non-positive `ms`, or a `dt_s` that is not finite and > 0)
/// gives 0, which trips on the first exceeded cycle: a broken persistence setting must
/// make the interlock more eager, never silence it. Config validation, which can name
/// the offending key, belongs to the caller.
pub fn persistence_cycles_from_ms(ms: f64, dt_s: f64) -> u32 {
    if !(ms.is_finite() && ms > 0.0 && dt_s.is_finite() && dt_s > 0.0) {
        return 0;
    }
    let q = ms * 1e-3 / dt_s;
    let nearest = libm::round(q);
    let cycles = if (q - nearest).abs() <= 1e-9 * nearest.max(1.0) {
        nearest
    } else {
        libm::ceil(q)
    };
    // `as` saturates, which is the wanted behaviour for absurdly long persistences.
    cycles as u32
}

/// A limit with a persistence and an action (an MTS-style limit detector).
///
/// The persistence keeps one noisy sample from ending a run while still catching a
/// real, lasting violation within a known number of cycles. The detector trips on the
/// first cycle at which the condition has been true for `persistence_cycles`
/// consecutive cycles, counting the current one; persistence 0 and 1 both trip on the
/// first exceeded cycle. A cycle with the condition false restarts the count.
///
/// A trip is latched: only [`LimitDetector::reset`] clears it, because a fault that
/// goes away on its own has still happened and an operator has to acknowledge it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LimitDetector {
    persistence_cycles: u32,
    action: TripAction,
    exceeded_cycles: u32,
    tripped: bool,
}

impl LimitDetector {
    /// A detector that has not tripped and has seen no exceeded cycle.
    pub const fn new(persistence_cycles: u32, action: TripAction) -> Self {
        Self {
            persistence_cycles,
            action,
            exceeded_cycles: 0,
            tripped: false,
        }
    }

    /// A detector whose persistence is given in time, as config files state it; see
    /// [`persistence_cycles_from_ms`] for the rounding.
    pub fn from_ms(persistence_ms: f64, dt_s: f64, action: TripAction) -> Self {
        Self::new(persistence_cycles_from_ms(persistence_ms, dt_s), action)
    }

    /// Feeds one cycle's condition. Returns true exactly once: on the cycle the detector
    /// trips. Afterwards it returns false, so a caller can act on the return value
    /// without debouncing it again.
    #[inline]
    pub fn update(&mut self, exceeded: bool) -> bool {
        // Counting continues after the trip so the supervisor can see whether the
        // condition is still present before it allows a reset.
        self.exceeded_cycles = if exceeded {
            self.exceeded_cycles.saturating_add(1)
        } else {
            0
        };
        if self.tripped || self.exceeded_cycles < self.persistence_cycles.max(1) {
            return false;
        }
        self.tripped = true;
        true
    }

    /// Whether the detector has tripped since the last reset.
    pub fn is_tripped(&self) -> bool {
        self.tripped
    }

    /// Consecutive cycles, up to and including the last update, with the condition
    /// true. Zero means the condition is clear now.
    pub fn exceeded_cycles(&self) -> u32 {
        self.exceeded_cycles
    }

    /// Configured persistence, cycles.
    pub fn persistence_cycles(&self) -> u32 {
        self.persistence_cycles
    }

    /// What a trip of this detector asks the supervisor to do.
    pub fn action(&self) -> TripAction {
        self.action
    }

    /// Clears the latch and the count: the explicit acknowledgement a latched trip
    /// needs. If the condition is still present, it trips again after a full
    /// persistence.
    pub fn reset(&mut self) {
        self.exceeded_cycles = 0;
        self.tripped = false;
    }
}

/// The following-error trip of one axle, with the numbers an operator needs to tell a
/// stuck sensor from a weak actuator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowingErrorTrip {
    /// Which axle tripped: 0 front, 1 rear.
    pub axle: usize,
    /// Force the nominal actuator would have produced, N.
    pub expected_n: f64,
    /// Force measured, N.
    pub measured_n: f64,
    /// `measured_n − expected_n`, N.
    pub error_n: f64,
}

/// Following-error monitoring (Moog style): compares the measured force with what a
/// nominal actuator would produce from the same commands.
///
/// Comparing against the command itself would trip on every fast in-envelope command,
/// because a healthy actuator lags it; comparing against the nominal model leaves only
/// the deviation from healthy behaviour (a stuck or failing load cell, a weak servo
/// valve, lost pressure) in the error.
///
/// Run it only while the rig is under force control, and call
/// [`FollowingErrorMonitor::reset_to`] at enable.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FollowingErrorMonitor {
    models: [crate::SimulatedActuator; 2],
    following_error_n: f64,
    detectors: [LimitDetector; 2],
    error_n: [f64; 2],
}

impl FollowingErrorMonitor {
    /// A monitor whose nominal actuators are at zero force. `detector` gives the
    /// persistence and action used for each axle (each axle gets its own copy, so one
    /// axle's count never masks the other's; any trip state in it is cleared).
    pub fn new(
        limits: ActuatorLimits,
        dt_s: f64,
        following_error_n: f64,
        detector: LimitDetector,
    ) -> Result<Self, LimitError> {
        limits.validate()?;
        for (field, value) in [("dt_s", dt_s), ("following_error_n", following_error_n)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
        }
        let mut d = detector;
        d.reset();
        Ok(Self {
            models: [crate::SimulatedActuator::Nominal(ActuatorModel::new(limits, dt_s)); 2],
            following_error_n,
            detectors: [d; 2],
            error_n: [0.0; 2],
        })
    }

    /// A monitor whose expected force is that of `dynamics` (an identified rig:
    /// `[actuator.model]`) rather than the nominal lag, so that a rig that is slower or
    /// delayed by design is not taken for a failing one.
    ///
    /// # Errors
    /// As [`Self::new`], and the dynamics' own check.
    pub fn with_dynamics(
        limits: ActuatorLimits,
        dynamics: crate::RigDynamics,
        dt_s: f64,
        following_error_n: f64,
        detector: LimitDetector,
    ) -> Result<Self, LimitError> {
        dynamics.validate(dt_s)?;
        let mut m = Self::new(limits, dt_s, following_error_n, detector)?;
        m.models =
            [crate::SimulatedActuator::Rig(crate::RigActuator::new(limits, dynamics, dt_s)); 2];
        Ok(m)
    }

    /// One cycle.
    ///
    /// `commanded_n` and `enabled` are the command sent the cycle before `measured_n`
    /// was read, i.e. the command that produced this measurement: a command written in
    /// cycle k is read back as force at the start of cycle k+1. Passing the command of
    /// the current cycle instead would compare the rig with a model one cycle ahead,
    /// an error of up to one slew step that has nothing to do with the rig's health.
    ///
    /// A disabled axle is modelled as commanded to zero, as the rig does. A non-finite
    /// command is taken as zero too (the envelope sends zero for it), so the model's
    /// state can never become NaN. A non-finite measurement counts as outside the band.
    ///
    /// Returns the trip of this cycle, if any. If both axles trip in the same cycle, the
    /// one with the larger error (a NaN error counting as the largest) is returned;
    /// [`FollowingErrorMonitor::tripped`] shows both.
    #[inline]
    pub fn update(
        &mut self,
        commanded_n: [f64; 2],
        enabled: [bool; 2],
        measured_n: [f64; 2],
    ) -> Option<FollowingErrorTrip> {
        let mut worst: Option<FollowingErrorTrip> = None;
        for (axle, model) in self.models.iter_mut().enumerate() {
            let command_n = if enabled[axle] && commanded_n[axle].is_finite() {
                commanded_n[axle]
            } else {
                0.0
            };
            let expected_n = model.step(command_n);
            let error_n = measured_n[axle] - expected_n;
            self.error_n[axle] = error_n;
            let exceeded = !within(error_n, self.following_error_n);
            if self.detectors[axle].update(exceeded) {
                let trip = FollowingErrorTrip {
                    axle,
                    expected_n,
                    measured_n: measured_n[axle],
                    error_n,
                };
                worst = match worst {
                    Some(w) if severity_n(w.error_n) >= severity_n(trip.error_n) => Some(w),
                    _ => Some(trip),
                };
            }
        }
        worst
    }

    /// Puts both nominal actuators at rest at the measured force and clears both
    /// detectors. At enable the rig is rarely at zero (preload), and a model started at
    /// zero would trip on a following error the rig never had; clearing the detectors
    /// makes the enable a fresh start, since a latched detector would never report again.
    pub fn reset_to(&mut self, measured_n: [f64; 2]) {
        for (model, &f) in self.models.iter_mut().zip(measured_n.iter()) {
            model.reset_to(f);
        }
        for d in &mut self.detectors {
            d.reset();
        }
        self.error_n = [0.0; 2];
    }

    /// Force the nominal actuators produced in the last update, N.
    pub fn expected_n(&self) -> [f64; 2] {
        [self.models[0].force_n(), self.models[1].force_n()]
    }

    /// Measured minus expected force in the last update, N. For logging the margin to
    /// the band, not only the trips.
    pub fn error_n(&self) -> [f64; 2] {
        self.error_n
    }

    /// Allowed |measured − expected|, N.
    pub fn following_error_n(&self) -> f64 {
        self.following_error_n
    }

    /// Which axles have tripped since the last reset.
    pub fn tripped(&self) -> [bool; 2] {
        [
            self.detectors[0].is_tripped(),
            self.detectors[1].is_tripped(),
        ]
    }

    /// What a following-error trip asks the supervisor to do.
    pub fn action(&self) -> TripAction {
        self.detectors[0].action()
    }

    /// The per-axle detectors, for their counts.
    pub fn detectors(&self) -> &[LimitDetector; 2] {
        &self.detectors
    }
}

/// Bumpless transfer into force control.
///
/// The first command after enable equals the measured force, so enabling does not step
/// the force from whatever the rig holds (preload) to the controller's request. The
/// command then ramps toward the request at a gentle enable slew and, per axle, hands
/// over to the request once it is within one enable step of it.
///
/// The ramp does not clip to ±Fmax (the [`crate::CommandEnvelope`] downstream does),
/// so it expects requests that are already saturated, as the controller's are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BumplessEnable {
    step_n: f64,
    output_n: [f64; 2],
    handed_over: [bool; 2],
    first: bool,
}

impl BumplessEnable {
    /// An enable ramp started from zero force, so using it without
    /// [`BumplessEnable::start`] is still bumpless for a rig at rest.
    ///
    /// `enable_slew_n_per_s` is typically a tenth of the actuator's slew limit: slow
    /// enough that the handover is not felt, fast enough to finish in a fraction of a
    /// second.
    pub fn new(enable_slew_n_per_s: f64, dt_s: f64) -> Result<Self, LimitError> {
        for (field, value) in [("enable_slew_n_per_s", enable_slew_n_per_s), ("dt_s", dt_s)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
        }
        let mut b = Self {
            step_n: enable_slew_n_per_s * dt_s,
            output_n: [0.0; 2],
            handed_over: [false; 2],
            first: true,
        };
        b.start([0.0; 2]);
        Ok(b)
    }

    /// Starts a new enable from the measured force. A non-finite measurement is taken
    /// as zero so the ramp state can never become NaN; [`check_enable_force`] should
    /// have refused the enable before that.
    pub fn start(&mut self, measured_n: [f64; 2]) {
        self.output_n = measured_n.map(finite_or_zero);
        self.handed_over = [false; 2];
        self.first = true;
    }

    /// One cycle: the command to pass on to the envelope. Non-finite requests are taken
    /// as zero, as the envelope does, so the ramp never carries a NaN forward.
    #[inline]
    pub fn apply(&mut self, request_n: [f64; 2]) -> [f64; 2] {
        if self.first {
            self.first = false;
            return self.output_n;
        }
        for (i, &r) in request_n.iter().enumerate() {
            let r = finite_or_zero(r);
            if self.handed_over[i] {
                self.output_n[i] = r;
                continue;
            }
            let delta = r - self.output_n[i];
            if delta.abs() <= self.step_n {
                self.output_n[i] = r;
                self.handed_over[i] = true;
            } else {
                self.output_n[i] += libm::copysign(self.step_n, delta);
            }
        }
        self.output_n
    }

    /// Whether both axles have handed over to the request; from then on
    /// [`BumplessEnable::apply`] passes the request through.
    pub fn is_done(&self) -> bool {
        self.handed_over == [true; 2]
    }

    /// Which axles have handed over.
    pub fn handed_over(&self) -> [bool; 2] {
        self.handed_over
    }

    /// The last command returned (the measured force before the first apply), N.
    pub fn output_n(&self) -> [f64; 2] {
        self.output_n
    }

    /// Largest change of the command per cycle during the ramp, N.
    pub fn step_n(&self) -> f64 {
        self.step_n
    }
}

/// Refuses an enable when an axle already measures more than `tolerance_n`: a large
/// force before force control starts means a clamped specimen, a wrong load-cell zero or
/// a failed sensor, and a bumpless start would hold that force instead of questioning
/// it. Returns the first offending axle; a non-finite reading is always refused, and a
/// NaN tolerance refuses every reading.
pub fn check_enable_force(measured_n: [f64; 2], tolerance_n: f64) -> Result<(), usize> {
    for (axle, &f) in measured_n.iter().enumerate() {
        if !within(f, tolerance_n) {
            return Err(axle);
        }
    }
    Ok(())
}

/// Hydraulic supply state. Force control is allowed only at high pressure: at low
/// pressure the servo valves cannot deliver the rated force and slew, so the nominal
/// model and every following-error band would be wrong.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum HydraulicPressure {
    /// No supply pressure: the start-up and shut-down state.
    #[default]
    Off,
    /// Reduced pressure, for positioning and checks at limited force.
    Low,
    /// Full pressure: the only state in which force commands are allowed.
    High,
}

impl HydraulicPressure {
    /// Whether force commands may be sent in this state.
    pub const fn allows_force(self) -> bool {
        matches!(self, HydraulicPressure::High)
    }

    /// Stable machine name, for logs and config files.
    pub const fn as_str(self) -> &'static str {
        match self {
            HydraulicPressure::Off => "off",
            HydraulicPressure::Low => "low",
            HydraulicPressure::High => "high",
        }
    }
}

/// |x| ≤ limit, false if either is NaN: every interlock comparison must fail towards
/// tripping.
#[inline]
fn within(x: f64, limit: f64) -> bool {
    matches!(
        x.abs().partial_cmp(&limit),
        Some(core::cmp::Ordering::Less | core::cmp::Ordering::Equal)
    )
}

/// Sort key for simultaneous trips: a NaN error is the worst.
#[inline]
fn severity_n(error_n: f64) -> f64 {
    if error_n.is_nan() {
        f64::INFINITY
    } else {
        error_n.abs()
    }
}

/// `x`, or zero when it is not finite: how the enable ramp (and the command envelope)
/// take a non-finite request, and what the ramp passes on for an axle that has handed
/// over.
#[inline]
pub fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() {
        x
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_are_ordered_by_severity() {
        use TripAction::*;
        assert!(Indicate < Hold && Hold < Ramp && Ramp < Disable);
        assert_eq!(
            [Hold, Indicate, Disable, Ramp].into_iter().max(),
            Some(Disable)
        );
        assert_eq!([Indicate, Ramp, Hold].into_iter().max(), Some(Ramp));
        assert_eq!(
            [Indicate, Hold, Ramp, Disable].map(TripAction::as_str),
            ["indicate", "hold", "ramp", "disable"]
        );
    }

    #[cfg(feature = "serde")]
    #[test]
    fn actions_and_pressure_deserialize_from_snake_case() {
        use serde::de::{value::StrDeserializer, Deserialize, IntoDeserializer};
        for a in [
            TripAction::Indicate,
            TripAction::Hold,
            TripAction::Ramp,
            TripAction::Disable,
        ] {
            let d: StrDeserializer<'_, serde::de::value::Error> = a.as_str().into_deserializer();
            assert_eq!(TripAction::deserialize(d), Ok(a));
        }
        let d: StrDeserializer<'_, serde::de::value::Error> = "Ramp".into_deserializer();
        assert!(TripAction::deserialize(d).is_err());
        let d: StrDeserializer<'_, serde::de::value::Error> = "high".into_deserializer();
        assert_eq!(
            HydraulicPressure::deserialize(d),
            Ok(HydraulicPressure::High)
        );
    }

    /// The cycle (0-based) at which a detector with `p` trips on a condition that is
    /// true from cycle 0 on.
    fn trip_cycle(p: u32) -> Option<u32> {
        let mut d = LimitDetector::new(p, TripAction::Ramp);
        (0..100).find(|_| d.update(true))
    }

    #[test]
    fn trips_exactly_at_the_persistence_cycle() {
        assert_eq!(trip_cycle(0), Some(0));
        assert_eq!(trip_cycle(1), Some(0));
        assert_eq!(trip_cycle(2), Some(1));
        assert_eq!(trip_cycle(5), Some(4));
        assert_eq!(trip_cycle(50), Some(49));
    }

    #[test]
    fn a_clear_cycle_restarts_the_count() {
        let mut d = LimitDetector::new(3, TripAction::Hold);
        assert!(!d.update(true));
        assert!(!d.update(true));
        assert!(!d.update(false));
        assert_eq!(d.exceeded_cycles(), 0);
        assert!(!d.update(true));
        assert!(!d.update(true));
        assert!(!d.is_tripped());
        assert!(d.update(true));
        assert!(d.is_tripped());
        assert_eq!(d.action(), TripAction::Hold);
    }

    #[test]
    fn a_trip_latches_until_reset() {
        let mut d = LimitDetector::new(2, TripAction::Ramp);
        assert!(!d.update(true));
        assert!(d.update(true));
        // Neither a persisting nor a cleared condition reports or clears the trip.
        for &c in &[true, true, false, false, true, true, true] {
            assert!(!d.update(c));
            assert!(d.is_tripped());
        }
        d.reset();
        assert!(!d.is_tripped());
        assert_eq!(d.exceeded_cycles(), 0);
        // A full persistence again, even though the condition was present before.
        assert!(!d.update(true));
        assert!(d.update(true));
    }

    #[test]
    fn persistence_from_ms_rounds_up() {
        assert_eq!(persistence_cycles_from_ms(5.0, 1e-3), 5);
        assert_eq!(persistence_cycles_from_ms(2.5, 1e-3), 3);
        assert_eq!(persistence_cycles_from_ms(0.1, 1e-3), 1);
        assert_eq!(persistence_cycles_from_ms(1.0001, 1e-3), 2);
        // Binary rounding of decimal inputs must not add a cycle.
        for n in 1..=1000u32 {
            assert_eq!(
                persistence_cycles_from_ms(n as f64, 1e-3),
                n,
                "{n} ms at 1 ms"
            );
            assert_eq!(
                persistence_cycles_from_ms(n as f64 * 0.5, 5e-4),
                n,
                "{n} at 0.5 ms"
            );
            assert_eq!(
                persistence_cycles_from_ms(n as f64 * 0.1, 1e-4),
                n,
                "{n} at 0.1 ms"
            );
        }
        assert_eq!(persistence_cycles_from_ms(3.0, 2e-3), 2);
        assert_eq!(persistence_cycles_from_ms(1e300, 1e-3), u32::MAX);
        // Nonsense makes the detector eager, never silent.
        assert_eq!(persistence_cycles_from_ms(f64::NAN, 1e-3), 0);
        assert_eq!(persistence_cycles_from_ms(f64::INFINITY, 1e-3), 0);
        assert_eq!(persistence_cycles_from_ms(-5.0, 1e-3), 0);
        assert_eq!(persistence_cycles_from_ms(5.0, 0.0), 0);
        let d = LimitDetector::from_ms(2.5, 1e-3, TripAction::Disable);
        assert_eq!(d.persistence_cycles(), 3);
    }

    #[test]
    fn bumpless_starts_at_the_measured_force_and_ramps_to_the_request() {
        let dt = 1e-3;
        // A tenth of the paper's 200 kN/s: 20 N per cycle.
        let mut b = BumplessEnable::new(20_000.0, dt).unwrap();
        assert!((b.step_n() - 20.0).abs() < 1e-12);
        b.start([800.0, -300.0]);
        let first = b.apply([0.0, 0.0]);
        assert_eq!(first, [800.0, -300.0]);
        let mut prev = first;
        let mut cycles = 1;
        while !b.is_done() {
            let out = b.apply([0.0, 0.0]);
            for i in 0..2 {
                assert!((out[i] - prev[i]).abs() <= b.step_n() * (1.0 + 1e-12));
            }
            prev = out;
            cycles += 1;
            assert!(cycles < 1000, "never handed over");
        }
        assert_eq!(prev, [0.0, 0.0]);
        // 800 N at 20 N per cycle: 40 steps after the first command.
        assert_eq!(cycles, 41);
        // Handed over: the request passes through, however fast it moves.
        assert_eq!(b.apply([4000.0, -4000.0]), [4000.0, -4000.0]);
        assert_eq!(b.apply([-1.5, 2.5]), [-1.5, 2.5]);
    }

    #[test]
    fn bumpless_hands_over_each_axle_on_its_own() {
        let mut b = BumplessEnable::new(20_000.0, 1e-3).unwrap();
        b.start([0.0, 500.0]);
        b.apply([10.0, 0.0]);
        // Front is within one step of its request: handed over; rear keeps ramping.
        assert_eq!(b.apply([10.0, 0.0]), [10.0, 480.0]);
        assert_eq!(b.handed_over(), [true, false]);
        assert!(!b.is_done());
        // The handed-over front follows its request at once, the rear still ramps.
        assert_eq!(b.apply([1000.0, 0.0]), [1000.0, 460.0]);
    }

    #[test]
    fn bumpless_follows_a_moving_request() {
        let mut b = BumplessEnable::new(20_000.0, 1e-3).unwrap();
        b.start([800.0, 800.0]);
        let mut prev = b.apply([0.0; 2]);
        // A request moving away at 10 N per cycle is caught at the 20 N enable step.
        for k in 1..2000 {
            let r = -(k as f64) * 10.0;
            let out = b.apply([r, r]);
            for i in 0..2 {
                assert!((out[i] - prev[i]).abs() <= 20.0 + 1e-9);
            }
            prev = out;
            if b.is_done() {
                assert_eq!(out, [r, r]);
                return;
            }
        }
        panic!("never handed over");
    }

    #[test]
    fn bumpless_never_produces_nan() {
        let mut b = BumplessEnable::new(20_000.0, 1e-3).unwrap();
        b.start([f64::NAN, f64::INFINITY]);
        assert_eq!(b.apply([0.0; 2]), [0.0, 0.0]);
        b.start([800.0, -800.0]);
        let mut prev = b.apply([f64::NAN, f64::NEG_INFINITY]);
        assert_eq!(prev, [800.0, -800.0]);
        let wild = [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            1e300,
            -1e300,
            0.0,
        ];
        for k in 0..5000 {
            let out = b.apply([wild[k % wild.len()], wild[(k / 3) % wild.len()]]);
            for i in 0..2 {
                assert!(out[i].is_finite(), "cycle {k}: {out:?}");
                if !b.handed_over()[i] {
                    assert!((out[i] - prev[i]).abs() <= 20.0 + 1e-9);
                }
            }
            prev = out;
        }
    }

    #[test]
    fn bumpless_rejects_bad_parameters() {
        assert_eq!(
            BumplessEnable::new(0.0, 1e-3).unwrap_err().field,
            "enable_slew_n_per_s"
        );
        assert_eq!(
            BumplessEnable::new(20_000.0, f64::NAN).unwrap_err().field,
            "dt_s"
        );
    }

    #[test]
    fn enable_force_check_names_the_axle() {
        assert_eq!(check_enable_force([800.0, -900.0], 1000.0), Ok(()));
        assert_eq!(check_enable_force([800.0, -1200.0], 1000.0), Err(1));
        assert_eq!(check_enable_force([1500.0, -1200.0], 1000.0), Err(0));
        assert_eq!(check_enable_force([0.0, f64::NAN], 1000.0), Err(1));
        assert_eq!(check_enable_force([1000.0, -1000.0], 1000.0), Ok(()));
        assert_eq!(check_enable_force([0.0, 0.0], f64::NAN), Err(0));
    }

    #[test]
    fn only_high_pressure_allows_force() {
        assert!(!HydraulicPressure::Off.allows_force());
        assert!(!HydraulicPressure::Low.allows_force());
        assert!(HydraulicPressure::High.allows_force());
        assert_eq!(HydraulicPressure::default(), HydraulicPressure::Off);
    }

    #[test]
    fn monitor_rejects_bad_parameters() {
        let d = LimitDetector::new(5, TripAction::Ramp);
        let l = ActuatorLimits::PAPER;
        assert_eq!(
            FollowingErrorMonitor::new(l, 1e-3, 0.0, d)
                .unwrap_err()
                .field,
            "following_error_n"
        );
        assert_eq!(
            FollowingErrorMonitor::new(l, -1e-3, 500.0, d)
                .unwrap_err()
                .field,
            "dt_s"
        );
        let mut bad = l;
        bad.bandwidth_hz = f64::NAN;
        assert_eq!(
            FollowingErrorMonitor::new(bad, 1e-3, 500.0, d)
                .unwrap_err()
                .field,
            "bandwidth_hz"
        );
    }

    #[test]
    fn monitor_counts_a_nan_measurement_as_exceeded() {
        let d = LimitDetector::new(2, TripAction::Disable);
        let mut m = FollowingErrorMonitor::new(ActuatorLimits::PAPER, 1e-3, 500.0, d).unwrap();
        assert_eq!(m.update([0.0; 2], [true; 2], [0.0, f64::NAN]), None);
        let t = m.update([0.0; 2], [true; 2], [0.0, f64::NAN]).unwrap();
        assert_eq!(t.axle, 1);
        assert_eq!(m.tripped(), [false, true]);
        assert_eq!(m.action(), TripAction::Disable);
        // Latched: no second report; a NaN command does not poison the model.
        assert_eq!(m.update([f64::NAN; 2], [true; 2], [0.0, 0.0]), None);
        assert_eq!(m.expected_n(), [0.0, 0.0]);
    }

    #[test]
    fn simultaneous_trips_report_the_larger_error() {
        let d = LimitDetector::new(1, TripAction::Ramp);
        let mut m = FollowingErrorMonitor::new(ActuatorLimits::PAPER, 1e-3, 500.0, d).unwrap();
        let t = m.update([0.0; 2], [true; 2], [600.0, -900.0]).unwrap();
        assert_eq!(t.axle, 1);
        assert_eq!(t.error_n, -900.0);
        assert_eq!(m.tripped(), [true, true]);
        m.reset_to([0.0; 2]);
        assert_eq!(m.tripped(), [false, false]);
        let t = m.update([0.0; 2], [true; 2], [f64::NAN, -900.0]).unwrap();
        assert_eq!(t.axle, 0);
    }
}
