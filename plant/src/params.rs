//! Vehicle parameters (Table 4 of the reference paper) and their validation.

use core::fmt;

/// Half-car vehicle parameters. Defaults are the paper's 2009 Toyota Camry (Table 4).
///
/// The paper states the wheelbase as 2.776 m (used for the rear-wheel delay τ, Table 6)
/// while its CG distances sum to L1 + L2 = 2.78 m. The two are kept apart on purpose:
/// `cg_to_front_axle_m`/`cg_to_rear_axle_m` set the pitch lever arms of the equations of
/// motion, `wheelbase_m` sets only how far behind the front tyre the rear tyre meets the
/// same road. The default wheelbase is the published 2.776 m because that is what the
/// paper's τ column was computed from; set it to L1 + L2 for a geometrically closed car.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(deny_unknown_fields))]
pub struct VehicleParams {
    /// Half-vehicle sprung (body) mass m, kg.
    pub sprung_mass_kg: f64,
    /// Body pitch moment of inertia Iy, kg·m².
    pub pitch_inertia_kgm2: f64,
    /// Front unsprung mass m1, kg.
    pub front_unsprung_mass_kg: f64,
    /// Rear unsprung mass m2, kg.
    pub rear_unsprung_mass_kg: f64,
    /// Centre of mass to front axle L1, m.
    pub cg_to_front_axle_m: f64,
    /// Centre of mass to rear axle L2, m.
    pub cg_to_rear_axle_m: f64,
    /// Front suspension stiffness k1, N/m.
    pub front_spring_n_per_m: f64,
    /// Rear suspension stiffness k2, N/m.
    pub rear_spring_n_per_m: f64,
    /// Front tyre vertical stiffness kt1, N/m.
    pub front_tyre_n_per_m: f64,
    /// Rear tyre vertical stiffness kt2, N/m.
    pub rear_tyre_n_per_m: f64,
    /// Front damping coefficient c1, N·s/m.
    pub front_damper_ns_per_m: f64,
    /// Rear damping coefficient c2, N·s/m.
    pub rear_damper_ns_per_m: f64,
    /// Distance between the tyre contact points used for the rear road delay, m.
    pub wheelbase_m: f64,
}

impl VehicleParams {
    /// The paper's 2009 Toyota Camry half-car (Table 4), wheelbase 2.776 m.
    pub const CAMRY_2009: VehicleParams = VehicleParams {
        sprung_mass_kg: 740.0,
        pitch_inertia_kgm2: 1100.0,
        front_unsprung_mass_kg: 19.2,
        rear_unsprung_mass_kg: 19.95,
        cg_to_front_axle_m: 1.14,
        cg_to_rear_axle_m: 1.64,
        front_spring_n_per_m: 56044.0,
        rear_spring_n_per_m: 54804.0,
        front_tyre_n_per_m: 173776.0,
        rear_tyre_n_per_m: 174112.0,
        front_damper_ns_per_m: 1147.0,
        rear_damper_ns_per_m: 1127.0,
        wheelbase_m: 2.776,
    };

    /// L1 + L2: the wheelbase implied by the CG distances, m.
    pub fn geometric_wheelbase_m(&self) -> f64 {
        self.cg_to_front_axle_m + self.cg_to_rear_axle_m
    }

    /// Static load carried by each tyre `[front, rear]`, N (g = 9.81 m/s²).
    ///
    /// The body weight splits by the lever rule; each unsprung mass adds its own weight.
    pub fn static_tyre_load_n(&self) -> [f64; 2] {
        const G: f64 = 9.81;
        let l = self.geometric_wheelbase_m();
        let body = self.sprung_mass_kg * G;
        [
            body * self.cg_to_rear_axle_m / l + self.front_unsprung_mass_kg * G,
            body * self.cg_to_front_axle_m / l + self.rear_unsprung_mass_kg * G,
        ]
    }

    /// Checks every value: masses, inertia, lengths and stiffnesses finite and > 0,
    /// damping finite and ≥ 0.
    pub fn validate(&self) -> Result<(), ParamError> {
        let positive = [
            ("sprung_mass_kg", self.sprung_mass_kg),
            ("pitch_inertia_kgm2", self.pitch_inertia_kgm2),
            ("front_unsprung_mass_kg", self.front_unsprung_mass_kg),
            ("rear_unsprung_mass_kg", self.rear_unsprung_mass_kg),
            ("cg_to_front_axle_m", self.cg_to_front_axle_m),
            ("cg_to_rear_axle_m", self.cg_to_rear_axle_m),
            ("front_spring_n_per_m", self.front_spring_n_per_m),
            ("rear_spring_n_per_m", self.rear_spring_n_per_m),
            ("front_tyre_n_per_m", self.front_tyre_n_per_m),
            ("rear_tyre_n_per_m", self.rear_tyre_n_per_m),
            ("wheelbase_m", self.wheelbase_m),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamError {
                    field,
                    value,
                    expected: "a finite number > 0",
                });
            }
        }
        for (field, value) in [
            ("front_damper_ns_per_m", self.front_damper_ns_per_m),
            ("rear_damper_ns_per_m", self.rear_damper_ns_per_m),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamError {
                    field,
                    value,
                    expected: "a finite number >= 0",
                });
            }
        }
        Ok(())
    }
}

impl Default for VehicleParams {
    fn default() -> Self {
        Self::CAMRY_2009
    }
}

/// A vehicle parameter outside its allowed range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamError {
    /// The parameter's field name (as spelled in config files).
    pub field: &'static str,
    /// The rejected value.
    pub value: f64,
    /// What was expected.
    pub expected: &'static str,
}

impl fmt::Display for ParamError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "vehicle parameter `{}` = {} is invalid: expected {}",
            self.field, self.value, self.expected
        )
    }
}

impl std::error::Error for ParamError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camry_defaults_are_valid_and_match_table_4() {
        let p = VehicleParams::default();
        p.validate().unwrap();
        assert_eq!(p.sprung_mass_kg, 740.0);
        assert_eq!(p.front_spring_n_per_m, 56044.0);
        assert!((p.geometric_wheelbase_m() - 2.78).abs() < 1e-12);
        assert_eq!(p.wheelbase_m, 2.776);
    }

    #[test]
    fn rejects_nonpositive_and_nonfinite_values() {
        let mut p = VehicleParams::default();
        p.rear_unsprung_mass_kg = 0.0;
        let e = p.validate().unwrap_err();
        assert_eq!(e.field, "rear_unsprung_mass_kg");
        assert!(e.to_string().contains("> 0"));

        let mut p = VehicleParams::default();
        p.front_tyre_n_per_m = f64::NAN;
        assert_eq!(p.validate().unwrap_err().field, "front_tyre_n_per_m");

        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = -1.0;
        assert_eq!(p.validate().unwrap_err().field, "front_damper_ns_per_m");

        let mut p = VehicleParams::default();
        p.front_damper_ns_per_m = 0.0;
        p.validate().expect("zero damping is allowed");
    }

    #[test]
    fn static_loads_sum_to_total_weight() {
        let p = VehicleParams::default();
        let [f, r] = p.static_tyre_load_n();
        let total = (p.sprung_mass_kg + p.front_unsprung_mass_kg + p.rear_unsprung_mass_kg) * 9.81;
        assert!((f + r - total).abs() < 1e-9);
        // CG nearer the front axle: the front carries more.
        assert!(f > r);
    }
}
