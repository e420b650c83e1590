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
