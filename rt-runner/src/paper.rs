//! Figures printed in the reference paper, for side-by-side reports. These are only ever
//! displayed next to our results; nothing in the model reads them.

/// Table 10 row: (speed km/h, RMS passive, RMS active, peak passive, peak active), m/s².
pub const TABLE_10: [(f64, f64, f64, f64, f64); 3] = [
    (20.0, 0.9528, 0.7529, 12.20, 9.14),
    (40.0, 0.6759, 0.5612, 10.81, 9.18),
    (60.0, 0.5055, 0.4152, 8.98, 7.92),
];

/// Table 5: (mode, Hz, rad/s, description).
pub const TABLE_5: [(u8, f64, f64, &str); 4] = [
    (1, 1.69, 10.6, "primary body bounce"),
    (2, 3.33, 20.9, "primary body pitch"),
    (3, 17.11, 107.5, "front wheel hop"),
    (4, 17.48, 109.8, "rear wheel hop"),
];

/// Table 10 row for a speed, if the paper has one.
pub fn table_10(speed_kmh: f64) -> Option<(f64, f64, f64, f64)> {
    TABLE_10
        .iter()
        .find(|r| (r.0 - speed_kmh).abs() < 1e-9)
        .map(|r| (r.1, r.2, r.3, r.4))
}

/// A Table 11 row: (metric, unit, passive lo–hi, active lo–hi, improvement as printed).
/// `None`: the paper gives "N/A".
pub type Table11Row = (
    &'static str,
    &'static str,
    Option<(f64, f64)>,
    (f64, f64),
    &'static str,
);

/// Table 11, the summary ranges over 20–60 km/h.
pub const TABLE_11: [Table11Row; 5] = [
    (
        "RMS body acceleration",
        "m/s²",
        Some((1.81, 2.05)),
        (1.43, 1.62),
        "17 – 21%",
    ),
    (
        "Peak body displacement",
        "m",
        Some((0.08, 0.12)),
        (0.05, 0.08),
        "20 – 40%",
    ),
    (
        "RMS pitch angle",
        "rad",
        Some((0.045, 0.062)),
        (0.021, 0.035),
        "35.5 – 54.3%",
    ),
    ("Settling time", "s", Some((3.2, 4.5)), (1.6, 2.2), "≈ 50%"),
    (
        "Actuator utilisation (peak force)",
        "N",
        None,
        (3600.0, 4800.0),
        "Avg. 72% of limit",
    ),
];
