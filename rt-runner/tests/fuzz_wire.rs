//! Bounded fuzz / property tests of the shared-memory wire decoding on stable Rust: a
//! seeded generator, ordinary tests (never skipped), in the style of
//! `can-protocol/tests/fuzz_decode.rs`. No iceoryx2 service is opened: what is fuzzed is
//! everything the runner and the peers do with the bytes of a received sample.
//!
//! * `FUZZ_EXECS=N` sets the executions of every target (defaults below, at most about
//!   5 s each in the dev profile on one core). Long run: `FUZZ_EXECS=10000000 cargo test --release
//!   -p rt-runner --test fuzz_wire -- --nocapture`.
//! * `FUZZ_SEED=S` changes the seed; a failure prints it with the failing input.
//!
//! Properties:
//! * **decode**: any bytes (a peer can put anything into shared memory) read as each of
//!   the three payloads never panic in the accessors, the hello values, the mismatch
//!   explanation or the controller output; the mismatch explanation names a key iff a
//!   carried value differs; and the controller output, through the command envelope,
//!   stays finite, inside ±Fmax and inside the slew step, whatever the answer held;
//! * **hello**: the values a hello carries come back bit for bit, so equal configs never
//!   explain a mismatch and one changed value is named with both values;
//! * **answers**: the late/stale/invalid classification of old answers matches a
//!   reference model of the documented rule over random cycle and answer sequences.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

use std::collections::BTreeSet;
use std::time::Instant;

use controller::CommandEnvelope;
use rt_runner::config::BenchConfig;
use rt_runner::transport::shm::exchange::Wire;
use rt_runner::transport::shm::wire::{
    controller_fields, controller_output, first_difference, rig_fields, ActuatorCommandSample,
    ActuatorFeedbackSample, FingerprintField, SensorFeedbackSample, HELLO_SEQ_BASE, STOP_SEQ,
};
use rt_runner::transport::shm::{AnswerWindow, OldAnswer};

/// Executions per target without `FUZZ_EXECS`, measured in the dev profile on the loaded
/// 2-core dev machine: decode about 20 k/s (5 s), hello 20 k/s (2.5 s), answers 3 M/s (1 s).
const DEFAULT_EXECS_DECODE: u64 = 100_000;
const DEFAULT_EXECS_HELLO: u64 = 50_000;
const DEFAULT_EXECS_ANSWERS: u64 = 3_000_000;
const DEFAULT_SEED: u64 = 0x5EED_0000_5A3E_2024;

fn env_u64(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Err(_) => default,
        Ok(v) => {
            let t = v.trim().replace('_', "");
            let parsed = match t.strip_prefix("0x") {
                Some(hex) => u64::from_str_radix(hex, 16),
                None => t.parse(),
            };
            parsed.unwrap_or_else(|e| panic!("{name}={v:?}: not a number ({e})"))
        }
    }
}

fn execs(default: u64) -> u64 {
    env_u64("FUZZ_EXECS", default)
}

fn seed(target: u64) -> u64 {
    env_u64("FUZZ_SEED", DEFAULT_SEED) ^ target.wrapping_mul(0x9E37_79B9_7F4A_7C15)
}

/// wyrand.
struct Rng(u64);

impl Rng {
    fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xA076_1D64_78BD_642F);
        let t = u128::from(self.0) * u128::from(self.0 ^ 0xE703_7ED1_A0B4_28DB);
        ((t >> 64) as u64) ^ (t as u64)
    }
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.u64()) * u128::from(n)) >> 64) as u64
    }
    fn chance(&mut self, num: u64) -> bool {
        self.below(256) < num
    }
    /// A word biased towards what matters: special floats, sequence edges, flag bits.
    fn word(&mut self) -> u64 {
        match self.below(12) {
            0 => f64::NAN.to_bits() ^ self.below(1 << 20),
            1 => f64::INFINITY.to_bits(),
            2 => f64::NEG_INFINITY.to_bits(),
            3 => (-0.0f64).to_bits(),
            4 => f64::MAX.to_bits(),
            5 => HELLO_SEQ_BASE + self.below(1000),
            6 => STOP_SEQ,
            7 => self.below(8),
            8 => ((self.below(20_000) as f64) - 10_000.0).to_bits(),
            _ => self.u64(),
        }
    }
}

fn report(target: &str, seed: u64, n: u64, secs: f64) {
    eprintln!(
        "fuzz_wire {target}: {n} executions in {secs:.2} s ({:.0}/s), seed {seed:#x}",
        n as f64 / secs
    );
}

/// Reads `T` from arbitrary bytes, as a subscriber sees a sample a peer wrote.
/// The controller fingerprint's fields of `cfg`'s resolved setup.
fn controller_fields_of(cfg: &BenchConfig) -> Vec<FingerprintField> {
    controller_fields(&cfg.model_setup().expect("valid config"))
}

fn from_bytes<T: Copy>(bytes: &[u8]) -> T {
    assert!(bytes.len() >= std::mem::size_of::<T>());
    // SAFETY: every payload is #[repr(C)] plain data of integers and floats (enables
    // are u8), valid for any bit pattern; read_unaligned copes with any alignment.
    unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) }
}

fn random_bytes(r: &mut Rng, n: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(n + 8);
    while out.len() < n {
        out.extend_from_slice(&r.word().to_le_bytes());
    }
    out
}

/// Everything the runner or a peer does with a received sample's bytes.
fn decode_all<T: Wire>(s: &T, fields: &[FingerprintField]) -> Result<(), String> {
    let _ = (s.seq(), s.flags(), s.fingerprint(), s.runner_stamp_ns());
    let theirs = s.hello_values();
    let why = first_difference(fields, &theirs, "here", "there");
    let differs = fields
        .iter()
        .zip(&theirs)
        .any(|(f, t)| f.value.to_bits() != t.to_bits());
    match (&why, differs) {
        (Some(w), true) => {
            if !fields.iter().any(|f| w.contains(&format!("`{}`", f.key))) {
                return Err(format!("explanation names no key: {w}"));
            }
        }
        (None, false) => {}
        _ => return Err(format!("explanation {why:?} but differs = {differs}")),
    }
    for (f, t) in fields.iter().zip(&theirs) {
        let _ = FingerprintField::show(f.key, *t);
    }
    Ok(())
}

#[test]
fn decode_any_bytes_never_panics_and_the_envelope_holds() {
    let n = execs(DEFAULT_EXECS_DECODE);
    let seed = seed(1);
    let mut r = Rng(seed);
    let cfg = BenchConfig::paper_default();
    let (cf, rf) = (controller_fields_of(&cfg), rig_fields(&cfg));
    let a = &cfg.actuator;
    let mut env = CommandEnvelope::new(a.max_force_n, a.max_slew_n_per_s, cfg.dt_s()).unwrap();
    let step = env.max_step_n();
    let mut prev = [0.0f64; 2];
    let t0 = Instant::now();
    for k in 0..n {
        let bytes = random_bytes(&mut r, 208);
        let fail = |what: &str, why: String| -> ! {
            panic!("FUZZ_SEED={seed:#x}, execution {k}, {what}: {why}\nbytes {bytes:02x?}")
        };
        let s: SensorFeedbackSample = from_bytes(&bytes);
        decode_all(&s, &cf).unwrap_or_else(|w| fail("sensor sample", w));
        let c: ActuatorCommandSample = from_bytes(&bytes);
        decode_all(&c, &cf).unwrap_or_else(|w| fail("command sample", w));
        decode_all(&c, &rf).unwrap_or_else(|w| fail("command sample (rig)", w));
        let f: ActuatorFeedbackSample = from_bytes(&bytes);
        decode_all(&f, &rf).unwrap_or_else(|w| fail("feedback sample", w));
        // A controller answer goes through the envelope before it reaches an actuator.
        let out = controller_output(&c);
        let (cmd, _) = env.apply(out.force_request_n);
        for i in 0..2 {
            let ok = cmd[i].is_finite()
                && cmd[i].abs() <= a.max_force_n
                && (cmd[i] - prev[i]).abs() <= step * (1.0 + 1e-12);
            if !ok {
                fail(
                    "envelope",
                    format!(
                        "request {:?} gave {cmd:?} after {prev:?}",
                        out.force_request_n
                    ),
                );
            }
        }
        prev = cmd;
        if r.chance(8) {
            let (z, _) = env.ramp_to_zero();
            prev = z;
        }
    }
    report("decode", seed, n, t0.elapsed().as_secs_f64());
}

fn random_fields(r: &mut Rng, template: &[FingerprintField]) -> Vec<FingerprintField> {
    template
        .iter()
        .map(|f| FingerprintField {
            key: f.key,
            value: f64::from_bits(r.word()),
        })
        .collect()
}

fn hello_round_trip<T: Wire>(
    r: &mut Rng,
    template: &[FingerprintField],
    what: &str,
    seed: u64,
    k: u64,
) {
    let ours = random_fields(r, template);
    let fp = r.u64();
    let s = T::hello(r.word(), fp, &ours);
    // Through raw bytes, as shared memory carries it.
    let bytes: Vec<u8> = {
        let p = (&s as *const T).cast::<u8>();
        // SAFETY: reading the bytes of a plain-data value.
        unsafe { std::slice::from_raw_parts(p, std::mem::size_of::<T>()) }.to_vec()
    };
    let back: T = from_bytes(&bytes);
    let carried = back.hello_values();
    let n = carried.len().min(ours.len());
    for i in 0..n {
        assert_eq!(
            carried[i].to_bits(),
            ours[i].value.to_bits(),
            "FUZZ_SEED={seed:#x}, execution {k}, {what}: slot {i} ({})",
            ours[i].key
        );
    }
    assert_eq!(back.fingerprint(), fp);
    assert_eq!(
        first_difference(&ours, &carried, "here", "there"),
        None,
        "FUZZ_SEED={seed:#x}, execution {k}, {what}: equal values explained as a mismatch"
    );
    // One carried value changed: that key is named, with both values.
    let j = r.below(n as u64) as usize;
    let mut theirs = carried.clone();
    let changed = f64::from_bits(r.word());
    if changed.to_bits() == theirs[j].to_bits() {
        return;
    }
    theirs[j] = changed;
    let why = first_difference(&ours, &theirs, "here", "there").unwrap_or_else(|| {
        panic!("FUZZ_SEED={seed:#x}, execution {k}, {what}: a changed value went unnamed")
    });
    assert!(
        why.starts_with(&format!("`{}` = ", ours[j].key)),
        "FUZZ_SEED={seed:#x}, execution {k}, {what}: {why}"
    );
}

#[test]
fn hello_values_round_trip_and_name_the_changed_key() {
    let n = execs(DEFAULT_EXECS_HELLO);
    let seed = seed(2);
    let mut r = Rng(seed);
    let cfg = BenchConfig::paper_default();
    let (cf, rf) = (controller_fields_of(&cfg), rig_fields(&cfg));
    // The LQG's 37 values: more than either hello has room for.
    let mut lqg = cfg.clone();
    lqg.controller.law = rt_runner::config::ControlLawKind::Lqr;
    lqg.controller.observer.kind = plant::ObserverKind::Kalman;
    let gf = controller_fields_of(&lqg);
    let t0 = Instant::now();
    for k in 0..n {
        hello_round_trip::<SensorFeedbackSample>(&mut r, &cf, "runner -> controller", seed, k);
        hello_round_trip::<ActuatorCommandSample>(&mut r, &cf, "controller -> runner", seed, k);
        hello_round_trip::<SensorFeedbackSample>(&mut r, &gf, "runner -> lqg controller", seed, k);
        hello_round_trip::<ActuatorCommandSample>(&mut r, &gf, "lqg controller -> runner", seed, k);
        hello_round_trip::<ActuatorCommandSample>(&mut r, &rf, "runner -> rig", seed, k);
        hello_round_trip::<ActuatorFeedbackSample>(&mut r, &rf, "rig -> runner", seed, k);
    }
    // The runner always gets every value of its peers.
    assert!(ActuatorCommandSample::default().hello_values().len() >= cf.len());
    assert!(ActuatorFeedbackSample::default().hello_values().len() >= rf.len());
    report("hello", seed, n, t0.elapsed().as_secs_f64());
}

#[test]
fn old_answers_are_classified_as_the_reference_model_says() {
    let n = execs(DEFAULT_EXECS_ANSWERS);
    let seed = seed(3);
    let mut r = Rng(seed);
    let t0 = Instant::now();
    let mut w = AnswerWindow::default();
    // Reference: the set of cycles that missed their answer and were not yet answered late.
    let mut missed: BTreeSet<u64> = BTreeSet::new();
    let mut cycle = 0u64;
    let mut k = 0u64;
    while k < n {
        cycle += match r.below(16) {
            0 => 64 + r.below(100),
            1 => 2 + r.below(60),
            _ => 1,
        };
        w.advance(cycle);
        missed.retain(|&c| cycle - c < 64);
        for _ in 0..r.below(4) {
            let seq = match r.below(8) {
                0 => cycle + 1 + r.below(1000),
                1 => cycle.saturating_sub(64 + r.below(1000)),
                _ => cycle.saturating_sub(r.below(70)),
            };
            if seq == cycle {
                continue; // the current cycle's answer is not an old one
            }
            let want = if seq > cycle {
                OldAnswer::Invalid
            } else if missed.remove(&seq) {
                OldAnswer::Late
            } else {
                OldAnswer::Stale
            };
            let got = w.classify(cycle, seq);
            assert_eq!(
                got, want,
                "FUZZ_SEED={seed:#x}, execution {k}: cycle {cycle}, seq {seq}, missed {missed:?}"
            );
            k += 1;
        }
        if r.chance(80) {
            w.mark_missed();
            missed.insert(cycle);
        }
    }
    report("answers", seed, n, t0.elapsed().as_secs_f64());
}
