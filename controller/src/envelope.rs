//! The command safety envelope: the last thing every command passes before it leaves
//! the runner, and the ramp to zero that the safe state uses.

use crate::LimitError;

/// Commands for both actuators as sent to the rig.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ActuatorCommand {
    /// Force setpoint [front, rear], N.
    pub force_n: [f64; 2],
    /// Whether each actuator is enabled.
    pub enabled: [bool; 2],
}

/// What the envelope did to a request.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EnvelopeFlags {
    /// The request exceeded ±max force and was clipped.
    pub force_clipped: [bool; 2],
    /// The request moved faster than the slew limit and was rate-limited.
    pub slew_limited: [bool; 2],
    /// The request was NaN or infinite; it was treated as a request for zero.
    pub non_finite: [bool; 2],
}

/// Force and per-cycle slew envelope on outgoing commands.
///
/// Guarantees, for every value returned by [`CommandEnvelope::apply`]:
/// |F| ≤ max_force_n and |F_k − F_{k−1}| ≤ max_slew_n_per_s · dt_s, starting from 0.
/// The slew bound is per command (per cycle at the nominal period), which is what a
/// receiver can check frame by frame.
///
/// The limits may be tightened while running ([`CommandEnvelope::tighten`], `--live-tune`),
/// never loosened. A lower force limit takes effect no faster than the slew limit lets a
/// command follow it: the limit in use starts at the larger of the new limit and the last
/// command's magnitude, and comes down one step per command, so both bounds hold across
/// the change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CommandEnvelope {
    /// The force limit in use, N: above `target_force_n` only while coming down to it.
    pub(crate) max_force_n: f64,
    pub(crate) max_step_n: f64,
    pub(crate) last_n: [f64; 2],
    /// The force limit configured (or tightened to), N.
    pub(crate) target_force_n: f64,
    /// The command period the step was derived for, s.
    pub(crate) dt_s: f64,
}

impl CommandEnvelope {
    /// An envelope whose last command was zero.
    pub fn new(max_force_n: f64, max_slew_n_per_s: f64, dt_s: f64) -> Result<Self, LimitError> {
        for (field, value) in [
            ("max_force_n", max_force_n),
            ("max_slew_n_per_s", max_slew_n_per_s),
            ("dt_s", dt_s),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
        }
        Ok(Self {
            max_force_n,
            max_step_n: max_slew_n_per_s * dt_s,
            last_n: [0.0; 2],
            target_force_n: max_force_n,
            dt_s,
        })
    }

    /// Tightens the limits while running: `max_force_n` and `max_slew_n_per_s` must each
    /// be above 0 and at most the limit in use (equal keeps it). The slew limit applies from
    /// the next command; the force limit comes down to `max_force_n` from the last command's
    /// magnitude at the (new) slew limit (see the type's docs).
    ///
    /// # Errors
    /// [`LimitError`] for a value that is not finite and > 0 or would loosen a limit;
    /// nothing changes.
    pub fn tighten(&mut self, max_force_n: f64, max_slew_n_per_s: f64) -> Result<(), LimitError> {
        let step_n = max_slew_n_per_s * self.dt_s;
        for (field, value, in_use) in [
            ("max_force_n", max_force_n, self.target_force_n),
            ("max_slew_n_per_s", step_n, self.max_step_n),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(LimitError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
            if value > in_use {
                return Err(LimitError {
                    field,
                    value,
                    expected: "at most the limit in use (a limit may only be tightened)",
                });
            }
        }
        self.max_step_n = step_n;
        self.target_force_n = max_force_n;
        let held_n = self.last_n[0].abs().max(self.last_n[1].abs());
        self.max_force_n = self.max_force_n.min(max_force_n.max(held_n));
        Ok(())
    }

    /// The force limit configured or tightened to, N ([`Self::max_force_n`] is the one
    /// in use, above it while coming down).
    pub fn target_force_n(&self) -> f64 {
        self.target_force_n
    }

    /// Largest change of one command from the previous one, N.
    pub fn max_step_n(&self) -> f64 {
        self.max_step_n
    }

    /// Force limit, N.
    pub fn max_force_n(&self) -> f64 {
        self.max_force_n
    }

    /// The last command returned.
    pub fn last_n(&self) -> [f64; 2] {
        self.last_n
    }

    /// Limits a force request and returns the command to send.
    #[inline]
    pub fn apply(&mut self, request_n: [f64; 2]) -> ([f64; 2], EnvelopeFlags) {
        if self.max_force_n > self.target_force_n {
            // A tightened limit comes down one step per command: the last command is
            // within it, so the next can follow it without exceeding the slew limit.
            self.max_force_n = (self.max_force_n - self.max_step_n).max(self.target_force_n);
        }
        let mut flags = EnvelopeFlags::default();
        for (i, &requested) in request_n.iter().enumerate() {
            let mut r = requested;
            if !r.is_finite() {
                flags.non_finite[i] = true;
                r = 0.0;
            }
            let clipped = r.clamp(-self.max_force_n, self.max_force_n);
            flags.force_clipped[i] = clipped != r;
            let delta = clipped - self.last_n[i];
            let limited = delta.clamp(-self.max_step_n, self.max_step_n);
            flags.slew_limited[i] = limited != delta;
            // Clamp again: keeps the force bound exact even with rounding in last + step.
            self.last_n[i] = (self.last_n[i] + limited).clamp(-self.max_force_n, self.max_force_n);
        }
        (self.last_n, flags)
    }

    /// One step of the safe-state ramp: moves both commands toward zero at the slew
    /// limit. Returns the commands and whether both have reached zero.
    #[inline]
    pub fn ramp_to_zero(&mut self) -> ([f64; 2], bool) {
        let (cmd, _) = self.apply([0.0, 0.0]);
        (cmd, cmd == [0.0, 0.0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tightened_force_limit_comes_down_within_the_slew_limit() {
        // Held at +4.8 kN and −3 kN, the limit drops to 1 kN and the slew to 100 kN/s.
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap();
        for _ in 0..40 {
            env.apply([4800.0, -3000.0]);
        }
        assert_eq!(env.last_n(), [4800.0, -3000.0]);
        assert!(
            env.tighten(5000.1, 200_000.0).is_err(),
            "loosening the force"
        );
        assert!(
            env.tighten(1000.0, 200_001.0).is_err(),
            "loosening the slew"
        );
        assert!(env.tighten(0.0, 1.0).is_err() && env.tighten(1.0, f64::NAN).is_err());
        assert_eq!(env.last_n(), [4800.0, -3000.0], "a refusal changes nothing");
        env.tighten(1000.0, 100_000.0).unwrap();
        let mut prev = env.last_n();
        let mut cycles = 0;
        while prev[0] > 1000.0 || prev[1] < -1000.0 {
            let (cmd, _) = env.apply([5000.0, -5000.0]);
            for i in 0..2 {
                assert!(
                    (cmd[i] - prev[i]).abs() <= 100.0 + 1e-9,
                    "slew at {cycles}: {prev:?} → {cmd:?}"
                );
                assert!(cmd[i].abs() <= env.max_force_n() && cmd[i].abs() <= 4800.0);
            }
            prev = cmd;
            cycles += 1;
            assert!(cycles < 100, "the limit never came down");
        }
        // (4800 − 1000) / 100 N per command.
        assert_eq!(cycles, 38);
        assert_eq!(env.apply([5000.0, -5000.0]).0, [1000.0, -1000.0]);
        assert_eq!((env.max_force_n(), env.target_force_n()), (1000.0, 1000.0));
        assert!(
            env.tighten(1200.0, 100_000.0).is_err(),
            "not back up either"
        );
    }

    #[test]
    fn a_tightened_limit_above_the_commands_applies_at_once() {
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap();
        env.apply([150.0, -100.0]);
        env.tighten(2000.0, 200_000.0).unwrap();
        assert_eq!(env.max_force_n(), 2000.0);
        for _ in 0..30 {
            env.apply([9000.0, -9000.0]);
        }
        assert_eq!(env.last_n(), [2000.0, -2000.0]);
    }

    #[test]
    fn never_leaves_the_envelope_for_arbitrary_requests() {
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap();
        let mut prev = [0.0; 2];
        let mut x: u64 = 12345;
        for _ in 0..100_000 {
            // xorshift: wild requests including huge and non-finite values.
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let r = match x % 7 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => -1e12,
                _ => ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 30_000.0,
            };
            let (cmd, _) = env.apply([r, -r]);
            for i in 0..2 {
                assert!(cmd[i].abs() <= 5000.0);
                assert!((cmd[i] - prev[i]).abs() <= 200.0 + 1e-9);
            }
            prev = cmd;
        }
    }

    #[test]
    fn flags_say_what_was_limited() {
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap();
        let (cmd, f) = env.apply([150.0, 9000.0]);
        assert_eq!(cmd, [150.0, 200.0]);
        assert_eq!(f.slew_limited, [false, true]);
        assert_eq!(f.force_clipped, [false, true]);
        let (_, f) = env.apply([f64::NAN, 0.0]);
        assert_eq!(f.non_finite, [true, false]);
    }

    #[test]
    fn ramp_reaches_zero_at_the_slew_limit() {
        let mut env = CommandEnvelope::new(5000.0, 200_000.0, 1e-3).unwrap();
        for _ in 0..30 {
            env.apply([5000.0, -5000.0]);
        }
        assert_eq!(env.last_n(), [5000.0, -5000.0]);
        let mut steps = 0;
        loop {
            let (cmd, done) = env.ramp_to_zero();
            steps += 1;
            if done {
                assert_eq!(cmd, [0.0, 0.0]);
                break;
            }
        }
        // 5000 N at 200 N per cycle: 25 cycles.
        assert_eq!(steps, 25);
    }

    #[test]
    fn rejects_bad_limits() {
        assert_eq!(
            CommandEnvelope::new(5000.0, -1.0, 1e-3).unwrap_err().field,
            "max_slew_n_per_s"
        );
    }
}
