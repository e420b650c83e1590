//! A deterministic, seeded fuzzer of the run-log reader for stable Rust (no cargo-fuzz):
//! mutations of a real log (random bytes, truncations, bit flips, corrupted record and
//! chunk headers, spliced ranges) fed to what `report` and `info` do with a file's bytes
//! ([`classify`], then the info facts, the recovery line and the `--against` keys).
//! `rt-runner/tests/bad_logs.rs` runs ~20 000 inputs; `examples/fuzz_report.rs` runs 10^6.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;

use super::{classify, compare, recovery_line, LoadError};

/// wyrand: small, fast, seeded.
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    /// The next 64 random bits.
    pub fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xA076_1D64_78BD_642F);
        let t = u128::from(self.0) * u128::from(self.0 ^ 0xE703_7ED1_A0B4_28DB);
        (t >> 64) as u64 ^ t as u64
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: u64) -> u64 {
        self.u64() % n.max(1)
    }
}

/// Offsets of the top-level records of an MCAP file: (offset of the opcode, opcode).
pub fn record_offsets(bytes: &[u8]) -> Vec<(usize, u8)> {
    let mut out = Vec::new();
    let mut at = 8usize;
    while at.checked_add(9).is_some_and(|end| end <= bytes.len()) {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().expect("8 bytes"));
        out.push((at, op));
        match usize::try_from(len)
            .ok()
            .and_then(|l| (at + 9).checked_add(l))
        {
            Some(next) => at = next,
            None => break,
        }
    }
    out
}

/// Values that break length and size fields.
const EDGE: [u64; 8] = [
    0,
    1,
    0xFF,
    0xFFFF_FFFF,
    0x7FFF_FFFF_FFFF_FFFF,
    u64::MAX,
    1 << 40,
    17 << 20,
];

/// One mutated input from `base` (a real log) into `out`.
pub fn mutate(rng: &mut Rng, base: &[u8], records: &[(usize, u8)], out: &mut Vec<u8>) {
    out.clear();
    let len = base.len() as u64;
    match rng.below(7) {
        // Random bytes, half of them behind a valid magic.
        0 => {
            if rng.below(2) == 0 {
                out.extend_from_slice(&base[..8.min(base.len())]);
            }
            for _ in 0..rng.below(4096) {
                out.push(rng.u64() as u8);
            }
        }
        // A truncation, often near a record boundary.
        1 => {
            let cut = if rng.below(2) == 0 && !records.is_empty() {
                let (at, _) = records[rng.below(records.len() as u64) as usize];
                (at as u64 + rng.below(32)).min(len)
            } else {
                rng.below(len + 1)
            };
            out.extend_from_slice(&base[..cut as usize]);
        }
        // Bit flips.
        2 => {
            out.extend_from_slice(base);
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(len) as usize;
                out[i] ^= 1 << rng.below(8);
            }
        }
        // A record's length field set to an edge value.
        3 | 4 => {
            out.extend_from_slice(base);
            let chunks: Vec<usize> = records
                .iter()
                .filter(|(_, op)| *op == 0x06 || rng.below(4) == 0)
                .map(|(at, _)| *at)
                .collect();
            if let Some(&at) = chunks.get(rng.below(chunks.len() as u64) as usize) {
                // Chunk body: start(8) end(8) uncompressed_size(8) crc(4) compression(4+n)
                // compressed_size(8); or the record's own length at +1.
                let field = [1usize, 9 + 16, 9 + 24, 9, 9 + 8][rng.below(5) as usize];
                let v = EDGE[rng.below(EDGE.len() as u64) as usize];
                let width = if field == 9 + 24 { 4 } else { 8 };
                if at + field + width <= out.len() {
                    out[at + field..at + field + width].copy_from_slice(&v.to_le_bytes()[..width]);
                }
            }
        }
        // A range deleted or duplicated.
        5 => {
            let a = rng.below(len) as usize;
            let b = (a + rng.below(4096) as usize).min(base.len());
            out.extend_from_slice(&base[..a]);
            if rng.below(2) == 0 {
                out.extend_from_slice(&base[a..b]);
                out.extend_from_slice(&base[a..]);
            } else {
                out.extend_from_slice(&base[b..]);
            }
        }
        // A cut plus random garbage after it (a file overwritten in place).
        _ => {
            let cut = rng.below(len + 1) as usize;
            out.extend_from_slice(&base[..cut]);
            for _ in 0..rng.below(512) {
                out.push(rng.u64() as u8);
            }
        }
    }
}

/// What the inputs of one fuzz run did.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct FuzzStats {
    /// Inputs tried.
    pub execs: u64,
    /// Read as a (possibly truncated) run log.
    pub accepted: u64,
    /// Refused as not ours.
    pub not_ours: u64,
    /// Refused as holding no cycle.
    pub no_cycles: u64,
    /// Inputs on which the reader panicked (must stay 0).
    pub panics: u64,
    /// The first panicking input, to reproduce it.
    pub first_panic: Option<Vec<u8>>,
}

/// What `report` and `info` do with one file's bytes; `None` if it panicked.
pub fn read_one(bytes: &[u8]) -> Option<Result<(), LoadError>> {
    catch_unwind(AssertUnwindSafe(|| {
        let path = Path::new("fuzz.mcap");
        let run = super::LoadedRun {
            log: classify(path, bytes)?,
            members: Vec::new(),
        };
        let facts = crate::cmd::info::info_json(path, &run);
        let _ = crate::cmd::info::info_text(&facts);
        let _ = recovery_line(&run.log);
        let _ = compare::mismatches(&run.log, &run.log);
        Ok(())
    }))
    .ok()
}

/// Runs `execs` mutations of `base` with `seed`.
pub fn run(base: &[u8], execs: u64, seed: u64) -> FuzzStats {
    let records = record_offsets(base);
    let mut rng = Rng(seed);
    let mut input = Vec::with_capacity(base.len() + 8192);
    let mut stats = FuzzStats::default();
    for _ in 0..execs {
        mutate(&mut rng, base, &records, &mut input);
        stats.execs += 1;
        match read_one(&input) {
            Some(Ok(())) => stats.accepted += 1,
            Some(Err(LoadError::NotOurs { .. } | LoadError::Input(_))) => stats.not_ours += 1,
            Some(Err(LoadError::NoCycles { .. })) => stats.no_cycles += 1,
            None => {
                stats.panics += 1;
                if stats.first_panic.is_none() {
                    stats.first_panic = Some(input.clone());
                }
            }
        }
    }
    stats
}

/// Peak resident set of this process (`VmHWM` of `/proc/self/status`), KiB.
pub fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
