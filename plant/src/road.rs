//! Road profiles: height as a function of distance travelled, and the two-wheel input.

use core::f64::consts::PI;
use core::fmt;

/// A road height profile h(s), m, over distance s, m (up positive).
#[derive(Clone, Debug, PartialEq)]
pub enum RoadProfile {
    /// Flat road.
    Flat,
    /// Haversine pothole, eq. (11): h = −(d/2)(1 − cos(2π(s − s0)/w)) for s0 ≤ s ≤ s0 + w.
    Pothole(Haversine),
    /// Haversine bump: the pothole's shape with a positive sign.
    Bump(Haversine),
    /// A step of `height_m` at `start_m` (a kerb).
    Step {
        /// Distance at which the step occurs, m.
        start_m: f64,
        /// Step height, m (negative for a step down).
        height_m: f64,
    },
    /// A sinusoid whose spatial frequency sweeps linearly with distance.
    SineSweep(SineSweep),
    /// Tabulated heights, linearly interpolated (ISO 8608 realisations and CSV files).
    Tabulated(TabulatedRoad),
}

/// Haversine-shaped event (pothole or bump).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Haversine {
    /// Distance at which the front tyre reaches the event, m.
    pub start_m: f64,
    /// Depth (pothole) or height (bump), m, > 0.
    pub depth_m: f64,
    /// Length along the road, m, > 0.
    pub width_m: f64,
}

impl Haversine {
    #[inline]
    fn shape(&self, s_m: f64) -> f64 {
        let x = s_m - self.start_m;
        if x <= 0.0 || x >= self.width_m {
            0.0
        } else {
            0.5 * self.depth_m * (1.0 - (2.0 * PI * x / self.width_m).cos())
        }
    }
}

/// Linear spatial-frequency sweep between `start_m` and `start_m + length_m`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SineSweep {
    /// Distance where the sweep starts, m.
    pub start_m: f64,
    /// Sweep length, m.
    pub length_m: f64,
    /// Amplitude, m.
    pub amplitude_m: f64,
    /// Spatial frequency at the start, cycles/m.
    pub start_cycles_per_m: f64,
    /// Spatial frequency at the end, cycles/m.
    pub end_cycles_per_m: f64,
}

impl SineSweep {
    #[inline]
    fn height(&self, s_m: f64) -> f64 {
        let x = s_m - self.start_m;
        if x <= 0.0 || x >= self.length_m {
            return 0.0;
        }
        let k = (self.end_cycles_per_m - self.start_cycles_per_m) / self.length_m;
        let phase = 2.0 * PI * (self.start_cycles_per_m * x + 0.5 * k * x * x);
        self.amplitude_m * phase.sin()
    }
}

/// Heights sampled on a uniform distance grid, linearly interpolated; zero outside.
///
/// Uniform spacing keeps a lookup O(1) and branch-light on the real-time path.
#[derive(Clone, Debug, PartialEq)]
pub struct TabulatedRoad {
    /// Distance of the first sample, m.
    pub start_m: f64,
    /// Sample spacing, m.
    pub spacing_m: f64,
    /// Heights, m.
    pub heights_m: Vec<f64>,
}

impl TabulatedRoad {
    #[inline]
    fn height(&self, s_m: f64) -> f64 {
        let x = (s_m - self.start_m) / self.spacing_m;
        if x.is_nan() || x < 0.0 || self.heights_m.len() < 2 {
            return 0.0;
        }
        let i = x as usize;
        if i + 1 >= self.heights_m.len() {
            return 0.0;
        }
        let frac = x - i as f64;
        self.heights_m[i] + frac * (self.heights_m[i + 1] - self.heights_m[i])
    }

    /// Largest |height| a CSV road may have, m.
    ///
    /// A road profile is a height about the datum the car's static equilibrium is
    /// measured from; measured ride profiles are detrended and stay within centimetres,
    /// and the pothole of the paper is 0.1 m deep. ±0.5 m is also the displacement limit
    /// of the default [`PhysicalEnvelope`](crate::PhysicalEnvelope): a road beyond it
    /// would push a correct simulation outside the envelope. A value of hundreds usually
    /// means the column is in millimetres.
    pub const CSV_MAX_ABS_HEIGHT_M: f64 = 0.5;

    /// Largest |dh/dx| between consecutive CSV rows (2.0, a 63° ramp).
    ///
    /// The tyre is a point follower, so a slope s at speed v drives the tyre spring with
    /// a road velocity s·v. The paper's pothole has flanks of slope π·depth/width =
    /// π·0.1/0.3 = 1.05 (a 45° limit would refuse it sampled finely), and a linear
    /// segment between samples of a smooth profile is never steeper than the profile
    /// itself, so 2.0 accepts it at any sampling with margin. Steeper rows are mostly
    /// spikes: a glitch, or a height jump over a millimetre of distance that would also
    /// force a huge resampled table. A kerb is the `step` profile, not a CSV.
    pub const CSV_MAX_ABS_SLOPE: f64 = 2.0;

    /// Largest |distance| in a CSV road, m (10 000 km). Keeps every difference of two
    /// distances finite.
    pub const CSV_MAX_ABS_DISTANCE_M: f64 = 1e7;

    /// Most data rows a CSV road may have (10 million, 160 MB of points before
    /// resampling). A 1 kHz run of an hour at 60 km/h covers 60 km, 600 000 rows at a
    /// 0.1 m spacing; a file with more rows than this is not a road profile.
    pub const CSV_MAX_ROWS: usize = 10_000_000;

    /// Builds a uniform table from (distance, height) points given in increasing distance,
    /// resampling at the smallest spacing in the data. Used for CSV profiles.
    ///
    /// Checks that distances are finite and increase strictly and heights are finite; the
    /// range checks of [`Self::from_csv`] are not applied here.
    pub fn from_points(points: &[(f64, f64)]) -> Result<Self, RoadError> {
        if points.len() < 2 {
            return Err(RoadError::new("road profile needs at least 2 points"));
        }
        let mut min_ds = f64::INFINITY;
        for (i, w) in points.windows(2).enumerate() {
            let ds = w[1].0 - w[0].0;
            if !(ds.is_finite() && ds > 0.0 && w[1].1.is_finite() && w[0].1.is_finite()) {
                return Err(RoadError::new(format!(
                    "road profile point {} (distance {} m): distances must increase strictly and heights be finite",
                    i + 2,
                    w[1].0
                )));
            }
            min_ds = min_ds.min(ds);
        }
        let start = points[0].0;
        let length = points[points.len() - 1].0 - start;
        let n = length / min_ds + 1.0;
        if !(n.is_finite() && n <= 50_000_000.0) {
            return Err(RoadError::new(
                "road profile too finely sampled (over 5e7 points after resampling)",
            ));
        }
        let n = (length / min_ds).round() as usize + 1;
        let mut heights = Vec::with_capacity(n);
        let mut j = 0;
        for i in 0..n {
            let s = start + i as f64 * min_ds;
            while j + 2 < points.len() && points[j + 1].0 < s {
                j += 1;
            }
            let (s0, h0) = points[j];
            let (s1, h1) = points[j + 1];
            let t = ((s - s0) / (s1 - s0)).clamp(0.0, 1.0);
            heights.push(h0 + t * (h1 - h0));
        }
        Ok(Self {
            start_m: start,
            spacing_m: min_ds,
            heights_m: heights,
        })
    }

    /// Parses a CSV of `distance_m,height_m` rows from text already read into memory. A
    /// header line (before the first data row) and `#` comments are allowed.
    ///
    /// Refused, with the line number, the column, the value and the allowed range:
    /// - a line with other than two columns (three or more is never silently accepted);
    /// - a field that is not a number, or is not finite;
    /// - |distance| > [`Self::CSV_MAX_ABS_DISTANCE_M`], or distances that do not
    ///   increase strictly;
    /// - |height| > [`Self::CSV_MAX_ABS_HEIGHT_M`];
    /// - |dh/dx| between consecutive rows > [`Self::CSV_MAX_ABS_SLOPE`];
    /// - more than [`Self::CSV_MAX_ROWS`] data rows (checked while reading, so an absurd
    ///   file costs no more than that many points of memory);
    /// - fewer than 2 rows, or a table over 5e7 samples after resampling
    ///   ([`Self::from_points`]).
    ///
    /// Never panics, whatever the input; on success every height and slope is in range.
    pub fn from_csv(text: &str) -> Result<Self, RoadError> {
        Self::from_csv_with_max_rows(text, Self::CSV_MAX_ROWS)
    }

    fn from_csv_with_max_rows(text: &str, max_rows: usize) -> Result<Self, RoadError> {
        const NAMES: [&str; 2] = ["distance_m", "height_m"];
        let err = |line: usize, col: usize, what: String| {
            RoadError::new(format!(
                "road CSV line {line}, column {} ({}): {what}",
                col + 1,
                NAMES[col]
            ))
        };
        let mut pts: Vec<(f64, f64)> = Vec::new();
        // (line number, distance, height) of the previous data row.
        let mut prev: Option<(usize, f64, f64)> = None;
        let mut header_seen = false;
        for (lineno, line) in text.lines().enumerate() {
            let lineno = lineno + 1;
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let columns = line.split(',').count();
            if columns > 2 {
                return Err(RoadError::new(format!(
                    "road CSV line {lineno}: found {columns} columns, expected 2 \
                     (`distance_m,height_m`); extra columns are not allowed"
                )));
            }
            let mut cols = line.split(',').map(str::trim);
            let (a, b) = (cols.next().unwrap_or(""), cols.next().unwrap_or(""));
            let (s, h) = match (a.parse::<f64>(), b.parse::<f64>()) {
                (Ok(s), Ok(h)) => (s, h),
                // One header line is allowed before the first data row.
                _ if pts.is_empty() && !header_seen => {
                    header_seen = true;
                    continue;
                }
                _ => {
                    return Err(RoadError::new(format!(
                        "road CSV line {lineno}: expected `distance_m,height_m` as two numbers, got `{}`",
                        line.chars().take(80).collect::<String>()
                    )))
                }
            };
            for (col, v) in [(0, s), (1, h)] {
                if !v.is_finite() {
                    return Err(err(lineno, col, format!("{v} is not a finite number")));
                }
            }
            let dmax = Self::CSV_MAX_ABS_DISTANCE_M;
            if s.abs() > dmax {
                return Err(err(
                    lineno,
                    0,
                    format!(
                        "{} is outside the allowed range -{dmax:e} to {dmax:e} m",
                        num(s)
                    ),
                ));
            }
            if let Some((pline, ps, _)) = prev {
                let ds = s - ps;
                if ds <= 0.0 {
                    return Err(err(
                        lineno,
                        0,
                        format!(
                            "{} m after {} m on line {pline}: distances must increase strictly",
                            num(s),
                            num(ps)
                        ),
                    ));
                }
            }
            let hmax = Self::CSV_MAX_ABS_HEIGHT_M;
            if h.abs() > hmax {
                return Err(err(
                    lineno,
                    1,
                    format!(
                        "{} is outside the allowed range -{hmax} to {hmax} m",
                        num(h)
                    ),
                ));
            }
            if let Some((pline, ps, ph)) = prev {
                let slope = (h - ph) / (s - ps);
                let smax = Self::CSV_MAX_ABS_SLOPE;
                // Finite over positive: never NaN, infinite for a tiny step.
                if slope.abs() > smax {
                    return Err(err(
                        lineno,
                        1,
                        format!(
                            "slope dh/dx = {} from line {pline} ({} m at {} m to {} m at {} m) \
                             is outside the allowed range -{smax} to {smax}",
                            short(slope),
                            num(ph),
                            num(ps),
                            num(h),
                            num(s)
                        ),
                    ));
                }
            }
            if pts.len() >= max_rows {
                return Err(RoadError::new(format!(
                    "road CSV line {lineno}: more than {max_rows} data rows; not a road profile"
                )));
            }
            pts.push((s, h));
            prev = Some((lineno, s, h));
        }
        Self::from_points(&pts)
    }
}

/// Is `x` printed readably in plain decimal notation?
fn plain_range(x: f64) -> bool {
    x == 0.0 || (1e-4..1e9).contains(&x.abs())
}

/// `x` exactly (shortest round-trip form), in exponent notation if very large or small.
fn num(x: f64) -> String {
    if plain_range(x) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// `x` with at most 4 decimals, trailing zeros dropped (for messages).
fn short(x: f64) -> String {
    if !plain_range(x) {
        return format!("{x:.4e}");
    }
    let s = format!("{x:.4}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// ISO 8608 road roughness class.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "schemars", derive(schemars::JsonSchema))]
pub enum Iso8608Class {
    /// Gd(n0) = 16e-6 m³.
    A,
    /// 64e-6 m³.
    B,
    /// 256e-6 m³.
    C,
    /// 1024e-6 m³.
    D,
    /// 4096e-6 m³.
    E,
    /// 16384e-6 m³.
    F,
    /// 65536e-6 m³.
    G,
    /// 262144e-6 m³.
    H,
}

impl Iso8608Class {
    /// Geometric-mean displacement PSD at n0 = 0.1 cycles/m, m³: 16e-6 · 4^k.
    pub fn gd_n0_m3(self) -> f64 {
        16e-6 * 4f64.powi(self as i32)
    }
}

/// Parameters of an ISO 8608 random road realisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Iso8608Spec {
    /// Roughness class.
    pub class: Iso8608Class,
    /// Seed: the same seed gives the same road.
    pub seed: u64,
    /// Length of road generated, m.
    pub length_m: f64,
    /// Sample spacing, m.
    pub spacing_m: f64,
    /// Distance where the rough section starts, m.
    pub start_m: f64,
}

impl Iso8608Spec {
    /// Generates the road as a sum of cosines (Gd(n) = Gd(n0)(n/n0)^−w, w = 2, n0 = 0.1
    /// cycles/m) over 0.011–2.83 cycles/m, the band ISO 8608 tabulates, with seeded phases.
    pub fn generate(&self) -> Result<TabulatedRoad, RoadError> {
        if !(self.length_m > 0.0 && self.spacing_m > 0.0 && self.length_m / self.spacing_m <= 5e7) {
            return Err(RoadError::new(
                "iso8608: length_m and spacing_m must be > 0 (and at most 5e7 samples)",
            ));
        }
        const N0: f64 = 0.1;
        const WAVINESS: f64 = 2.0;
        const N_MIN: f64 = 0.011;
        const N_MAX: f64 = 2.83;
        const BANDS: usize = 400;
        let gd0 = self.class.gd_n0_m3();
        let dn = (N_MAX - N_MIN) / BANDS as f64;
        let mut rng = SplitMix64(self.seed);
        let comps: Vec<(f64, f64, f64)> = (0..BANDS)
            .map(|i| {
                let n = N_MIN + (i as f64 + 0.5) * dn;
                let gd = gd0 * (n / N0).powf(-WAVINESS);
                let amp = (2.0 * gd * dn).sqrt();
                (2.0 * PI * n, amp, 2.0 * PI * rng.next_f64())
            })
            .collect();
        let samples = (self.length_m / self.spacing_m) as usize + 1;
        let heights = (0..samples)
            .map(|i| {
                let s = i as f64 * self.spacing_m;
                comps
                    .iter()
                    .map(|(k, a, ph)| a * (k * s + ph).cos())
                    .sum::<f64>()
            })
            .collect();
        Ok(TabulatedRoad {
            start_m: self.start_m,
            spacing_m: self.spacing_m,
            heights_m: heights,
        })
    }
}

/// Small deterministic PRNG so a seed reproduces a road on every platform.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl RoadProfile {
    /// Road height at distance `s_m`, m.
    #[inline]
    pub fn height_m(&self, s_m: f64) -> f64 {
        match self {
            RoadProfile::Flat => 0.0,
            RoadProfile::Pothole(h) => -h.shape(s_m),
            RoadProfile::Bump(h) => h.shape(s_m),
            RoadProfile::Step { start_m, height_m } => {
                if s_m >= *start_m {
                    *height_m
                } else {
                    0.0
                }
            }
            RoadProfile::SineSweep(sw) => sw.height(s_m),
            RoadProfile::Tabulated(t) => t.height(s_m),
        }
    }
}

/// The road as the two tyres see it at constant speed: the rear tyre runs the same
/// profile `wheelbase_m` behind the front, so it lags by τ = wheelbase / v (eq. 12).
#[derive(Clone, Debug, PartialEq)]
pub struct RoadInput {
    /// The profile.
    pub profile: RoadProfile,
    /// Forward speed v, m/s.
    pub speed_mps: f64,
    /// Front-to-rear contact distance, m.
    pub wheelbase_m: f64,
}

impl RoadInput {
    /// Builds the input; speed must be > 0 and finite, wheelbase > 0.
    pub fn new(profile: RoadProfile, speed_mps: f64, wheelbase_m: f64) -> Result<Self, RoadError> {
        if !(speed_mps.is_finite() && speed_mps > 0.0) {
            return Err(RoadError::new(format!(
                "speed must be a finite number > 0 m/s, got {speed_mps}"
            )));
        }
        if !(wheelbase_m.is_finite() && wheelbase_m > 0.0) {
            return Err(RoadError::new(format!(
                "wheelbase must be > 0 m, got {wheelbase_m}"
            )));
        }
        Ok(Self {
            profile,
            speed_mps,
            wheelbase_m,
        })
    }

    /// Rear-wheel delay τ = wheelbase / v, s.
    pub fn rear_delay_s(&self) -> f64 {
        self.wheelbase_m / self.speed_mps
    }

    /// Road heights [y1, y2] under the front and rear tyres at time `t_s`, m.
    #[inline]
    pub fn heights_m(&self, t_s: f64) -> [f64; 2] {
        let s_front = self.speed_mps * t_s;
        [
            self.profile.height_m(s_front),
            self.profile.height_m(s_front - self.wheelbase_m),
        ]
    }
}

/// An invalid road definition.
#[derive(Clone, Debug, PartialEq)]
pub struct RoadError(pub String);

impl RoadError {
    fn new(msg: impl Into<String>) -> Self {
        Self(msg.into())
    }
}

impl fmt::Display for RoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for RoadError {}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_pothole(v: f64) -> RoadInput {
        RoadInput::new(
            RoadProfile::Pothole(Haversine {
                start_m: 2.1 * v,
                depth_m: 0.1,
                width_m: 0.3,
            }),
            v,
            2.776,
        )
        .unwrap()
    }

    #[test]
    fn pothole_is_negative_with_full_depth_at_its_centre() {
        let v = 40.0 / 3.6;
        let r = paper_pothole(v);
        let t_mid = 2.1 + 0.15 / v;
        let [y1, y2] = r.heights_m(t_mid);
        assert!((y1 + 0.1).abs() < 1e-12, "y1 = {y1}");
        assert_eq!(y2, 0.0);
        assert_eq!(r.heights_m(2.0), [0.0, 0.0]);
    }

    #[test]
    fn rear_follows_front_after_tau() {
        let v = 20.0 / 3.6;
        let r = paper_pothole(v);
        let tau = r.rear_delay_s();
        assert!(
            (tau - 0.4997).abs() < 1e-3,
            "Table 6 gives 0.500 s at 20 km/h, got {tau}"
        );
        for k in 0..200 {
            let t = 2.1 + k as f64 * 0.0005;
            let front = r.heights_m(t)[0];
            let rear = r.heights_m(t + tau)[1];
            assert!((front - rear).abs() < 1e-12);
        }
    }

    #[test]
    fn iso8608_is_seeded_and_has_the_class_variance() {
        let spec = Iso8608Spec {
            class: Iso8608Class::C,
            seed: 7,
            length_m: 2000.0,
            spacing_m: 0.05,
            start_m: 0.0,
        };
        let a = spec.generate().unwrap();
        let b = spec.generate().unwrap();
        assert_eq!(a, b);
        let c = Iso8608Spec { seed: 8, ..spec }.generate().unwrap();
        assert_ne!(a, c);
        // Variance = ∫Gd(n)dn = Gd(n0)·n0²·(1/n_min − 1/n_max) for w = 2.
        let expected_var = Iso8608Class::C.gd_n0_m3() * 0.01 * (1.0 / 0.011 - 1.0 / 2.83);
        let n = a.heights_m.len() as f64;
        let mean = a.heights_m.iter().sum::<f64>() / n;
        let var = a.heights_m.iter().map(|h| (h - mean).powi(2)).sum::<f64>() / n;
        assert!(
            (var / expected_var - 1.0).abs() < 0.25,
            "var {var} vs {expected_var}"
        );
        // Each class step multiplies Gd(n0) by 4.
        assert_eq!(Iso8608Class::A.gd_n0_m3(), 16e-6);
        assert!((Iso8608Class::H.gd_n0_m3() - 262144e-6).abs() < 1e-12);
    }

    #[test]
    fn csv_profile_interpolates_and_rejects_bad_rows() {
        let t = TabulatedRoad::from_csv("distance_m,height_m\n0,0\n1,0.1\n2,0\n").unwrap();
        assert!((t.height(0.5) - 0.05).abs() < 1e-12);
        assert!((t.height(1.5) - 0.05).abs() < 1e-12);
        assert_eq!(t.height(3.0), 0.0);
        let e = TabulatedRoad::from_csv("0,0\n1,abc\n").unwrap_err();
        assert!(e.0.contains("line 2"), "{e}");
        let e = TabulatedRoad::from_csv("0,0\n0,1\n").unwrap_err();
        assert!(e.0.contains("increase"), "{e}");
    }

    fn csv_err(text: &str) -> String {
        TabulatedRoad::from_csv(text).unwrap_err().0
    }

    #[test]
    fn csv_heights_outside_half_a_metre_are_refused_with_line_and_column() {
        TabulatedRoad::from_csv("0,0\n1,0.5\n2,-0.5\n3,0\n")
            .expect("the limits themselves are allowed");
        let e = csv_err("distance_m,height_m\n0,0\n1,0.2\n2,-0.7\n");
        assert!(e.contains("line 4, column 2 (height_m)"), "{e}");
        assert!(e.contains("-0.7"), "{e}");
        assert!(e.contains("-0.5 to 0.5 m"), "{e}");
        // Millimetres in a metres column.
        let e = csv_err("0,0\n100,-100\n");
        assert!(e.contains("line 2, column 2"), "{e}");
    }

    #[test]
    fn csv_slopes_steeper_than_two_are_refused() {
        // The paper's pothole sampled finely passes (max slope 1.05).
        let pts: String = (0..=300)
            .map(|i| {
                let s = i as f64 * 1e-3;
                let h = -0.05 * (1.0 - (2.0 * PI * s / 0.3).cos());
                format!("{s},{h}\n")
            })
            .collect();
        TabulatedRoad::from_csv(&pts).unwrap();
        TabulatedRoad::from_csv("0,0\n0.1,0.2\n0.2,0\n").expect("slope exactly 2");
        let e = csv_err("# kerb\n0,0\n1,0\n1.01,0.1\n");
        assert!(e.contains("line 4, column 2 (height_m)"), "{e}");
        assert!(e.contains("slope dh/dx = 10"), "{e}");
        assert!(e.contains("from line 3"), "{e}");
        assert!(e.contains("-2 to 2"), "{e}");
        let e = csv_err("0,0.1\n0.01,-0.1\n");
        assert!(e.contains("slope dh/dx = -20"), "{e}");
    }

    #[test]
    fn bundled_speed_bump_csv_passes_the_range_checks() {
        let t = TabulatedRoad::from_csv(include_str!("../../bench-configs/roads/speed-bump.csv"))
            .unwrap();
        assert!((t.height(22.0) - 0.075).abs() < 1e-12);
    }

    #[test]
    fn csv_with_three_or_more_columns_is_refused() {
        let e = csv_err("0,0,1\n1,0,1\n");
        assert!(e.contains("line 1: found 3 columns, expected 2"), "{e}");
        let e = csv_err("distance_m,height_m\n0,0\n1,0,\n");
        assert!(e.contains("line 3: found 3 columns"), "{e}");
        let e = csv_err("distance_m,height_m,comment\n0,0,a\n");
        assert!(e.contains("line 1: found 3 columns"), "{e}");
        let e = csv_err("0,0\n1,0\n2,0,0,0\n");
        assert!(e.contains("line 3: found 4 columns"), "{e}");
    }

    #[test]
    fn csv_non_finite_and_far_distances_are_refused() {
        let e = csv_err("0,0\n1,NaN\n");
        assert!(
            e.contains("line 2, column 2 (height_m): NaN is not a finite number"),
            "{e}"
        );
        let e = csv_err("0,0\ninf,0\n");
        assert!(
            e.contains("line 2, column 1 (distance_m): inf is not a finite number"),
            "{e}"
        );
        let e = csv_err("0,0\n1e400,0\n");
        assert!(e.contains("column 1"), "{e}");
        let e = csv_err("0,0\n2e7,0\n");
        assert!(
            e.contains("line 2, column 1 (distance_m): 20000000 is outside"),
            "{e}"
        );
        let e = csv_err("0,0\n2,0\n1,0\n");
        assert!(
            e.contains("line 3, column 1 (distance_m): 1 m after 2 m on line 2"),
            "{e}"
        );
        assert!(e.contains("increase strictly"), "{e}");
    }

    #[test]
    fn csv_row_limit_and_degenerate_inputs() {
        assert_eq!(TabulatedRoad::CSV_MAX_ROWS, 10_000_000);
        // The same code path with a small limit (10 million rows would take 250 MB here).
        let text = "# comment\n0,0\n1,0\n2,0\n3,0\n";
        TabulatedRoad::from_csv_with_max_rows(text, 4).unwrap();
        let e = TabulatedRoad::from_csv_with_max_rows(&format!("{text}4,0\n"), 4)
            .unwrap_err()
            .0;
        assert!(e.contains("line 6: more than 4 data rows"), "{e}");
        assert!(csv_err("").contains("at least 2 points"));
        assert!(csv_err("header\n").contains("at least 2 points"));
        assert!(csv_err("0,0\n").contains("at least 2 points"));
        let e = csv_err("0,0\n1e-7,0\n1000,0\n");
        assert!(e.contains("too finely sampled"), "{e}");
        // CRLF line endings and blank lines are fine.
        TabulatedRoad::from_csv("distance_m,height_m\r\n0,0\r\n\r\n1,0.01\r\n").unwrap();
    }

    #[test]
    fn bump_step_and_sweep() {
        let bump = RoadProfile::Bump(Haversine {
            start_m: 1.0,
            depth_m: 0.05,
            width_m: 0.5,
        });
        assert!((bump.height_m(1.25) - 0.05).abs() < 1e-12);
        let step = RoadProfile::Step {
            start_m: 1.0,
            height_m: 0.02,
        };
        assert_eq!(step.height_m(0.99), 0.0);
        assert_eq!(step.height_m(1.0), 0.02);
        let sweep = RoadProfile::SineSweep(SineSweep {
            start_m: 0.0,
            length_m: 10.0,
            amplitude_m: 0.01,
            start_cycles_per_m: 0.1,
            end_cycles_per_m: 1.0,
        });
        let peak = (0..10_000)
            .map(|i| sweep.height_m(i as f64 * 1e-3))
            .fold(0.0f64, |a, h| a.max(h.abs()));
        assert!((peak - 0.01).abs() < 1e-4);
    }
}
