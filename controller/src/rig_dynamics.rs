//! A rig whose actuator is not the nominal model (issue 25, item 5): the true dynamics a
//! commissioning engineer meets, so the host can test identification, design against the
//! identified model and the margins without hardware.
//!
//! [`RigDynamics`] says how the rig differs from the nominal [`ActuatorModel`] (a
//! first-order lag at `actuator.bandwidth_hz`, unit gain): a static gain error, another
//! first-order bandwidth or a second-order servo-valve (natural frequency and damping), a
//! deadband on the command, and extra transport delay in whole cycles. [`RigActuator`]
//! runs it. Whatever the dynamics, the rig's own force and slew limits come last, as in
//! [`ActuatorModel`], so its output stays inside ±Fmax and the slew limit.
//!
//! Heap-free: the delay line is a fixed array of [`MAX_RIG_DELAY_CYCLES`].

use crate::ActuatorModel;
use crate::{ActuatorLimits, LimitError};

/// The longest extra transport delay a [`RigActuator`] models, cycles.
pub const MAX_RIG_DELAY_CYCLES: usize = 64;

/// Internal substeps per cycle of the second-order valve (RK4): ωn·h stays below 0.1 up
/// to a 150 Hz valve at 1 kHz, far inside RK4's stability region.
const VALVE_SUBSTEPS: u32 = 10;

/// The servo-valve's order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ValveOrder {
    /// A first-order lag at this bandwidth, Hz.
    First {
        /// −3 dB bandwidth, Hz.
        bandwidth_hz: f64,
    },
    /// A second-order lag: natural frequency and damping ratio.
    Second {
        /// Natural frequency, Hz.
        natural_hz: f64,
        /// Damping ratio (0.3 rings, 1 is critically damped).
        damping_ratio: f64,
    },
}

/// How the rig's actuator differs from the nominal model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigDynamics {
    /// Static gain: produced force per commanded force (1 = nominal).
    pub gain: f64,
    /// The valve's dynamics.
    pub valve: ValveOrder,
    /// Commands with |F| below this produce no force; above it the force is reduced by it
    /// (a valve's overlap), N.
    pub deadband_n: f64,
    /// Extra transport delay before the valve, whole cycles (0–[`MAX_RIG_DELAY_CYCLES`]).
    pub delay_cycles: u32,
}

impl RigDynamics {
    /// The nominal rig of `limits`: unit gain, its first-order bandwidth, no deadband, no
    /// extra delay.
    pub fn nominal(limits: &ActuatorLimits) -> Self {
        RigDynamics {
            gain: 1.0,
            valve: ValveOrder::First {
                bandwidth_hz: limits.bandwidth_hz,
            },
            deadband_n: 0.0,
            delay_cycles: 0,
        }
    }

    /// Every field in range; the error names the field as spelled in config files
    /// (`virtual_rig.*`).
    pub fn validate(&self, dt_s: f64) -> Result<(), LimitError> {
        let nyquist_hz = 0.5 / dt_s;
        let check = |field, value: f64, ok: bool, expected| {
            if value.is_finite() && ok {
                Ok(())
            } else {
                Err(LimitError {
                    field,
                    value,
                    expected,
                })
            }
        };
        check(
            "virtual_rig.gain",
            self.gain,
            self.gain > 0.0 && self.gain <= 2.0,
            "a gain > 0 and at most 2",
        )?;
        check(
            "virtual_rig.deadband_n",
            self.deadband_n,
            self.deadband_n >= 0.0,
            "a force >= 0",
        )?;
        check(
            "virtual_rig.delay_cycles",
            f64::from(self.delay_cycles),
            self.delay_cycles as usize <= MAX_RIG_DELAY_CYCLES,
            "at most 64 cycles of extra delay",
        )?;
        match self.valve {
            ValveOrder::First { bandwidth_hz } => check(
                "virtual_rig.bandwidth_hz",
                bandwidth_hz,
                bandwidth_hz > 0.0 && bandwidth_hz < nyquist_hz,
                "a bandwidth > 0 and below the loop's Nyquist frequency",
            ),
            ValveOrder::Second {
                natural_hz,
                damping_ratio,
            } => {
                check(
                    "virtual_rig.natural_frequency_hz",
                    natural_hz,
                    natural_hz > 0.0 && natural_hz <= 0.3 * nyquist_hz,
                    "a natural frequency > 0 and at most 0.3 × the loop's Nyquist frequency",
                )?;
                check(
                    "virtual_rig.damping_ratio",
                    damping_ratio,
                    damping_ratio > 0.0 && damping_ratio <= 5.0,
                    "a damping ratio > 0 and at most 5",
                )
            }
        }
    }
}

/// One rig actuator with [`RigDynamics`]: command → delay → deadband → gain → valve →
/// saturation → slew limiter → force.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigActuator {
    limits: ActuatorLimits,
    dynamics: RigDynamics,
    dt_s: f64,
    delay_line: [f64; MAX_RIG_DELAY_CYCLES],
    head: usize,
    /// First order: the lag coefficient; second order: unused.
    lag_coeff: f64,
    /// Valve state: position (N) and, for the second order, its rate (N/s).
    valve_n: f64,
    valve_rate: f64,
    max_step_n: f64,
    force_n: f64,
}

impl RigActuator {
    /// A rig actuator at rest, stepped every `dt_s` (the dynamics are validated by the
    /// caller with [`RigDynamics::validate`]).
    pub fn new(limits: ActuatorLimits, dynamics: RigDynamics, dt_s: f64) -> Self {
        let lag_coeff = match dynamics.valve {
            ValveOrder::First { bandwidth_hz } => {
                1.0 - libm::exp(-dt_s * 2.0 * core::f64::consts::PI * bandwidth_hz)
            }
            ValveOrder::Second { .. } => 0.0,
        };
        RigActuator {
            limits,
            dynamics,
            dt_s,
            delay_line: [0.0; MAX_RIG_DELAY_CYCLES],
            head: 0,
            lag_coeff,
            valve_n: 0.0,
            valve_rate: 0.0,
            max_step_n: limits.max_slew_n_per_s * dt_s,
            force_n: 0.0,
        }
    }

    /// The dynamics in use.
    pub fn dynamics(&self) -> &RigDynamics {
        &self.dynamics
    }

    /// Force currently produced, N.
    pub fn force_n(&self) -> f64 {
        self.force_n
    }

    /// Puts the actuator at rest at `force_n`, as [`crate::ActuatorModel::reset_to`]
    /// does: the valve settled there, not moving, and the delay line full of the command
    /// that holds it (`force_n / gain`; the deadband is ignored). Clamped to ±Fmax; a
    /// non-finite force is taken as zero.
    pub fn reset_to(&mut self, force_n: f64) {
        let f = if force_n.is_finite() {
            force_n.clamp(-self.limits.max_force_n, self.limits.max_force_n)
        } else {
            0.0
        };
        self.valve_n = f;
        self.valve_rate = 0.0;
        self.force_n = f;
        self.delay_line = [f / self.dynamics.gain; MAX_RIG_DELAY_CYCLES];
        self.head = 0;
    }

    /// Advances one cycle with `command_n` held; returns the new output force.
    pub fn step(&mut self, command_n: f64) -> f64 {
        let c = if command_n.is_finite() {
            command_n
        } else {
            0.0
        };
        let d = self.dynamics.delay_cycles as usize;
        let delayed = if d == 0 {
            c
        } else {
            let out = self.delay_line[self.head];
            self.delay_line[self.head] = c;
            self.head = (self.head + 1) % d;
            out
        };
        let db = self.dynamics.deadband_n;
        let past_deadband = if delayed.abs() <= db {
            0.0
        } else {
            delayed - db.copysign(delayed)
        };
        let target = self.dynamics.gain * past_deadband;
        match self.dynamics.valve {
            ValveOrder::First { .. } => self.valve_n += self.lag_coeff * (target - self.valve_n),
            ValveOrder::Second {
                natural_hz,
                damping_ratio,
            } => {
                let wn = 2.0 * core::f64::consts::PI * natural_hz;
                let h = self.dt_s / f64::from(VALVE_SUBSTEPS);
                let f = |x: f64, v: f64| (v, wn * wn * (target - x) - 2.0 * damping_ratio * wn * v);
                for _ in 0..VALVE_SUBSTEPS {
                    let (x, v) = (self.valve_n, self.valve_rate);
                    let (k1x, k1v) = f(x, v);
                    let (k2x, k2v) = f(x + 0.5 * h * k1x, v + 0.5 * h * k1v);
                    let (k3x, k3v) = f(x + 0.5 * h * k2x, v + 0.5 * h * k2v);
                    let (k4x, k4v) = f(x + h * k3x, v + h * k3v);
                    self.valve_n = x + h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
                    self.valve_rate = v + h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
                }
            }
        }
        let saturated = self
            .valve_n
            .clamp(-self.limits.max_force_n, self.limits.max_force_n);
        self.force_n += (saturated - self.force_n).clamp(-self.max_step_n, self.max_step_n);
        self.force_n
    }
}

/// An actuator as a simulation or a monitor steps it: the nominal `[actuator]` lag, or
/// a rig with its own dynamics (`[virtual_rig]`, an identified `[actuator.model]`).
// The rig variant carries its delay line (about 600 bytes); boxing it would need a heap,
// which the ECU build does not have.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SimulatedActuator {
    /// The nominal `[actuator]` lag (bit for bit the `ActuatorModel` it always was).
    Nominal(ActuatorModel),
    /// An identified rig (`[actuator.model]`).
    Rig(RigActuator),
}

impl SimulatedActuator {
    /// The nominal model of `limits`, or `rig` when given.
    pub fn new(limits: ActuatorLimits, rig: Option<RigDynamics>, dt_s: f64) -> Self {
        match rig {
            None => SimulatedActuator::Nominal(ActuatorModel::new(limits, dt_s)),
            Some(d) => SimulatedActuator::Rig(RigActuator::new(limits, d, dt_s)),
        }
    }

    /// Advances one cycle with `command_n` held; returns the new output force.
    #[inline]
    pub fn step(&mut self, command_n: f64) -> f64 {
        match self {
            SimulatedActuator::Nominal(m) => m.step(command_n),
            SimulatedActuator::Rig(m) => m.step(command_n),
        }
    }

    /// At rest at `force_n`.
    pub fn reset_to(&mut self, force_n: f64) {
        match self {
            SimulatedActuator::Nominal(m) => m.reset_to(force_n),
            SimulatedActuator::Rig(m) => m.reset_to(force_n),
        }
    }

    /// Force currently produced, N.
    pub fn force_n(&self) -> f64 {
        match self {
            SimulatedActuator::Nominal(m) => m.force_n(),
            SimulatedActuator::Rig(m) => m.force_n(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ActuatorModel;

    const DT: f64 = 1e-3;

    fn step_response(dynamics: RigDynamics, level_n: f64, n: usize) -> [f64; 400] {
        let mut a = RigActuator::new(ActuatorLimits::PAPER, dynamics, DT);
        let mut out = [0.0; 400];
        for o in out.iter_mut().take(n) {
            *o = a.step(level_n);
        }
        out
    }

    #[test]
    fn the_nominal_rig_is_the_nominal_actuator_model() {
        let lim = ActuatorLimits::PAPER;
        let mut rig = RigActuator::new(lim, RigDynamics::nominal(&lim), DT);
        let mut model = ActuatorModel::new(lim, DT);
        for k in 0..5000 {
            let c =
                4000.0 * libm::sin(k as f64 * 0.037) + if k % 700 < 350 { 3000.0 } else { -3000.0 };
            let (a, b) = (rig.step(c), model.step(c));
            assert!(
                (a - b).abs() <= 1e-9 * b.abs().max(1.0),
                "cycle {k}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn gain_deadband_and_delay_do_what_they_say() {
        let lim = ActuatorLimits::PAPER;
        let dynamics = RigDynamics {
            gain: 0.9,
            deadband_n: 100.0,
            delay_cycles: 4,
            ..RigDynamics::nominal(&lim)
        };
        // Inside the deadband: nothing, ever.
        assert!(step_response(dynamics, 99.0, 400).iter().all(|&f| f == 0.0));
        let r = step_response(dynamics, 1100.0, 400);
        // Nothing moves for the 4 cycles of delay, then the force settles to 0.9 × (1100 − 100).
        assert!(r[..4].iter().all(|&f| f == 0.0), "{:?}", &r[..6]);
        assert!(r[4] > 0.0);
        assert!((r[399] - 900.0).abs() < 1e-6, "{}", r[399]);
    }

    #[test]
    fn a_light_damped_valve_overshoots_and_a_first_order_one_does_not() {
        let lim = ActuatorLimits::PAPER;
        let second = RigDynamics {
            valve: ValveOrder::Second {
                natural_hz: 40.0,
                damping_ratio: 0.3,
            },
            ..RigDynamics::nominal(&lim)
        };
        let r = step_response(second, 1000.0, 400);
        let peak = r.iter().cloned().fold(0.0, f64::max);
        // The peak overshoot of a second-order step: exp(−πζ/√(1−ζ²)) = 37 % at ζ = 0.3.
        let want = libm::exp(-core::f64::consts::PI * 0.3 / libm::sqrt(1.0 - 0.09));
        assert!(
            ((peak - 1000.0) / 1000.0 - want).abs() < 0.02,
            "peak {peak}"
        );
        assert!((r[399] - 1000.0).abs() < 5.0, "{}", r[399]);
        let first = step_response(RigDynamics::nominal(&lim), 1000.0, 400);
        assert!(first.iter().all(|&f| f <= 1000.0 + 1e-9));
    }

    #[test]
    fn the_output_stays_inside_the_rigs_force_and_slew_limits() {
        let lim = ActuatorLimits::PAPER;
        let wild = RigDynamics {
            gain: 2.0,
            valve: ValveOrder::Second {
                natural_hz: 100.0,
                damping_ratio: 0.05,
            },
            deadband_n: 0.0,
            delay_cycles: 7,
        };
        let mut a = RigActuator::new(lim, wild, DT);
        let mut prev = 0.0;
        for k in 0..20_000 {
            let c = if (k / 13) % 2 == 0 { 5000.0 } else { -5000.0 };
            let f = a.step(c);
            assert!(f.abs() <= lim.max_force_n + 1e-9, "{f}");
            assert!(
                (f - prev).abs() <= lim.max_slew_n_per_s * DT + 1e-6,
                "{f} after {prev}"
            );
            prev = f;
        }
        assert!(a.step(f64::NAN).is_finite());
    }

    #[test]
    fn reset_puts_the_rig_at_rest_where_it_stays() {
        let lim = ActuatorLimits::PAPER;
        let second = RigDynamics {
            gain: 0.8,
            valve: ValveOrder::Second {
                natural_hz: 40.0,
                damping_ratio: 0.3,
            },
            deadband_n: 0.0,
            delay_cycles: 3,
        };
        let mut a = RigActuator::new(lim, second, DT);
        a.reset_to(800.0);
        assert_eq!(a.force_n(), 800.0);
        // Holding the command that produces 800 N (800 / 0.8) moves nothing.
        for _ in 0..200 {
            assert!((a.step(1000.0) - 800.0).abs() < 1e-9, "{}", a.force_n());
        }
        a.reset_to(1e9);
        assert_eq!(a.force_n(), lim.max_force_n);
        a.reset_to(f64::NAN);
        assert_eq!(a.force_n(), 0.0);
    }

    #[test]
    fn out_of_range_dynamics_are_refused_naming_the_key() {
        let lim = ActuatorLimits::PAPER;
        let bad = |d: RigDynamics| d.validate(DT).unwrap_err().field;
        let n = RigDynamics::nominal(&lim);
        assert_eq!(bad(RigDynamics { gain: 0.0, ..n }), "virtual_rig.gain");
        assert_eq!(
            bad(RigDynamics {
                deadband_n: -1.0,
                ..n
            }),
            "virtual_rig.deadband_n"
        );
        assert_eq!(
            bad(RigDynamics {
                delay_cycles: 65,
                ..n
            }),
            "virtual_rig.delay_cycles"
        );
        assert_eq!(
            bad(RigDynamics {
                valve: ValveOrder::First {
                    bandwidth_hz: 600.0
                },
                ..n
            }),
            "virtual_rig.bandwidth_hz"
        );
        assert_eq!(
            bad(RigDynamics {
                valve: ValveOrder::Second {
                    natural_hz: 40.0,
                    damping_ratio: f64::NAN
                },
                ..n
            }),
            "virtual_rig.damping_ratio"
        );
        assert!(n.validate(DT).is_ok());
    }
}
