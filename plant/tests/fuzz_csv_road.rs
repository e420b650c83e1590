//! Property test of the CSV road loader: on any input `TabulatedRoad::from_csv` returns,
//! without panicking, either an error with a short message or a table whose values are
//! finite and inside the documented ranges.
//!
//! Inputs are random byte strings, random strings over CSV-ish characters, and
//! near-valid CSV files with one or more mutations. The number of cases is 100 000, or
//! `FUZZ_EXECS` if set; `FUZZ_SEED` changes the seed. For a long run use release:
//! `FUZZ_EXECS=10000000 cargo test -p plant --release --test fuzz_csv_road -- --nocapture`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::Instant;

use plant::TabulatedRoad;

/// SplitMix64: small, seeded, reproducible.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
    fn pick<T: Copy>(&mut self, items: &[T]) -> T {
        items[self.below(items.len())]
    }
}

fn random_bytes(rng: &mut Rng) -> String {
    let len = rng.below(96);
    let bytes: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

fn random_csvish(rng: &mut Rng) -> String {
    const ALPHABET: &[u8] =
        b"0123456789012345678901234567890123456789.,,,,--+eE \t\n\n\n\n\r#infaNIy";
    let len = rng.below(120);
    (0..len)
        .map(|_| rng.pick(ALPHABET) as char)
        .collect::<String>()
}

const GARBAGE: &[&str] = &[
    "",
    "abc",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "infinity",
    "1e400",
    "-1e400",
    "1e-400",
    "0x10",
    "+.5",
    "1_000",
    ".",
    "-",
    "e5",
    "1e",
    "--1",
    "0.5.5",
    " ",
    "\u{feff}0",
    "١",
    "1,5",
];

/// A plausible road file, then mutated.
fn near_valid(rng: &mut Rng) -> String {
    let rows = if rng.chance(0.9) {
        2 + rng.below(22)
    } else {
        rng.below(2)
    };
    let flat = rng.chance(0.2);
    let mut s = rng.unit() * 20.0 - 10.0;
    let mut h = 0.0f64;
    let mut lines: Vec<String> = Vec::new();
    for _ in 0..rows {
        let ds = if rng.chance(0.05) {
            // Wild spacings: too fine to resample, a long gap, or beyond the distance range.
            rng.pick(&[1e-9, 1e-3, 60.0, 2e7, 0.0, -1.0])
        } else {
            rng.pick(&[0.05, 0.1, 0.25, 0.5, 1.0]) * (1.0 + rng.unit())
        };
        s += ds;
        if !flat {
            // Mostly within the slope limit, sometimes steeper, sometimes out of range.
            let max_dh = ds.abs() * rng.pick(&[0.2, 0.5, 1.0, 1.9, 4.0]);
            h += (rng.unit() * 2.0 - 1.0) * max_dh;
            h = if rng.chance(0.02) {
                rng.pick(&[0.5, -0.5, 0.6, -100.0])
            } else {
                h.clamp(-0.45, 0.45)
            };
        }
        let sep = rng.pick(&[",", ",", ",", ", ", " ,", "\t,\t"]);
        lines.push(format!("{s}{sep}{h}"));
    }
    // Mutations.
    let mutations = if rng.chance(0.5) { 0 } else { 1 + rng.below(3) };
    for _ in 0..mutations {
        if lines.is_empty() {
            break;
        }
        let i = rng.below(lines.len());
        match rng.below(9) {
            0 => lines[i].push_str(rng.pick(&[",0", ",", ",x", ",1,2"])),
            1 => {
                let j = rng.below(lines.len());
                lines.swap(i, j);
            }
            2 => {
                let l = lines[i].clone();
                lines.insert(i, l);
            }
            3 => {
                let g = rng.pick(GARBAGE);
                let parts: Vec<&str> = lines[i].split(',').collect();
                lines[i] = if rng.chance(0.5) {
                    format!("{g},{}", parts.get(1).unwrap_or(&""))
                } else {
                    format!("{},{g}", parts[0])
                };
            }
            4 => lines.insert(i, rng.pick(&["# comment", "", "   ", "#,,,"]).to_string()),
            5 => lines[i] = lines[i].replace(',', ""),
            6 => lines.truncate(i),
            7 => lines.insert(i, "distance_m,height_m".to_string()),
            _ => lines[i] = format!("  {}  ", lines[i]),
        }
    }
    let mut text = String::new();
    match rng.below(4) {
        0 => text.push_str("distance_m,height_m\n"),
        1 => text.push_str(rng.pick(&["s,h,extra\n", "\u{feff}distance_m,height_m\n", "x\n"])),
        _ => {}
    }
    let eol = if rng.chance(0.2) { "\r\n" } else { "\n" };
    for l in &lines {
        text.push_str(l);
        text.push_str(eol);
    }
    if rng.chance(0.1) {
        text.pop();
    }
    text
}

/// The property: Ok values are finite and in range, Err messages are short.
fn check(text: &str) -> Result<bool, String> {
    let result = catch_unwind(AssertUnwindSafe(|| TabulatedRoad::from_csv(text)))
        .map_err(|_| "panicked".to_string())?;
    match result {
        Err(e) => {
            if e.0.is_empty() || e.0.len() > 512 {
                return Err(format!("error message of {} bytes: {}", e.0.len(), e.0));
            }
            Ok(false)
        }
        Ok(t) => {
            let hmax = TabulatedRoad::CSV_MAX_ABS_HEIGHT_M;
            let smax = TabulatedRoad::CSV_MAX_ABS_SLOPE;
            if !(t.start_m.is_finite() && t.start_m.abs() <= TabulatedRoad::CSV_MAX_ABS_DISTANCE_M)
            {
                return Err(format!("start_m {}", t.start_m));
            }
            if !(t.spacing_m.is_finite() && t.spacing_m > 0.0) {
                return Err(format!("spacing_m {}", t.spacing_m));
            }
            if t.heights_m.len() < 2 || t.heights_m.len() > 50_000_000 {
                return Err(format!("{} samples", t.heights_m.len()));
            }
            for (i, h) in t.heights_m.iter().enumerate() {
                if !(h.is_finite() && h.abs() <= hmax * (1.0 + 1e-12)) {
                    return Err(format!("height[{i}] = {h}"));
                }
            }
            for (i, w) in t.heights_m.windows(2).enumerate() {
                let dh = (w[1] - w[0]).abs();
                if dh > smax * t.spacing_m * (1.0 + 1e-9) + 1e-15 {
                    return Err(format!(
                        "slope {} between samples {i} and {}",
                        dh / t.spacing_m,
                        i + 1
                    ));
                }
            }
            Ok(true)
        }
    }
}

#[test]
fn csv_loader_never_panics_and_accepts_only_in_range_roads() {
    let execs: u64 = std::env::var("FUZZ_EXECS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100_000);
    let seed: u64 = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0x5EED_CAFE);
    // Silence the default hook so a caught panic is reported once, with its input.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let start = Instant::now();
    let mut rng = Rng(seed);
    let mut accepted = 0u64;
    let mut kinds = [0u64; 3];
    for case in 0..execs {
        let kind = match rng.below(10) {
            0 | 1 => 0,
            2 | 3 => 1,
            _ => 2,
        };
        kinds[kind] += 1;
        let text = match kind {
            0 => random_bytes(&mut rng),
            1 => random_csvish(&mut rng),
            _ => near_valid(&mut rng),
        };
        match check(&text) {
            Ok(ok) => accepted += ok as u64,
            Err(why) => {
                std::panic::set_hook(hook);
                panic!("case {case} (seed {seed:#x}): {why}\ninput: {text:?}");
            }
        }
    }
    std::panic::set_hook(hook);
    let secs = start.elapsed().as_secs_f64();
    eprintln!(
        "fuzz_csv_road: {execs} cases (bytes {}, csv-ish {}, near-valid {}), {accepted} accepted, \
         {secs:.2} s, {:.0} cases/s",
        kinds[0],
        kinds[1],
        kinds[2],
        execs as f64 / secs
    );
    assert!(
        execs < 1000 || accepted > execs / 50,
        "the generator should produce some valid roads ({accepted} of {execs})"
    );
}
