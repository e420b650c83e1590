//! Proves that `bench-configs/halfcar.dbc` and the Rust layout cannot drift:
//! the layout table, Rust-encoded frames and cantools-encoded frames are
//! cross-checked with Python `cantools` (see `tests/cantools_check.py`).
//!
//! Requires `python3` with cantools (`python3 -m pip install cantools`); the
//! test FAILS (does not skip) when either is missing.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use can_protocol::layout::{self, SignalSpec, MESSAGES};
use can_protocol::*;

const PIP_HINT: &str = "install it with `python3 -m pip install cantools`";

fn manifest_dir() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn dbc_path() -> PathBuf {
    manifest_dir().join("../bench-configs/halfcar.dbc")
}

fn json_str(s: &str) -> String {
    let mut out = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => write!(out, "\\u{:04x}", c as u32).unwrap(),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// `{}` formatting of f64 never uses an exponent and round-trips: valid JSON.
fn json_f64(v: f64) -> String {
    assert!(v.is_finite());
    format!("{v}")
}

fn layout_jsonl(ids: &CanIdMap) -> String {
    let mut out = String::new();
    for m in &MESSAGES {
        let sigs: Vec<String> = m
            .signals
            .iter()
            .map(|s| {
                let choices: Vec<String> = s
                    .choices
                    .iter()
                    .map(|(v, n)| format!("[{v},{}]", json_str(n)))
                    .collect();
                format!(
                    "{{\"name\":{},\"start\":{},\"length\":{},\"signed\":{},\"factor\":{},\
                     \"per_unit\":{},\"min\":{},\"max\":{},\"raw_min\":{},\"raw_max\":{},\
                     \"unit\":{},\"choices\":[{}]}}",
                    json_str(s.name),
                    s.start_bit,
                    s.bit_len,
                    s.signed,
                    json_f64(s.factor),
                    json_f64(s.per_unit),
                    json_f64(s.min()),
                    json_f64(s.max()),
                    s.raw_min,
                    s.raw_max,
                    json_str(s.unit),
                    choices.join(",")
                )
            })
            .collect();
        writeln!(
            out,
            "{{\"name\":{},\"id\":{},\"dlc\":8,\"sender\":{},\"receiver\":{},\"data_id\":{},\
             \"signals\":[{}]}}",
            json_str(m.name),
            ids.id(m.kind),
            json_str(&m.sender.to_string()),
            json_str(&m.receiver.to_string()),
            m.data_id,
            sigs.join(",")
        )
        .unwrap();
    }
    out
}

/// Physical value of every signal of a decoded message (the E2E signals from
/// the frame), keyed by DBC signal name.
fn signal_values(
    msg: &Message,
    frame: &CanFrame,
    counter: AliveCounter,
) -> Vec<(&'static str, f64)> {
    let b = |v: bool| f64::from(u8::from(v));
    let mut v = vec![
        ("crc", f64::from(frame.data[0])),
        ("alive_counter", f64::from(counter.value())),
    ];
    match msg {
        Message::ActuatorCommand(m) => v.extend([
            ("mode", f64::from(m.mode.raw())),
            ("force_setpoint_n", m.force_setpoint_n),
        ]),
        Message::ActuatorFeedback(m) => v.extend([
            ("mode", f64::from(m.mode.raw())),
            ("measured_force_n", m.measured_force_n),
            ("displacement_m", m.displacement_m),
            ("enabled", b(m.flags.enabled)),
            ("saturated", b(m.flags.saturated)),
            ("slew_limited", b(m.flags.slew_limited)),
            ("fault", b(m.flags.fault)),
            ("overtravel", b(m.flags.overtravel)),
            ("pressure_low", b(m.flags.pressure.pressure_low())),
            ("pressure_off", b(m.flags.pressure.pressure_off())),
        ]),
        Message::CornerSensor(m) => v.extend([
            ("body_velocity_mps", m.body_velocity_mps),
            ("suspension_velocity_mps", m.suspension_velocity_mps),
            ("suspension_deflection_m", m.suspension_deflection_m),
        ]),
        Message::BodySensor(m) => v.extend([
            ("body_accel_mps2", m.body_accel_mps2),
            ("pitch_rate_radps", m.pitch_rate_radps),
            ("heave_velocity_mps", m.heave_velocity_mps),
        ]),
        Message::ControllerRequest(m) => v.extend([
            ("sensor_counter", f64::from(m.sensor_counter.value())),
            ("force_request_n", m.force_request_n),
            ("valid", b(m.valid)),
        ]),
        Message::Status(m) => {
            v.extend([
                ("state", f64::from(m.state.raw())),
                ("fault_code", f64::from(m.fault_code)),
                ("uptime_ms", f64::from(m.uptime_ms)),
            ]);
            if m.node == Node::Rig {
                v.push(("estop", b(m.estop)));
            }
        }
    }
    v
}

/// Builds a message of `kind`, asking `g` for every (non-E2E) signal value.
fn build(kind: FrameKind, g: &mut dyn FnMut(&SignalSpec) -> f64) -> Message {
    let int = |g: &mut dyn FnMut(&SignalSpec) -> f64, s: &SignalSpec| g(s) as i64;
    match kind {
        FrameKind::ActuatorCommand(axle) => ActuatorCommand {
            axle,
            mode: ActuatorMode::from_raw(int(g, &layout::MODE) as u8).unwrap(),
            force_setpoint_n: g(&layout::FORCE_SETPOINT_N),
        }
        .into(),
        FrameKind::ActuatorFeedback(axle) => ActuatorFeedback {
            axle,
            mode: ActuatorMode::from_raw(int(g, &layout::MODE) as u8).unwrap(),
            measured_force_n: g(&layout::MEASURED_FORCE_N),
            displacement_m: g(&layout::DISPLACEMENT_M),
            flags: ActuatorFlags {
                enabled: int(g, &layout::ENABLED) != 0,
                saturated: int(g, &layout::SATURATED) != 0,
                slew_limited: int(g, &layout::SLEW_LIMITED) != 0,
                fault: int(g, &layout::FAULT) != 0,
                overtravel: int(g, &layout::OVERTRAVEL) != 0,
                // The invalid (low 0, off 1) becomes Off.
                pressure: HydraulicPressure::from_bits(
                    int(g, &layout::PRESSURE_LOW) != 0,
                    int(g, &layout::PRESSURE_OFF) != 0,
                )
                .unwrap_or(HydraulicPressure::Off),
            },
        }
        .into(),
        FrameKind::SensorFeedbackCorner(axle) => CornerSensorFeedback {
            axle,
            body_velocity_mps: g(&layout::BODY_VELOCITY_MPS),
            suspension_velocity_mps: g(&layout::SUSPENSION_VELOCITY_MPS),
            suspension_deflection_m: g(&layout::SUSPENSION_DEFLECTION_M),
        }
        .into(),
        FrameKind::SensorFeedbackBody => BodySensorFeedback {
            body_accel_mps2: g(&layout::BODY_ACCEL_MPS2),
            pitch_rate_radps: g(&layout::PITCH_RATE_RADPS),
            heave_velocity_mps: g(&layout::HEAVE_VELOCITY_MPS),
        }
        .into(),
        FrameKind::ControllerRequest(axle) => ControllerRequest {
            axle,
            sensor_counter: AliveCounter::new(int(g, &layout::SENSOR_COUNTER) as u8).unwrap(),
            force_request_n: g(&layout::FORCE_REQUEST_N),
            valid: int(g, &layout::REQUEST_VALID) != 0,
        }
        .into(),
        FrameKind::Status(node) => NodeStatus {
            node,
            state: NodeState::from_raw(int(g, &layout::NODE_STATE) as u8).unwrap(),
            fault_code: int(g, &layout::FAULT_CODE) as u16,
            uptime_ms: int(g, &layout::UPTIME_MS) as u32,
            estop: node == Node::Rig && int(g, &layout::ESTOP) != 0,
        }
        .into(),
    }
}

/// Deterministic xorshift PRNG (no dev-dependency needed).
struct Rng(u64);
impl Rng {
    fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A spread of values: extremes, zero, negatives, near-extremes, on- and
/// off-grid random values.
fn rust_cases() -> Vec<(Message, AliveCounter)> {
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut out = Vec::new();
    for kind in FrameKind::ALL {
        for case in 0..CASES as u32 {
            let counter = AliveCounter::new((case % 16) as u8).unwrap();
            let mut g = |s: &SignalSpec| -> f64 {
                let integer = s.factor == 1.0;
                let r = rng.next_f64();
                let v = match case {
                    0 => s.min(),
                    1 => s.max(),
                    2 => 0.0,
                    3 => s.to_physical(s.raw_min + 1),
                    4 => s.to_physical(s.raw_max - 1),
                    5 if s.raw_min < 0 => -s.factor,   // -1 LSB
                    6 if s.raw_min < 0 => s.min() * r, // negative, off grid
                    _ if case % 3 == 0 => {
                        s.to_physical(s.raw_min + ((s.raw_max - s.raw_min + 1) as f64 * r) as i64)
                    }
                    _ => s.min() + (s.max() - s.min()) * r,
                };
                let v = v.clamp(s.min(), s.max());
                if integer {
                    v.round()
                } else {
                    v
                }
            };
            out.push((build(kind, &mut g), counter));
        }
    }
    out
}

/// Cases per message in each direction (Rust-encoded and cantools-encoded).
const CASES: usize = 40;

fn find_spec(kind: FrameKind, name: &str) -> &'static SignalSpec {
    kind.spec()
        .signal(name)
        .unwrap_or_else(|| panic!("{kind}: no signal {name}"))
}

fn python_ok() {
    let out = Command::new("python3")
        .args(["-c", "import cantools, sys; print(cantools.__version__)"])
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run `python3` ({e}): the DBC cross-check needs Python 3 with the \
                 `cantools` package; install Python 3, then {PIP_HINT}"
            )
        });
    assert!(
        out.status.success(),
        "Python package `cantools` is not importable by `python3`: {PIP_HINT}\nstderr:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What one run of `cantools_check.py` reported.
struct CheckRun {
    success: bool,
    stdout: String,
    stderr: String,
    /// Rust-encoded frames the script read.
    rust_frames: usize,
    /// Rust-encoded frames cantools decoded without any mismatch.
    rust_frames_ok: usize,
    /// cantools-encoded frames written (`name id hex sig=value ...` lines).
    py_lines: Vec<String>,
}

impl CheckRun {
    fn report(&self) -> String {
        format!("stdout:\n{}\nstderr:\n{}", self.stdout, self.stderr)
    }
}

/// Writes the layout and the Rust-encoded `cases`, runs the script against
/// `dbc` and parses its `counts` line.
fn run_cross_check(dbc: &Path, tag: &str, cases: &[(Message, AliveCounter)]) -> CheckRun {
    python_ok();
    let ids = CanIdMap::DEFAULT;
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("dbc_cantools_{tag}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let layout_path = dir.join("layout.jsonl");
    let frames_path = dir.join("rust_frames.jsonl");
    let py_path = dir.join("py_frames.txt");
    std::fs::write(&layout_path, layout_jsonl(&ids)).unwrap();

    let mut jsonl = String::new();
    for (msg, counter) in cases {
        let frame = msg.encode(&ids, *counter).unwrap_or_else(|e| panic!("{e}"));
        let sigs: Vec<String> = signal_values(msg, &frame, *counter)
            .into_iter()
            .map(|(n, v)| format!("{}:{}", json_str(n), json_f64(v)))
            .collect();
        let hex: String = frame.data.iter().map(|b| format!("{b:02x}")).collect();
        writeln!(
            jsonl,
            "{{\"name\":{},\"id\":{},\"data\":\"{hex}\",\"signals\":{{{}}}}}",
            json_str(msg.kind().dbc_name()),
            frame.id,
            sigs.join(",")
        )
        .unwrap();
    }
    std::fs::write(&frames_path, jsonl).unwrap();

    let script = manifest_dir().join("tests/cantools_check.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg("--dbc")
        .arg(dbc)
        .arg("--layout")
        .arg(&layout_path)
        .arg("--rust-frames")
        .arg(&frames_path)
        .arg("--out")
        .arg(&py_path)
        .arg("--cases")
        .arg(CASES.to_string())
        .output()
        .expect("run python3 cantools_check.py");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let counts = stdout
        .lines()
        .find_map(|l| l.strip_prefix("cantools_check: counts "))
        .unwrap_or_else(|| {
            panic!(
                "cantools_check.py ({}) printed no counts line; if cantools is missing, \
                 {PIP_HINT}\nstdout:\n{stdout}\nstderr:\n{stderr}",
                out.status
            )
        });
    let count = |key: &str| -> usize {
        counts
            .split_whitespace()
            .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no `{key}=N` in counts line `{counts}`"))
    };
    let (rust_frames, rust_frames_ok, py_frames) = (
        count("rust_frames"),
        count("rust_frames_ok"),
        count("py_frames"),
    );
    let py = std::fs::read_to_string(&py_path).unwrap_or_default();
    let py_lines: Vec<String> = py
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(str::to_owned)
        .collect();
    assert_eq!(
        py_lines.len(),
        py_frames,
        "py_frames in the counts line != lines in {}",
        py_path.display()
    );
    std::fs::remove_dir_all(&dir).ok();
    CheckRun {
        success: out.status.success(),
        stdout,
        stderr,
        rust_frames,
        rust_frames_ok,
        py_lines,
    }
}

/// cantools -> Rust: decodes every cantools-encoded frame and compares its
/// values and the Rust re-encoding. Returns the frames that passed and a
/// description of every mismatch.
fn check_py_frames(lines: &[String]) -> (usize, [usize; MESSAGES.len()], Vec<String>) {
    let ids = CanIdMap::DEFAULT;
    let mut ok = 0;
    let mut per_kind = [0usize; MESSAGES.len()];
    let mut bad = Vec::new();
    for line in lines {
        let mut parts = line.split_whitespace();
        let name = parts.next().unwrap();
        let id: u16 = parts.next().unwrap().parse().unwrap();
        let hex = parts.next().unwrap();
        assert_eq!(hex.len(), 16, "{line}");
        let mut data = [0u8; 8];
        for (i, b) in data.iter_mut().enumerate() {
            *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).unwrap();
        }
        let frame = CanFrame { id, dlc: 8, data };
        let (msg, counter) = match Message::decode(&ids, &frame) {
            Ok(d) => d,
            Err(e) => {
                bad.push(format!("Rust cannot decode cantools frame `{line}`: {e}"));
                continue;
            }
        };
        let kind = msg.kind();
        assert_eq!(kind.dbc_name(), name, "{line}");
        per_kind[kind.index()] += 1;
        let want: Vec<(&str, f64)> = parts
            .map(|kv| {
                let (k, v) = kv.split_once('=').unwrap();
                (k, v.parse::<f64>().unwrap_or_else(|e| panic!("{kv}: {e}")))
            })
            .collect();
        let got = signal_values(&msg, &frame, counter);
        let mut got_names: Vec<&str> = got.iter().map(|(n, _)| *n).collect();
        let mut want_names: Vec<&str> = want.iter().map(|(n, _)| *n).collect();
        let mut spec_names: Vec<&str> = kind.spec().signals.iter().map(|s| s.name).collect();
        got_names.sort_unstable();
        want_names.sort_unstable();
        spec_names.sort_unstable();
        assert_eq!(got_names, want_names, "{line}");
        assert_eq!(got_names, spec_names, "{line}");
        let before = bad.len();
        for (name, w) in &want {
            let spec = find_spec(kind, name);
            let g = got.iter().find(|(n, _)| n == name).unwrap().1;
            let tol = spec.factor / 2.0 * (1.0 + 1e-9) + 1e-12;
            if (g - w).abs() > tol {
                bad.push(format!(
                    "{line}: `{name}` Rust decoded {g}, cantools encoded {w} (tolerance {tol})"
                ));
            }
        }
        // The Rust encoder reproduces cantools' bytes exactly.
        let re = msg.encode(&ids, counter).unwrap();
        if re != frame {
            bad.push(format!(
                "Rust re-encoding {re:?} differs from cantools for `{line}`"
            ));
        }
        if bad.len() == before {
            ok += 1;
        }
    }
    (ok, per_kind, bad)
}

#[test]
fn dbc_matches_rust_layout_via_cantools() {
    let cases = rust_cases();
    assert_eq!(cases.len(), MESSAGES.len() * CASES);
    let run = run_cross_check(&dbc_path(), "dbc", &cases);
    println!("{}", run.stdout);
    assert!(
        run.success,
        "cantools_check.py failed; if cantools is missing, {PIP_HINT}\n{}",
        run.report()
    );
    // Rust -> cantools: every frame the Rust side generated was checked.
    assert_eq!(run.rust_frames, cases.len(), "{}", run.report());
    assert_eq!(run.rust_frames_ok, cases.len(), "{}", run.report());

    // cantools -> Rust: every frame the script encoded decodes and matches.
    assert_eq!(
        run.py_lines.len(),
        MESSAGES.len() * CASES,
        "{}",
        run.report()
    );
    let (ok, per_kind, bad) = check_py_frames(&run.py_lines);
    assert!(
        bad.is_empty(),
        "{} mismatches:\n{}",
        bad.len(),
        bad.join("\n")
    );
    assert_eq!(ok, run.py_lines.len());
    assert!(per_kind.iter().all(|&c| c == CASES), "{per_kind:?}");
    println!(
        "{} Rust-encoded frames checked by cantools; {ok} cantools-encoded frames decoded by Rust",
        run.rust_frames_ok
    );
}

/// The cross-check can fail: a DBC whose `measured_force_n` factor (one
/// message only) is 0.02 instead of 0.01 is caught by the layout comparison
/// and by the value comparison in both directions.
#[test]
fn perturbed_dbc_fails_the_cross_check() {
    let dbc = std::fs::read_to_string(dbc_path()).unwrap();
    let line = " SG_ measured_force_n : 16|24@1- (0.01,0) [-20000|20000] \"N\" Runner";
    assert_eq!(
        dbc.matches(line).count(),
        2,
        "DBC line to perturb not found"
    );
    let perturbed = dbc.replacen(line, &line.replace("(0.01,0)", "(0.02,0)"), 1);
    assert_ne!(perturbed, dbc);
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"));
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(format!("halfcar_perturbed_{}.dbc", std::process::id()));
    std::fs::write(&path, perturbed).unwrap();

    let cases = rust_cases();
    let run = run_cross_check(&path, "perturbed", &cases);
    std::fs::remove_file(&path).ok();
    assert!(!run.success, "perturbed DBC passed:\n{}", run.report());
    for want in [
        "ActuatorFeedback0.measured_force_n: factor DBC 0.02 != Rust 0.01",
        "(ActuatorFeedback0 0x110, data ",
        "measured_force_n: cantools decoded",
    ] {
        assert!(
            run.stdout.contains(want),
            "no `{want}` in\n{}",
            run.report()
        );
    }
    // Every mismatch is about ActuatorFeedback0, and it fails all of its
    // frames but those whose force is within half an LSB of 0.
    let mismatches: Vec<&str> = run
        .stdout
        .lines()
        .filter(|l| l.starts_with("MISMATCH: "))
        .collect();
    assert!(
        mismatches.iter().all(|l| l.contains("ActuatorFeedback0")),
        "{}",
        run.report()
    );
    let near_zero = cases
        .iter()
        .filter(|(m, _)| {
            matches!(m, Message::ActuatorFeedback(f)
                if f.axle == Axle::Front && f.measured_force_n.abs() <= 0.01)
        })
        .count();
    assert!(near_zero <= 3, "{near_zero}");
    assert_eq!(run.rust_frames, cases.len());
    assert_eq!(
        run.rust_frames_ok,
        cases.len() - CASES + near_zero,
        "{}",
        run.report()
    );

    // cantools -> Rust fails too, on ActuatorFeedback0 only.
    let (ok, _, bad) = check_py_frames(&run.py_lines);
    assert!(ok < run.py_lines.len());
    assert!(!bad.is_empty());
    assert!(
        bad.iter().all(|b| b.starts_with("ActuatorFeedback0 ")),
        "{}",
        bad.join("\n")
    );
    assert!(
        bad.iter().any(|b| b.contains("`measured_force_n`")),
        "{}",
        bad.join("\n")
    );
}

/// The JSON layout dump covers every signal of every message (guards the
/// test harness itself).
#[test]
fn layout_dump_covers_every_signal() {
    let dump = layout_jsonl(&CanIdMap::DEFAULT);
    assert_eq!(dump.lines().count(), MESSAGES.len());
    for m in &MESSAGES {
        for s in m.signals {
            assert!(dump.contains(&format!("\"name\":\"{}\"", s.name)));
        }
        // signal_values() names every signal exactly once.
        let msg = build(m.kind, &mut |s| s.min().max(0.0));
        let frame = msg.encode(&CanIdMap::DEFAULT, AliveCounter::ZERO).unwrap();
        let mut names: Vec<&str> = signal_values(&msg, &frame, AliveCounter::ZERO)
            .iter()
            .map(|(n, _)| *n)
            .collect();
        let mut spec: Vec<&str> = m.signals.iter().map(|s| s.name).collect();
        names.sort_unstable();
        spec.sort_unstable();
        assert_eq!(names, spec, "{}", m.name);
    }
}
