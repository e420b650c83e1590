//! Bounded fuzz / property tests on stable Rust: a seeded generator (no
//! dependency, no nightly) drives the frame decoder, the encoder and the E2E
//! checker + state machine. Each target is an ordinary test, so CI always runs
//! it (never skipped).
//!
//! * `FUZZ_EXECS=N` sets the executions of every target (defaults: 2 M
//!   decode, 4 M round trip, 3 M E2E steps, about 4 s per target in the dev
//!   profile on one core). Long run: `FUZZ_EXECS=10000000 cargo test --release -p
//!   can-protocol --test fuzz_decode -- --nocapture`.
//! * `FUZZ_SEED=S` changes the seed (decimal or `0x` hex); every failure
//!   prints the seed and the failing input.
//!
//! Properties:
//! * decoding never panics, whatever the ID, DLC and payload; it succeeds only
//!   for a known ID of the right type with DLC 8 and a correct CRC (checked
//!   against an independent bitwise CRC), and every error names the frame's ID
//!   and kind (and the field, for field errors);
//! * whatever decodes re-encodes to the same bits in every defined signal,
//!   with reserved bits 0, and decodes again to the same message;
//! * `decode(encode(x)) == x` for random valid messages on the raw grid,
//!   within half an LSB off the grid; invalid values fail to encode, naming
//!   the field;
//! * the E2E checker never panics, never reports anything but `WrongCrc` for
//!   a frame with a wrong CRC or DLC, and matches a reference model of the
//!   documented table; the state machine matches a reference model of its
//!   documented transitions.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::time::Instant;

use can_protocol::layout::{self, SignalSpec, MESSAGES};
use can_protocol::*;

/// Executions per target without `FUZZ_EXECS`: about 4 s each on one core
/// of the 2-core dev/CI machine in the dev profile (opt-level 1), measured
/// at about 0.55, 1-2 and 0.75 M executions/s (3.6, 2-4 and 4 s).
const DEFAULT_EXECS_DECODE: u64 = 2_000_000;
const DEFAULT_EXECS_ROUNDTRIP: u64 = 4_000_000;
const DEFAULT_EXECS_E2E: u64 = 3_000_000;
const DEFAULT_SEED: u64 = 0x5EED_F0CC_AC1D_2024;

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

/// wyrand: tiny, fast, good enough for input generation.
struct Rng(u64);

impl Rng {
    fn u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xA076_1D64_78BD_642F);
        let t = u128::from(self.0) * u128::from(self.0 ^ 0xE703_7ED1_A0B4_28DB);
        ((t >> 64) as u64) ^ (t as u64)
    }
    /// Uniform in `0..n` (n > 0), Lemire's multiply-shift.
    fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.u64()) * u128::from(n)) >> 64) as u64
    }
    /// `true` with probability `num / 256`.
    fn chance(&mut self, num: u64) -> bool {
        self.u64() & 0xFF < num
    }
    fn range_i64(&mut self, lo: i64, hi: i64) -> i64 {
        lo + self.below((hi - lo) as u64 + 1) as i64
    }
    fn f64_unit(&mut self) -> f64 {
        (self.u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn bytes8(&mut self) -> [u8; 8] {
        self.u64().to_le_bytes()
    }
}

/// Independent bit-by-bit CRC-8 SAE J1850 over data ID (LE) and bytes 1..8.
fn ref_crc(data_id: u16, data: &[u8; 8]) -> u8 {
    let mut crc = 0xFFu8;
    let [lo, hi] = data_id.to_le_bytes();
    for &b in [lo, hi].iter().chain(&data[1..]) {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 {
                (crc << 1) ^ 0x1D
            } else {
                crc << 1
            };
        }
    }
    crc ^ 0xFF
}

fn word(data: &[u8; 8]) -> u64 {
    u64::from_le_bytes(*data)
}

/// Bits covered by the signals of each message, CRC byte excluded.
fn defined_masks() -> [u64; MESSAGES.len()] {
    let mut out = [0u64; MESSAGES.len()];
    for (i, m) in MESSAGES.iter().enumerate() {
        for s in m.signals.iter().filter(|s| s.name != "crc") {
            let mask = if s.bit_len >= 64 {
                u64::MAX
            } else {
                (1u64 << s.bit_len) - 1
            };
            out[i] |= mask << s.start_bit;
        }
    }
    out
}

/// Runs `body` `n` times; a panic (failed property or library panic) is
/// reported with the target, seed and execution index, then re-raised.
fn run_target(name: &str, seed: u64, n: u64, mut body: impl FnMut(u64)) {
    let t0 = Instant::now();
    for i in 0..n {
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| body(i))) {
            eprintln!("fuzz target `{name}` failed at execution {i} of {n} (seed {seed:#x})");
            resume_unwind(p);
        }
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "fuzz target `{name}`: {n} executions in {s:.2} s ({:.2} M/s), seed {seed:#x}, 0 panics",
        n as f64 / s / 1e6
    );
}

/// A random valid message of `kind`: every signal on its raw grid, or (with
/// `off_grid`) physical values anywhere in range.
fn random_message(rng: &mut Rng, kind: FrameKind, off_grid: bool) -> Message {
    let phys = |rng: &mut Rng, s: &SignalSpec| -> f64 {
        if off_grid && s.factor != 1.0 {
            (s.min() + (s.max() - s.min()) * rng.f64_unit()).clamp(s.min(), s.max())
        } else {
            // Bias towards the extremes now and then.
            let raw = match rng.below(8) {
                0 => s.raw_min,
                1 => s.raw_max,
                _ => rng.range_i64(s.raw_min, s.raw_max),
            };
            s.to_physical(raw)
        }
    };
    let int = |rng: &mut Rng, s: &SignalSpec| rng.range_i64(s.raw_min, s.raw_max);
    let b = |rng: &mut Rng| rng.u64() & 1 == 1;
    match kind {
        FrameKind::ActuatorCommand(axle) => ActuatorCommand {
            axle,
            mode: ActuatorMode::from_raw(int(rng, &layout::MODE) as u8).unwrap(),
            force_setpoint_n: phys(rng, &layout::FORCE_SETPOINT_N),
        }
        .into(),
        FrameKind::ActuatorFeedback(axle) => ActuatorFeedback {
            axle,
            mode: ActuatorMode::from_raw(int(rng, &layout::MODE) as u8).unwrap(),
            measured_force_n: phys(rng, &layout::MEASURED_FORCE_N),
            displacement_m: phys(rng, &layout::DISPLACEMENT_M),
            flags: ActuatorFlags {
                enabled: b(rng),
                saturated: b(rng),
                slew_limited: b(rng),
                fault: b(rng),
                overtravel: b(rng),
                pressure: [
                    HydraulicPressure::Off,
                    HydraulicPressure::Low,
                    HydraulicPressure::High,
                ][rng.below(3) as usize],
            },
        }
        .into(),
        FrameKind::SensorFeedbackCorner(axle) => CornerSensorFeedback {
            axle,
            body_velocity_mps: phys(rng, &layout::BODY_VELOCITY_MPS),
            suspension_velocity_mps: phys(rng, &layout::SUSPENSION_VELOCITY_MPS),
            suspension_deflection_m: phys(rng, &layout::SUSPENSION_DEFLECTION_M),
        }
        .into(),
        FrameKind::SensorFeedbackBody => BodySensorFeedback {
            body_accel_mps2: phys(rng, &layout::BODY_ACCEL_MPS2),
            pitch_rate_radps: phys(rng, &layout::PITCH_RATE_RADPS),
            heave_velocity_mps: phys(rng, &layout::HEAVE_VELOCITY_MPS),
        }
        .into(),
        FrameKind::ControllerRequest(axle) => ControllerRequest {
            axle,
            sensor_counter: AliveCounter::from_low_nibble(int(rng, &layout::SENSOR_COUNTER) as u8),
            force_request_n: phys(rng, &layout::FORCE_REQUEST_N),
            valid: b(rng),
        }
        .into(),
        FrameKind::Status(node) => NodeStatus {
            node,
            state: NodeState::from_raw(int(rng, &layout::NODE_STATE) as u8).unwrap(),
            fault_code: int(rng, &layout::FAULT_CODE) as u16,
            uptime_ms: int(rng, &layout::UPTIME_MS) as u32,
            // Reserved (decoded false) in RunnerStatus.
            estop: node == Node::Rig && b(rng),
        }
        .into(),
    }
}

fn random_kind(rng: &mut Rng) -> FrameKind {
    FrameKind::ALL[rng.below(FrameKind::ALL.len() as u64) as usize]
}

fn random_ids(rng: &mut Rng) -> CanIdMap {
    if rng.chance(230) {
        CanIdMap::DEFAULT
    } else {
        CanIdMap::new(rng.below(u64::from(CanIdMap::MAX_BASE_ID) + 1) as u16).unwrap()
    }
}

type Decoded = Result<(Message, AliveCounter), DecodeError>;

/// Runs typed decoder `which` (0..6); also returns which kinds it accepts.
fn typed_decode(which: u64, ids: &CanIdMap, f: &CanFrame) -> (Decoded, fn(FrameKind) -> bool) {
    fn wrap<M: Into<Message>>(r: Result<(M, AliveCounter), DecodeError>) -> Decoded {
        r.map(|(m, c)| (m.into(), c))
    }
    match which {
        0 => (wrap(ActuatorCommand::decode(ids, f)), |k| {
            matches!(k, FrameKind::ActuatorCommand(_))
        }),
        1 => (wrap(ActuatorFeedback::decode(ids, f)), |k| {
            matches!(k, FrameKind::ActuatorFeedback(_))
        }),
        2 => (wrap(CornerSensorFeedback::decode(ids, f)), |k| {
            matches!(k, FrameKind::SensorFeedbackCorner(_))
        }),
        3 => (wrap(BodySensorFeedback::decode(ids, f)), |k| {
            k == FrameKind::SensorFeedbackBody
        }),
        4 => (wrap(ControllerRequest::decode(ids, f)), |k| {
            matches!(k, FrameKind::ControllerRequest(_))
        }),
        _ => (wrap(NodeStatus::decode(ids, f)), |k| {
            matches!(k, FrameKind::Status(_))
        }),
    }
}

#[derive(Default, Debug)]
struct DecodeStats {
    ok: [u64; MESSAGES.len()],
    unknown_id: u64,
    wrong_dlc: u64,
    wrong_crc: u64,
    out_of_range: u64,
    invalid_combination: u64,
}

#[test]
fn fuzz_decode_random_frames() {
    let n = execs(DEFAULT_EXECS_DECODE);
    let seed = seed(1);
    let mut rng = Rng(seed);
    let masks = defined_masks();
    let mut stats = DecodeStats::default();
    let mut text = String::new();
    run_target("decode_random_frames", seed, n, |i| {
        let ids = random_ids(&mut rng);
        // The ID: mostly a protocol ID, sometimes a neighbour or anything.
        let kind = random_kind(&mut rng);
        let id = match rng.below(16) {
            0..=10 => ids.id(kind),
            11 | 12 => {
                ids.id(kind)
                    .wrapping_add(rng.below(5) as u16)
                    .wrapping_sub(2)
                    & 0x7FF
            }
            13 | 14 => rng.below(0x800) as u16,
            _ => rng.u64() as u16,
        };
        let dlc = if rng.chance(224) {
            8
        } else {
            rng.u64() as u8 & if rng.chance(128) { 0x0F } else { 0xFF }
        };
        // The payload: a valid frame with a few bit flips, or random bytes.
        let mut data = if rng.chance(128) {
            let k = random_kind(&mut rng);
            let msg = random_message(&mut rng, k, false);
            let ctr = AliveCounter::from_low_nibble(rng.u64() as u8);
            let mut d = msg.encode(&ids, ctr).unwrap().data;
            for _ in 0..rng.below(4) {
                let bit = rng.below(64);
                d = (word(&d) ^ (1 << bit)).to_le_bytes();
            }
            d
        } else {
            rng.bytes8()
        };
        // Usually a CRC that matches the ID's kind (or another kind's).
        if rng.chance(192) {
            let k = match ids.classify(id) {
                Some(k) if rng.chance(240) => k,
                _ => random_kind(&mut rng),
            };
            data[0] = ref_crc(k.data_id(), &data);
        }
        let frame = CanFrame { id, dlc, data };
        let context = || format!("input {frame:?}, base {:#x}", ids.base_id());

        let got = Message::decode(&ids, &frame);
        let class = ids.classify(id);
        let crc_ok = class.is_some_and(|k| ref_crc(k.data_id(), &data) == data[0]);
        match &got {
            Ok((msg, ctr)) => {
                let k = msg.kind();
                assert_eq!(class, Some(k), "{}", context());
                assert!(dlc == 8 && crc_ok, "accepted bad frame: {}", context());
                assert_eq!(ctr.value(), data[1] & 0x0F);
                stats.ok[k.index()] += 1;
                // Re-encode: same defined bits, reserved bits 0.
                let re = msg.encode(&ids, *ctr).unwrap_or_else(|e| {
                    panic!("decoded but not re-encodable ({e}): {}", context())
                });
                let mask = masks[k.index()];
                assert_eq!(re.id, id);
                assert_eq!(re.dlc, 8);
                assert_eq!(
                    word(&re.data) & mask,
                    word(&data) & mask,
                    "re-encoding changed defined bits: {re:?} vs {}",
                    context()
                );
                assert_eq!(word(&re.data) & !mask & !0xFF, 0, "reserved bits set");
                assert_eq!(re.data[0], ref_crc(k.data_id(), &re.data));
                if word(&data) & !mask & !0xFF == 0 {
                    assert_eq!(re, frame, "{}", context());
                }
                assert_eq!(Message::decode(&ids, &re).as_ref(), Ok(&(*msg, *ctr)));
            }
            Err(e) => {
                assert_eq!(e.id(), id, "{e:?}: {}", context());
                assert_eq!(e.kind(), class, "{e:?}: {}", context());
                match e {
                    DecodeError::UnknownId { .. } => {
                        assert!(class.is_none());
                        stats.unknown_id += 1;
                    }
                    DecodeError::UnexpectedKind { .. } => {
                        panic!("Message::decode never expects a kind: {e:?}")
                    }
                    DecodeError::WrongDlc { got, .. } => {
                        assert_eq!((*got, dlc != 8), (dlc, true));
                        stats.wrong_dlc += 1;
                    }
                    DecodeError::WrongCrc { received, .. } => {
                        assert!(dlc == 8 && !crc_ok && *received == data[0]);
                        stats.wrong_crc += 1;
                    }
                    DecodeError::FieldOutOfRange {
                        field,
                        raw,
                        raw_min,
                        raw_max,
                        ..
                    } => {
                        assert!(dlc == 8 && crc_ok);
                        let spec = class.unwrap().spec().signal(field).expect("field in spec");
                        assert_eq!(spec.extract(&data), *raw);
                        assert!(raw < raw_min || raw > raw_max);
                        stats.out_of_range += 1;
                    }
                    DecodeError::InvalidCombination {
                        field,
                        raw,
                        other,
                        other_raw,
                        ..
                    } => {
                        assert!(dlc == 8 && crc_ok);
                        assert!(matches!(class, Some(FrameKind::ActuatorFeedback(_))));
                        assert_eq!(
                            (*field, *raw, *other, *other_raw),
                            ("pressure_off", 1, "pressure_low", 0)
                        );
                        stats.invalid_combination += 1;
                    }
                }
                if i % 8 == 0 {
                    text.clear();
                    write!(text, "{e}").unwrap();
                    let head = format!("frame {id:#05x}");
                    assert!(text.starts_with(&head), "{text}");
                    if let Some(field) = e.field() {
                        assert!(text.contains(&format!("field `{field}`")), "{text}");
                    }
                }
            }
        }
        // A typed decoder agrees with Message::decode where it applies and
        // rejects every other kind.
        let (typed, accepts) = typed_decode(rng.below(6), &ids, &frame);
        match class {
            Some(k) if !accepts(k) => {
                assert!(
                    matches!(typed, Err(DecodeError::UnexpectedKind { id: x, kind, .. }) if x == id && kind == k),
                    "{typed:?}"
                );
            }
            _ => assert_eq!(typed, got),
        }
    });
    println!("{stats:?}");
    if n >= 100_000 {
        // The generator reaches every outcome (guards the fuzzer itself).
        assert!(stats.ok.iter().all(|&c| c > 0), "{stats:?}");
        assert!(stats.unknown_id > 0 && stats.wrong_dlc > 0 && stats.wrong_crc > 0);
        assert!(
            stats.out_of_range > 0 && stats.invalid_combination > 0,
            "{stats:?}"
        );
    }
}

#[test]
fn fuzz_encode_decode_roundtrip() {
    let n = execs(DEFAULT_EXECS_ROUNDTRIP);
    let seed = seed(2);
    let mut rng = Rng(seed);
    let mut rejected = 0u64;
    run_target("encode_decode_roundtrip", seed, n, |_| {
        let ids = random_ids(&mut rng);
        let kind = random_kind(&mut rng);
        let ctr = AliveCounter::from_low_nibble(rng.u64() as u8);
        match rng.below(8) {
            // Off the raw grid: back within half an LSB, and the re-encoding
            // of the decoded value is a fixed point.
            0 => {
                let msg = random_message(&mut rng, kind, true);
                let f = msg.encode(&ids, ctr).unwrap();
                let (back, c) = Message::decode(&ids, &f).unwrap();
                assert_eq!(c, ctr);
                assert_eq!(back.encode(&ids, ctr).unwrap(), f, "{msg:?}");
                let close = |a: f64, b: f64, s: &SignalSpec| {
                    assert!(
                        (a - b).abs() <= s.factor / 2.0 * (1.0 + 1e-9),
                        "{}: {a} vs {b}",
                        s.name
                    )
                };
                match (msg, back) {
                    (Message::ActuatorCommand(a), Message::ActuatorCommand(b)) => close(
                        a.force_setpoint_n,
                        b.force_setpoint_n,
                        &layout::FORCE_SETPOINT_N,
                    ),
                    (Message::ActuatorFeedback(a), Message::ActuatorFeedback(b)) => {
                        close(
                            a.measured_force_n,
                            b.measured_force_n,
                            &layout::MEASURED_FORCE_N,
                        );
                        close(a.displacement_m, b.displacement_m, &layout::DISPLACEMENT_M);
                        assert_eq!(a.flags, b.flags);
                    }
                    (Message::CornerSensor(a), Message::CornerSensor(b)) => {
                        close(
                            a.body_velocity_mps,
                            b.body_velocity_mps,
                            &layout::BODY_VELOCITY_MPS,
                        );
                        close(
                            a.suspension_velocity_mps,
                            b.suspension_velocity_mps,
                            &layout::SUSPENSION_VELOCITY_MPS,
                        );
                        close(
                            a.suspension_deflection_m,
                            b.suspension_deflection_m,
                            &layout::SUSPENSION_DEFLECTION_M,
                        );
                    }
                    (Message::BodySensor(a), Message::BodySensor(b)) => {
                        close(
                            a.body_accel_mps2,
                            b.body_accel_mps2,
                            &layout::BODY_ACCEL_MPS2,
                        );
                        close(
                            a.pitch_rate_radps,
                            b.pitch_rate_radps,
                            &layout::PITCH_RATE_RADPS,
                        );
                        close(
                            a.heave_velocity_mps,
                            b.heave_velocity_mps,
                            &layout::HEAVE_VELOCITY_MPS,
                        );
                    }
                    (Message::ControllerRequest(a), Message::ControllerRequest(b)) => {
                        close(
                            a.force_request_n,
                            b.force_request_n,
                            &layout::FORCE_REQUEST_N,
                        );
                        assert_eq!((a.sensor_counter, a.valid), (b.sensor_counter, b.valid));
                    }
                    (Message::Status(a), Message::Status(b)) => assert_eq!(a, b),
                    (a, b) => panic!("kind changed: {a:?} -> {b:?}"),
                }
            }
            // An invalid physical value: encoding fails and names the field.
            1 => {
                let physical: Vec<&SignalSpec> = kind
                    .spec()
                    .signals
                    .iter()
                    .filter(|s| s.factor != 1.0)
                    .collect();
                if physical.is_empty() {
                    return;
                }
                let target = physical[rng.below(physical.len() as u64) as usize];
                let bad = match rng.below(5) {
                    0 => f64::NAN,
                    1 => f64::INFINITY,
                    2 => f64::NEG_INFINITY,
                    3 => target.max() + target.factor * (0.001 + 1e6 * rng.f64_unit()),
                    _ => target.min() - target.factor * (0.001 + 1e6 * rng.f64_unit()),
                };
                let mut msg = random_message(&mut rng, kind, false);
                let slot = match &mut msg {
                    Message::ActuatorCommand(m) => &mut m.force_setpoint_n,
                    Message::ActuatorFeedback(m) if target.name == "measured_force_n" => {
                        &mut m.measured_force_n
                    }
                    Message::ActuatorFeedback(m) => &mut m.displacement_m,
                    Message::CornerSensor(m) => match target.name {
                        "body_velocity_mps" => &mut m.body_velocity_mps,
                        "suspension_velocity_mps" => &mut m.suspension_velocity_mps,
                        _ => &mut m.suspension_deflection_m,
                    },
                    Message::BodySensor(m) => match target.name {
                        "body_accel_mps2" => &mut m.body_accel_mps2,
                        "pitch_rate_radps" => &mut m.pitch_rate_radps,
                        _ => &mut m.heave_velocity_mps,
                    },
                    Message::ControllerRequest(m) => &mut m.force_request_n,
                    Message::Status(_) => unreachable!(),
                };
                *slot = bad;
                let err = msg.encode(&ids, ctr).unwrap_err();
                assert_eq!(err.field(), target.name, "{msg:?}");
                rejected += 1;
            }
            // On the grid: exact round trip.
            _ => {
                let msg = random_message(&mut rng, kind, false);
                let f = msg.encode(&ids, ctr).unwrap();
                assert_eq!(f.id, ids.id(kind));
                assert_eq!(f.data[0], ref_crc(kind.data_id(), &f.data));
                assert_eq!(Message::decode(&ids, &f), Ok((msg, ctr)), "{f:?}");
            }
        }
    });
    if n >= 1000 {
        assert!(rejected > 0);
    }
}

/// Reference model of the checker table in `can_protocol::e2e`.
struct RefChecker {
    data_id: u16,
    max_delta: u8,
    last: Option<u8>,
}

impl RefChecker {
    fn check(&mut self, frame: Option<&CanFrame>) -> E2eStatus {
        let Some(f) = frame else {
            return E2eStatus::NoNewData;
        };
        if f.dlc != 8 || ref_crc(self.data_id, &f.data) != f.data[0] {
            return E2eStatus::WrongCrc;
        }
        let c = f.data[1] & 0x0F;
        let Some(last) = self.last else {
            self.last = Some(c);
            return E2eStatus::Initial;
        };
        let delta = c.wrapping_sub(last) & 0x0F;
        if delta == 0 {
            return E2eStatus::Repeated;
        }
        self.last = Some(c);
        match delta {
            1 => E2eStatus::Ok,
            d if d <= self.max_delta => E2eStatus::OkSomeLost,
            _ => E2eStatus::WrongSequence,
        }
    }
}

/// Reference model of the state machine table in `can_protocol::e2e`.
struct RefSm {
    cfg: E2eSmConfig,
    state: E2eSmState,
    window: VecDeque<E2eStatus>,
}

impl RefSm {
    fn update(&mut self, s: E2eStatus) -> E2eSmState {
        let is_err = matches!(s, E2eStatus::WrongCrc | E2eStatus::WrongSequence);
        if self.state == E2eSmState::NoData {
            if !is_err && s != E2eStatus::NoNewData {
                self.state = E2eSmState::Init;
            }
            return self.state;
        }
        self.window.push_back(s);
        if self.window.len() > usize::from(self.cfg.window_size) {
            self.window.pop_front();
        }
        let ok = self
            .window
            .iter()
            .filter(|s| {
                matches!(
                    s,
                    E2eStatus::Ok | E2eStatus::OkSomeLost | E2eStatus::Initial
                )
            })
            .count();
        let err = self
            .window
            .iter()
            .filter(|s| matches!(s, E2eStatus::WrongCrc | E2eStatus::WrongSequence))
            .count();
        let good = ok >= usize::from(self.cfg.min_ok_count)
            && err <= usize::from(self.cfg.max_error_count);
        self.state = match (self.state, good) {
            (_, true) => E2eSmState::Valid,
            (E2eSmState::Init, false) if err > usize::from(self.cfg.max_error_count) => {
                E2eSmState::Invalid
            }
            (E2eSmState::Init, false) => E2eSmState::Init,
            (_, false) => E2eSmState::Invalid,
        };
        self.state
    }
}

#[test]
fn fuzz_e2e_checker_and_state_machine() {
    let n = execs(DEFAULT_EXECS_E2E);
    let seed = seed(3);
    let mut rng = Rng(seed);
    let ids = CanIdMap::DEFAULT;
    // The session under test, re-created at random points.
    let mut kind = FrameKind::ALL[0];
    let mut checker = E2eChecker::for_kind(kind, 1).unwrap();
    let mut reference = RefChecker {
        data_id: kind.data_id(),
        max_delta: 1,
        last: None,
    };
    let mut sm = E2eStateMachine::new(E2eSmConfig::DEFAULT).unwrap();
    let mut ref_sm = RefSm {
        cfg: E2eSmConfig::DEFAULT,
        state: E2eSmState::NoData,
        window: VecDeque::new(),
    };
    let mut tx = AliveCounter::ZERO;
    // 0..=3: how clean the current session's traffic is (3 = no faults).
    let mut quality = 0u64;
    let mut last_frame: Option<CanFrame> = None;
    let mut statuses = [0u64; 7];
    let mut states = [0u64; 4];
    let mut bad_crc_frames = 0u64;
    run_target("e2e_checker_and_state_machine", seed, n, |_| {
        // New session: random kind, max delta (sometimes invalid) and state
        // machine config (sometimes invalid).
        if rng.chance(4) {
            let new_kind = random_kind(&mut rng);
            let max_delta = rng.below(17) as u8;
            match E2eChecker::for_kind(new_kind, max_delta) {
                Ok(c) => {
                    assert!((1..=14).contains(&max_delta));
                    assert_eq!(c.data_id(), new_kind.data_id());
                    assert_eq!(c.max_delta_counter(), max_delta);
                    kind = new_kind;
                    checker = c;
                    reference = RefChecker {
                        data_id: kind.data_id(),
                        max_delta,
                        last: None,
                    };
                }
                Err(e) => {
                    assert!(!(1..=14).contains(&max_delta), "{e}");
                    return;
                }
            }
            quality = rng.below(4);
            let cfg = E2eSmConfig {
                window_size: rng.below(36) as u8,
                min_ok_count: rng.below(12) as u8,
                max_error_count: rng.below(6) as u8,
            };
            let valid = (1..=32).contains(&cfg.window_size)
                && cfg.min_ok_count >= 1
                && u16::from(cfg.min_ok_count) + u16::from(cfg.max_error_count)
                    <= u16::from(cfg.window_size);
            match E2eStateMachine::new(cfg) {
                Ok(m) => {
                    assert!(valid, "{cfg:?} accepted");
                    sm = m;
                    ref_sm = RefSm {
                        cfg,
                        state: E2eSmState::NoData,
                        window: VecDeque::new(),
                    };
                }
                Err(_) => assert!(!valid, "{cfg:?} rejected"),
            }
        }
        if rng.chance(2) {
            checker.reset();
            reference.last = None;
            sm.reset();
            ref_sm.state = E2eSmState::NoData;
            ref_sm.window.clear();
        }
        let seal = |data: &mut [u8; 8], id: u16| data[0] = ref_crc(id, data);
        let fresh = |rng: &mut Rng, ctr: AliveCounter| -> CanFrame {
            if rng.chance(128) {
                random_message(rng, kind, false).encode(&ids, ctr).unwrap()
            } else {
                let mut data = rng.bytes8();
                data[1] = (data[1] & 0xF0) | ctr.value();
                seal(&mut data, kind.data_id());
                CanFrame {
                    id: ids.id(kind),
                    dlc: 8,
                    data,
                }
            }
        };
        let action = if rng.below(4) < quality {
            // Clean traffic: in sequence, with the odd gap or lost frame.
            [0, 0, 0, 0, 0, 0, 12, 17][rng.below(8) as usize]
        } else {
            rng.below(32)
        };
        let frame: Option<CanFrame> = match action {
            // In sequence.
            0..=11 => Some(fresh(&mut rng, tx.post_inc())),
            // Nothing this cycle.
            12..=14 => None,
            // The previous frame again.
            15 | 16 => last_frame.or_else(|| Some(fresh(&mut rng, tx))),
            // Frames lost: counter jumps.
            17..=19 => {
                for _ in 0..rng.below(16) {
                    tx.post_inc();
                }
                Some(fresh(&mut rng, tx.post_inc()))
            }
            // Bit errors after sealing.
            20..=22 => {
                let mut f = fresh(&mut rng, tx.post_inc());
                for _ in 0..1 + rng.below(3) {
                    f.data[rng.below(8) as usize] ^= 1 << rng.below(8);
                }
                Some(f)
            }
            // Wrong DLC.
            23 | 24 => {
                let mut f = fresh(&mut rng, tx.post_inc());
                f.dlc = rng.u64() as u8 % 16;
                Some(f)
            }
            // Sealed with another kind's data ID.
            25 | 26 => {
                let mut f = fresh(&mut rng, tx.post_inc());
                seal(&mut f.data, random_kind(&mut rng).data_id());
                Some(f)
            }
            // Garbage with a random CRC.
            _ => Some(CanFrame {
                id: rng.u64() as u16,
                dlc: rng.u64() as u8,
                data: rng.bytes8(),
            }),
        };
        if frame.is_some() {
            last_frame = frame;
        }
        let want = reference.check(frame.as_ref());
        let got = checker.check(frame.as_ref());
        let context = || format!("{frame:?} after {:?}", reference.last);
        if let Some(f) = &frame {
            if f.dlc != 8 || ref_crc(kind.data_id(), &f.data) != f.data[0] {
                bad_crc_frames += 1;
                assert_eq!(
                    got,
                    E2eStatus::WrongCrc,
                    "bad frame accepted: {}",
                    context()
                );
            }
        }
        assert_eq!(got, want, "{}", context());
        assert_eq!(
            checker.last_counter().map(AliveCounter::value),
            reference.last
        );
        statuses[got as usize] += 1;
        let want_state = ref_sm.update(got);
        let state = sm.update(got);
        assert_eq!(state, want_state, "{got:?} with window {:?}", ref_sm.window);
        assert_eq!(sm.state(), state);
        assert_eq!(sm.is_valid(), state == E2eSmState::Valid);
        assert!(sm.ok_count() <= sm.config().window_size);
        assert!(sm.error_count() <= sm.config().window_size);
        states[state as usize] += 1;
    });
    println!("statuses {statuses:?}, states {states:?}, bad-CRC frames {bad_crc_frames}");
    if n >= 100_000 {
        assert!(statuses.iter().all(|&c| c > 0), "{statuses:?}");
        assert!(states.iter().all(|&c| c > 0), "{states:?}");
    }
}
