//! A physical envelope for the plant state: a run-time check that the simulated car is
//! still doing something a car can do, so a diverging integration (an unstable period, a
//! NaN from a bad input) is caught within a cycle instead of filling a log with 1e77.
//!
//! [`PhysicalEnvelope::check`] is O(1), branch-light and never allocates; it is meant to
//! run every cycle at 1 kHz.

use core::fmt;

use crate::integrator::PlantOutputs;

/// A quantity the envelope limits. The first eight are the state z in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EnvelopeQuantity {
    /// Body bounce xc, m.
    BodyDisplacement,
    /// Pitch φ, rad.
    Pitch,
    /// Front wheel displacement x1, m.
    FrontWheelDisplacement,
    /// Rear wheel displacement x2, m.
    RearWheelDisplacement,
    /// Body bounce velocity ẋc, m/s.
    BodyVelocity,
    /// Pitch rate φ̇, rad/s.
    PitchRate,
    /// Front wheel velocity ẋ1, m/s.
    FrontWheelVelocity,
    /// Rear wheel velocity ẋ2, m/s.
    RearWheelVelocity,
    /// Body (CG) vertical acceleration ẍc, m/s².
    BodyAcceleration,
}

impl EnvelopeQuantity {
    /// The state quantities in the order of the state vector.
    const STATE: [EnvelopeQuantity; 8] = [
        EnvelopeQuantity::BodyDisplacement,
        EnvelopeQuantity::Pitch,
        EnvelopeQuantity::FrontWheelDisplacement,
        EnvelopeQuantity::RearWheelDisplacement,
        EnvelopeQuantity::BodyVelocity,
        EnvelopeQuantity::PitchRate,
        EnvelopeQuantity::FrontWheelVelocity,
        EnvelopeQuantity::RearWheelVelocity,
    ];

    /// Machine name with its unit, for logs and fault records (e.g.
    /// `front_wheel_displacement_m`).
    pub fn as_str(self) -> &'static str {
        match self {
            EnvelopeQuantity::BodyDisplacement => "body_displacement_m",
            EnvelopeQuantity::Pitch => "pitch_rad",
            EnvelopeQuantity::FrontWheelDisplacement => "front_wheel_displacement_m",
            EnvelopeQuantity::RearWheelDisplacement => "rear_wheel_displacement_m",
            EnvelopeQuantity::BodyVelocity => "body_velocity_mps",
            EnvelopeQuantity::PitchRate => "pitch_rate_radps",
            EnvelopeQuantity::FrontWheelVelocity => "front_wheel_velocity_mps",
            EnvelopeQuantity::RearWheelVelocity => "rear_wheel_velocity_mps",
            EnvelopeQuantity::BodyAcceleration => "body_acceleration_mps2",
        }
    }

    /// Human-readable name with its symbol (e.g. `front wheel displacement x1`).
    pub fn describe(self) -> &'static str {
        match self {
            EnvelopeQuantity::BodyDisplacement => "body displacement xc",
            EnvelopeQuantity::Pitch => "pitch φ",
            EnvelopeQuantity::FrontWheelDisplacement => "front wheel displacement x1",
            EnvelopeQuantity::RearWheelDisplacement => "rear wheel displacement x2",
            EnvelopeQuantity::BodyVelocity => "body velocity ẋc",
            EnvelopeQuantity::PitchRate => "pitch rate φ̇",
            EnvelopeQuantity::FrontWheelVelocity => "front wheel velocity ẋ1",
            EnvelopeQuantity::RearWheelVelocity => "rear wheel velocity ẋ2",
            EnvelopeQuantity::BodyAcceleration => "body acceleration ẍc",
        }
    }

    /// Unit symbol.
    pub fn unit(self) -> &'static str {
        match self {
            EnvelopeQuantity::BodyDisplacement
            | EnvelopeQuantity::FrontWheelDisplacement
            | EnvelopeQuantity::RearWheelDisplacement => "m",
            EnvelopeQuantity::Pitch => "rad",
            EnvelopeQuantity::BodyVelocity
            | EnvelopeQuantity::FrontWheelVelocity
            | EnvelopeQuantity::RearWheelVelocity => "m/s",
            EnvelopeQuantity::PitchRate => "rad/s",
            EnvelopeQuantity::BodyAcceleration => "m/s²",
        }
    }
}

impl fmt::Display for EnvelopeQuantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.describe())
    }
}

/// Symmetric limits |q| ≤ limit on the plant state and the body acceleration.
///
/// Displacements are from static equilibrium over the road datum, as in the state vector.
/// The defaults are set an order of magnitude or more beyond anything the paper's test
/// matrix produces (100 mm × 300 mm pothole at 20/40/60 km/h, passive and both active
/// error signals; the peaks over the matrix, printed by the `envelope_paper_cases` test,
/// are: body 37 mm, wheels 109 mm, body velocity 0.37 m/s, wheel velocity 6.4 m/s, pitch
/// 0.031 rad, pitch rate 0.42 rad/s, body acceleration 15.5 m/s², all below 0.43 of
/// their limits) and at or below the point where the linear model stops describing a
/// car:
///
/// - `max_displacement_m` = 0.5 m (body and both wheels). Suspension travel of a
///   passenger car is about ±0.1 m and the Camry's static tyre deflection 26 mm; a
///   coordinate 0.5 m from equilibrium has gone through the bump stops or left the road.
///   Tabulated (CSV) roads are limited to ±0.5 m for the same reason. Note that the
///   analytic step, bump and pothole profiles accept up to 1 m: such a road can push a
///   correct simulation past this limit, which is then the right verdict on the
///   model's validity but not a divergence.
/// - `max_velocity_mps` = 15 m/s (body and wheels). The wheels set it: the pothole's
///   flank has a slope of π·0.1/0.3 = 1.05, so at 60 km/h the road under the tyre drops
///   at 17.5 m/s and drags the wheel to 6.4 m/s. 15 m/s keeps that under half the limit;
///   it is a wheel dropped from 11 m, or a 17 Hz hop of 14 cm amplitude.
/// - `max_acceleration_mps2` = 100 m/s² (≈ 10 g) on the body. Ride events stay below
///   2 g; 10 g is crash territory.
/// - `max_pitch_rad` = 0.25 rad (14°): at the Camry's 1.64 m rear lever arm that is
///   0.41 m at the axle, beyond any suspension travel.
/// - `max_pitch_rate_radps` = 5 rad/s (≈ 290 °/s).
///
/// Divergence grows by a constant factor per step, so the exact limits barely matter for
/// catching it: from a 1 cm disturbance an unstable mode crosses them within tens of
/// steps.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields, default))]
pub struct PhysicalEnvelope {
    /// Limit on |xc|, |x1| and |x2|, m.
    pub max_displacement_m: f64,
    /// Limit on |ẋc|, |ẋ1| and |ẋ2|, m/s.
    pub max_velocity_mps: f64,
    /// Limit on the body's |ẍc|, m/s².
    pub max_acceleration_mps2: f64,
    /// Limit on |φ|, rad.
    pub max_pitch_rad: f64,
    /// Limit on |φ̇|, rad/s.
    pub max_pitch_rate_radps: f64,
}

impl PhysicalEnvelope {
    /// The defaults (see the type's documentation for the reasoning).
    pub const DEFAULT: PhysicalEnvelope = PhysicalEnvelope {
        max_displacement_m: 0.5,
        max_velocity_mps: 15.0,
        max_acceleration_mps2: 100.0,
        max_pitch_rad: 0.25,
        max_pitch_rate_radps: 5.0,
    };

    /// The limit that applies to `quantity`.
    pub fn limit(&self, quantity: EnvelopeQuantity) -> f64 {
        match quantity {
            EnvelopeQuantity::BodyDisplacement
            | EnvelopeQuantity::FrontWheelDisplacement
            | EnvelopeQuantity::RearWheelDisplacement => self.max_displacement_m,
            EnvelopeQuantity::Pitch => self.max_pitch_rad,
            EnvelopeQuantity::BodyVelocity
            | EnvelopeQuantity::FrontWheelVelocity
            | EnvelopeQuantity::RearWheelVelocity => self.max_velocity_mps,
            EnvelopeQuantity::PitchRate => self.max_pitch_rate_radps,
            EnvelopeQuantity::BodyAcceleration => self.max_acceleration_mps2,
        }
    }

    /// The limits in [`Self::check`]'s order: the state z, then the body acceleration.
    #[inline]
    pub fn limits(&self) -> [f64; 9] {
        [
            self.max_displacement_m,
            self.max_pitch_rad,
            self.max_displacement_m,
            self.max_displacement_m,
            self.max_velocity_mps,
            self.max_pitch_rate_radps,
            self.max_velocity_mps,
            self.max_velocity_mps,
            self.max_acceleration_mps2,
        ]
    }

    /// Checks the state z = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2] (as in
    /// [`PlantOutputs::state`]) and the body acceleration, m/s². A non-finite value is
    /// always a violation, whatever the limit (so is any value if a limit is NaN). The
    /// first violation in state order, then the acceleration, is returned.
    #[inline]
    pub fn check(&self, state: &[f64; 8], body_acc_mps2: f64) -> Result<(), EnvelopeViolation> {
        let limits = self.limits();
        // One pass with no early exit on the common path: all inside. `<=` is false for
        // NaN, so with finite limits "all inside" also proves every value finite.
        let mut inside = body_acc_mps2.abs() <= limits[8];
        for i in 0..8 {
            inside &= state[i].abs() <= limits[i];
        }
        if inside && limits.iter().all(|l| l.is_finite()) {
            return Ok(());
        }
        for i in 0..8 {
            if !within(state[i], limits[i]) {
                return Err(EnvelopeViolation {
                    quantity: EnvelopeQuantity::STATE[i],
                    value: state[i],
                    limit: limits[i],
                });
            }
        }
        // Reached with every value inside too, when a limit is not finite.
        if within(body_acc_mps2, self.max_acceleration_mps2) {
            return Ok(());
        }
        Err(EnvelopeViolation {
            quantity: EnvelopeQuantity::BodyAcceleration,
            value: body_acc_mps2,
            limit: self.max_acceleration_mps2,
        })
    }

    /// [`Self::check`] on what [`HalfCarPlant::observe`](crate::HalfCarPlant::observe)
    /// returned.
    #[inline]
    pub fn check_outputs(&self, outputs: &PlantOutputs) -> Result<(), EnvelopeViolation> {
        self.check(&outputs.state, outputs.body_acc_mps2)
    }

    /// The largest |value| / limit over the state and body acceleration: below 1 is
    /// inside the envelope. NaN if any value or limit is NaN. For margins in tests and
    /// reports; [`Self::check`] is the run-time test.
    pub fn peak_ratio(&self, state: &[f64; 8], body_acc_mps2: f64) -> f64 {
        let mut worst = body_acc_mps2.abs() / self.max_acceleration_mps2;
        for (i, q) in EnvelopeQuantity::STATE.iter().enumerate() {
            let r = state[i].abs() / self.limit(*q);
            worst = if r.is_nan() || worst.is_nan() {
                f64::NAN
            } else {
                worst.max(r)
            };
        }
        worst
    }
}

impl Default for PhysicalEnvelope {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[inline]
fn within(value: f64, limit: f64) -> bool {
    value.is_finite() && value.abs() <= limit
}

/// A state or acceleration outside the [`PhysicalEnvelope`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvelopeViolation {
    /// Which quantity.
    pub quantity: EnvelopeQuantity,
    /// Its value (may be NaN or infinite), in the quantity's unit.
    pub value: f64,
    /// The limit on its magnitude, same unit.
    pub limit: f64,
}

impl EnvelopeViolation {
    /// The quantity's machine name ([`EnvelopeQuantity::as_str`]).
    pub fn as_str(&self) -> &'static str {
        self.quantity.as_str()
    }
}

impl fmt::Display for EnvelopeViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let unit = self.quantity.unit();
        if self.value.is_finite() {
            write!(
                f,
                "{} = {:.6e} {unit} is outside the physical envelope (|value| ≤ {} {unit})",
                self.quantity, self.value, self.limit
            )
        } else {
            write!(
                f,
                "{} is {} (not finite): the simulation has diverged (limit |value| ≤ {} {unit})",
                self.quantity, self.value, self.limit
            )
        }
    }
}

impl std::error::Error for EnvelopeViolation {}

#[cfg(test)]
mod tests {
    use super::*;

    const REST: [f64; 8] = [0.0; 8];

    /// The first violation in order, value by value: what `check`'s one-pass verdict
    /// must agree with.
    fn reference(e: &PhysicalEnvelope, z: &[f64; 8], acc: f64) -> Result<(), EnvelopeViolation> {
        for (i, q) in EnvelopeQuantity::STATE.iter().enumerate() {
            if !within(z[i], e.limit(*q)) {
                return Err(EnvelopeViolation {
                    quantity: *q,
                    value: z[i],
                    limit: e.limit(*q),
                });
            }
        }
        if within(acc, e.max_acceleration_mps2) {
            Ok(())
        } else {
            Err(EnvelopeViolation {
                quantity: EnvelopeQuantity::BodyAcceleration,
                value: acc,
                limit: e.max_acceleration_mps2,
            })
        }
    }

    /// A verdict with its values as bits (a NaN value equals itself).
    fn bits(r: Result<(), EnvelopeViolation>) -> Option<(EnvelopeQuantity, u64, u64)> {
        r.err()
            .map(|v| (v.quantity, v.value.to_bits(), v.limit.to_bits()))
    }

    /// The one-pass test gives the value-by-value verdict, and its violation, for each of
    /// the nine values at, just past and far past its limit, NaN and ±∞; and with a limit
    /// that is not finite.
    #[test]
    fn the_one_pass_check_is_the_value_by_value_verdict() {
        for e in [
            PhysicalEnvelope::DEFAULT,
            PhysicalEnvelope {
                max_velocity_mps: f64::INFINITY,
                ..PhysicalEnvelope::DEFAULT
            },
            PhysicalEnvelope {
                max_pitch_rad: f64::NAN,
                ..PhysicalEnvelope::DEFAULT
            },
        ] {
            let inside = [0.01, -0.001, 0.02, -0.03, 0.1, -0.2, 1.0, -2.0];
            assert_eq!(
                bits(e.check(&inside, 3.0)),
                bits(reference(&e, &inside, 3.0))
            );
            for i in 0..9 {
                let limit = e.limits()[i];
                for v in [
                    limit,
                    -limit,
                    limit * (1.0 + f64::EPSILON),
                    -limit * 1.5,
                    f64::NAN,
                    f64::INFINITY,
                    f64::NEG_INFINITY,
                ] {
                    let (mut z, mut acc) = (inside, 3.0);
                    if i < 8 {
                        z[i] = v;
                    } else {
                        acc = v;
                    }
                    assert_eq!(
                        bits(e.check(&z, acc)),
                        bits(reference(&e, &z, acc)),
                        "value {i} = {v}, envelope {e:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn rest_is_inside_and_each_quantity_is_named() {
        let env = PhysicalEnvelope::default();
        env.check(&REST, 0.0).unwrap();
        env.check(&REST, -9.81).unwrap();
        for (i, q) in EnvelopeQuantity::STATE.iter().enumerate() {
            let mut z = REST;
            z[i] = env.limit(*q) * 1.01;
            let v = env.check(&z, 0.0).unwrap_err();
            assert_eq!(v.quantity, *q);
            assert_eq!(v.value, z[i]);
            assert_eq!(v.limit, env.limit(*q));
            z[i] = -env.limit(*q);
            env.check(&z, 0.0).expect("the limit itself is inside");
        }
        let v = env.check(&REST, -1000.0).unwrap_err();
        assert_eq!(v.as_str(), "body_acceleration_mps2");
    }

    #[test]
    fn the_briefs_nonsense_values_are_rejected() {
        let env = PhysicalEnvelope::default();
        let mut z = REST;
        z[2] = 1.0;
        let v = env.check(&z, 0.0).unwrap_err();
        assert_eq!(v.as_str(), "front_wheel_displacement_m");
        assert!(v.to_string().contains("front wheel displacement x1"), "{v}");
        assert!(v.to_string().contains("0.5 m"), "{v}");
        let mut z = REST;
        z[7] = -20.0;
        assert_eq!(
            env.check(&z, 0.0).unwrap_err().as_str(),
            "rear_wheel_velocity_mps"
        );
        let mut z = REST;
        z[1] = 0.5;
        assert_eq!(env.check(&z, 0.0).unwrap_err().as_str(), "pitch_rad");
        assert_eq!(
            env.check(&REST, 1000.0).unwrap_err().quantity,
            EnvelopeQuantity::BodyAcceleration
        );
    }

    #[test]
    fn non_finite_values_are_always_violations() {
        let env = PhysicalEnvelope {
            max_displacement_m: f64::INFINITY,
            max_velocity_mps: f64::INFINITY,
            max_acceleration_mps2: f64::INFINITY,
            max_pitch_rad: f64::INFINITY,
            max_pitch_rate_radps: f64::INFINITY,
        };
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for i in 0..8 {
                let mut z = REST;
                z[i] = bad;
                let v = env.check(&z, 0.0).unwrap_err();
                assert_eq!(v.quantity, EnvelopeQuantity::STATE[i]);
                assert!(v.to_string().contains("not finite"), "{v}");
            }
            assert!(env.check(&REST, bad).is_err());
        }
        env.check(&[1e300; 8], 1e300).unwrap();
        let d = PhysicalEnvelope::default();
        assert!(d.check(&[8.5e77; 8], 8.5e77).is_err());
        assert!(d.peak_ratio(&REST, f64::NAN).is_nan());
    }

    #[test]
    fn nan_limit_fails_safe() {
        let env = PhysicalEnvelope {
            max_pitch_rad: f64::NAN,
            ..PhysicalEnvelope::default()
        };
        assert_eq!(env.check(&REST, 0.0).unwrap_err().as_str(), "pitch_rad");
    }
}
