//! The payloads both sides of a shared-memory link put into iceoryx2 samples.
//!
//! `#[repr(C)]` plain data only: a peer process writes these bytes, so every field must be
//! valid for any bit pattern (hence `u8` instead of `bool` for enable flags). iceoryx2
//! checks the `type_name` together with size and alignment when a second process opens a
//! service, so a layout change must bump the `.vN` suffix or old peers would read garbage.
//!
//! This is a stable ABI for foreign peers (C, Python): `include/halfcar_shm.h` declares
//! the same structs, flag bits, names and the fingerprint algorithm, and
//! `rt-runner/tests/shm_abi.rs` checks the header (compiled with `cc`) against
//! [`layouts`]. See `docs/shm.md`, "The wire ABI".

use iceoryx2::prelude::*;

use controller::{
    ActuatorLimits, ControllerMode, ControllerOutput, ErrorSignal, PidGains, PidTerms,
};

use crate::config::{BenchConfig, ModelSetup};

/// Runner → peer: the first exchange of a run. Carries no cycle data; the answer proves
/// the round trip works and carries the peer's configuration fingerprint.
pub const FLAG_HELLO: u32 = 1 << 0;
/// Runner → peer: the run is over, answer with `FLAG_STOP` and exit. Peer → runner: ack.
pub const FLAG_STOP: u32 = 1 << 1;
/// Sensor sample: `body_acc_mps2` holds a measurement (the runner sets it on every cycle
/// sample; a hello or stop sample carries none).
pub const FLAG_BODY_ACC_VALID: u32 = 1 << 2;
/// Rig → runner: the command violated the rig's own force/slew envelope check.
pub const FLAG_ENVELOPE_VIOLATION: u32 = 1 << 3;
/// Rig → runner: the rig has latched its safe state (watchdog, runner stop or fault):
/// the force ramps to zero and enable requests are refused until the re-arm sequence
/// (N consecutive commands with `enabled == [0, 0]`).
pub const FLAG_RIG_SAFE_STATE: u32 = 1 << 4;
/// Rig → runner: the front actuator follows the force setpoint (enabled, not latched).
pub const FLAG_RIG_ENABLED_FRONT: u32 = 1 << 5;
/// Rig → runner: the rear actuator follows the force setpoint (enabled, not latched).
pub const FLAG_RIG_ENABLED_REAR: u32 = 1 << 6;
/// Rig → runner: the hydraulic supply pressure is below its operating threshold.
pub const FLAG_PRESSURE_LOW: u32 = 1 << 7;
/// Runner → rig: the runner is in a fault; the rig latches its safe state.
pub const FLAG_RUNNER_FAULT: u32 = 1 << 8;
/// Sensor sample: `state`, `actuator_force_n` and `measurements` hold this cycle's plant
/// state, measured forces and car sensors (what the state-feedback laws need; the runner
/// sets it on every cycle sample).
pub const FLAG_PLANT_STATE_VALID: u32 = 1 << 9;

/// `seq` of hello samples: far above any cycle number, so a late hello echo can never be
/// taken for a cycle's answer.
pub const HELLO_SEQ_BASE: u64 = 1 << 62;
/// `seq` of the stop sample.
pub const STOP_SEQ: u64 = u64::MAX;

/// The version of the wire ABI: the payload layouts below, the flag bits, the `seq`
/// conventions and the fingerprint algorithm. Every payload carries it in its first four
/// bytes; the hello handshake refuses a peer that sends another one. Bump it, the
/// `.vN` suffix of the type names and `include/halfcar_shm.h` together.
pub const ABI_VERSION: u32 = 3;

/// Type name of [`SensorFeedbackSample`] (iceoryx2 compares it when a service is opened).
pub const SENSOR_TYPE_NAME: &str = "halfcar::SensorFeedbackSample.v3";
/// Type name of [`ActuatorCommandSample`].
pub const COMMAND_TYPE_NAME: &str = "halfcar::ActuatorCommandSample.v3";
/// Type name of [`ActuatorFeedbackSample`].
pub const FEEDBACK_TYPE_NAME: &str = "halfcar::ActuatorFeedbackSample.v3";

/// Runner → controller, once per cycle while the bench is running.
///
/// Every payload starts with the same 32-byte header: `abi_version`, `flags`, `seq`,
/// `runner_mono_ns`, `config_fingerprint`, at offsets 0, 4, 8, 16, 24.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("halfcar::SensorFeedbackSample.v3")]
pub struct SensorFeedbackSample {
    /// [`ABI_VERSION`] of the sender.
    pub abi_version: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Bench cycle number (or a hello/stop sequence number).
    pub seq: u64,
    /// CLOCK_MONOTONIC when the runner published this sample, ns.
    pub runner_mono_ns: u64,
    /// [`controller_fingerprint`] of the runner's configuration.
    pub config_fingerprint: u64,
    /// Absolute vertical body velocity at each suspension mount [front, rear], m/s.
    pub body_corner_velocity_mps: [f64; 2],
    /// Relative suspension velocity at each corner [front, rear], m/s.
    pub suspension_velocity_mps: [f64; 2],
    /// Body (CG) vertical acceleration, m/s²; NaN unless `FLAG_BODY_ACC_VALID`.
    pub body_acc_mps2: f64,
    /// Body pitch rate, rad/s (rigid-body estimate from the two corner velocities).
    pub pitch_rate_radps: f64,
    /// The plant state x = [xc, φ, x1, x2, ẋc, φ̇, ẋ1, ẋ2] (m, rad, m, m, m/s, rad/s, m/s,
    /// m/s), what full-state feedback needs; NaN unless `FLAG_PLANT_STATE_VALID`.
    pub state: [f64; 8],
    /// The actuator forces applied to the plant this cycle [front, rear], N (the measured
    /// feedback the LQR's force gain and the observer use).
    pub actuator_force_n: [f64; 2],
    /// The car's sensors, with their configured noise: corner body accelerations [front,
    /// rear] (m/s²), suspension deflections [front, rear] (m), wheel accelerations [front,
    /// rear] (m/s²): the LQG observer's input.
    pub measurements: [f64; 6],
}

/// Controller → runner (answer to the sensor sample with the same `seq`), and runner →
/// rig (the command after the safety envelope; PID fields zero).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("halfcar::ActuatorCommandSample.v3")]
pub struct ActuatorCommandSample {
    /// [`ABI_VERSION`] of the sender.
    pub abi_version: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Echo of the request's `seq` (controller) or the bench cycle (runner → rig).
    pub seq: u64,
    /// Echo of the request's `runner_mono_ns` (controller) or send time (runner → rig), ns.
    pub runner_mono_ns: u64,
    /// Sender's configuration fingerprint.
    pub config_fingerprint: u64,
    /// CLOCK_MONOTONIC when the controller received the request, ns (0 from the runner).
    pub peer_rx_mono_ns: u64,
    /// CLOCK_MONOTONIC when the controller published the answer, ns (0 from the runner).
    pub peer_tx_mono_ns: u64,
    /// Force request (controller) or force setpoint (runner → rig) [front, rear], N.
    pub force_n: [f64; 2],
    /// Actuator enable [front, rear], 0 or 1 (only meaningful runner → rig).
    pub enabled: [u8; 2],
    /// Explicit padding to the next 8-byte boundary, zero.
    pub reserved: [u8; 6],
    /// PID error per corner, m/s.
    pub error_mps: [f64; 2],
    /// Proportional term per corner, N.
    pub p_n: [f64; 2],
    /// Integral term per corner, N.
    pub i_n: [f64; 2],
    /// Derivative term per corner, N.
    pub d_n: [f64; 2],
    /// p + i + d before saturation per corner, N.
    pub unsaturated_n: [f64; 2],
}

/// Rig → runner: measured force after applying the command with the same `seq`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("halfcar::ActuatorFeedbackSample.v3")]
pub struct ActuatorFeedbackSample {
    /// [`ABI_VERSION`] of the sender.
    pub abi_version: u32,
    /// `FLAG_*` bits.
    pub flags: u32,
    /// Echo of the command's `seq`.
    pub seq: u64,
    /// Echo of the command's `runner_mono_ns`, ns.
    pub runner_mono_ns: u64,
    /// [`rig_fingerprint`] of the rig's configuration.
    pub config_fingerprint: u64,
    /// CLOCK_MONOTONIC when the rig published this sample, ns.
    pub rig_mono_ns: u64,
    /// Measured force [front, rear], N.
    pub measured_force_n: [f64; 2],
}

/// All fields zero except `abi_version` ([`ABI_VERSION`]): what `..Default::default()`
/// completes a sample with.
macro_rules! default_with_abi {
    ($($t:ty),*) => {$(
        impl Default for $t {
            fn default() -> Self {
                // SAFETY: plain data of integers, floats and byte arrays: all-zero is valid.
                let mut s: Self = unsafe { core::mem::zeroed() };
                s.abi_version = ABI_VERSION;
                s
            }
        }
    )*};
}
default_with_abi!(
    SensorFeedbackSample,
    ActuatorCommandSample,
    ActuatorFeedbackSample
);

/// The layout of one payload, as `include/halfcar_shm.h` and the layout tests see it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Layout {
    /// The payload's C name.
    pub name: &'static str,
    /// `sizeof`.
    pub size: usize,
    /// `alignof`.
    pub align: usize,
    /// `(field, offsetof, sizeof)`, in declaration order.
    pub fields: Vec<(&'static str, usize, usize)>,
}

/// `sizeof` of the field `f` picks out.
fn field_size<S, T>(_f: fn(&S) -> &T) -> usize {
    core::mem::size_of::<T>()
}

macro_rules! layout_of {
    ($name:literal, $t:ty, [$($f:ident),*]) => {
        Layout {
            name: $name,
            size: core::mem::size_of::<$t>(),
            align: core::mem::align_of::<$t>(),
            fields: vec![$((
                stringify!($f),
                core::mem::offset_of!($t, $f),
                field_size(|s: &$t| &s.$f),
            )),*],
        }
    };
}

/// The three payloads' layouts, computed by the compiler (`offset_of!`, `size_of`).
pub fn layouts() -> [Layout; 3] {
    [
        layout_of!(
            "halfcar_sensor_feedback_sample",
            SensorFeedbackSample,
            [
                abi_version,
                flags,
                seq,
                runner_mono_ns,
                config_fingerprint,
                body_corner_velocity_mps,
                suspension_velocity_mps,
                body_acc_mps2,
                pitch_rate_radps,
                state,
                actuator_force_n,
                measurements
            ]
        ),
        layout_of!(
            "halfcar_actuator_command_sample",
            ActuatorCommandSample,
            [
                abi_version,
                flags,
                seq,
                runner_mono_ns,
                config_fingerprint,
                peer_rx_mono_ns,
                peer_tx_mono_ns,
                force_n,
                enabled,
                reserved,
                error_mps,
                p_n,
                i_n,
                d_n,
                unsaturated_n
            ]
        ),
        layout_of!(
            "halfcar_actuator_feedback_sample",
            ActuatorFeedbackSample,
            [
                abi_version,
                flags,
                seq,
                runner_mono_ns,
                config_fingerprint,
                rig_mono_ns,
                measured_force_n
            ]
        ),
    ]
}

const _: () = assert!(core::mem::size_of::<SensorFeedbackSample>() == 208);
const _: () = assert!(core::mem::size_of::<ActuatorCommandSample>() == 152);
const _: () = assert!(core::mem::size_of::<ActuatorFeedbackSample>() == 56);

/// FNV-1a over 64-bit words: stable across processes and builds, unlike `DefaultHasher`.
fn fnv1a(words: &[u64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for w in words {
        for b in w.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}

/// The controller output an answer carries, field by field as the controller sent it
/// (any bit pattern: non-finite requests are the command envelope's to catch).
#[inline]
pub fn controller_output(a: &ActuatorCommandSample) -> ControllerOutput {
    let t = |i: usize| PidTerms {
        error: a.error_mps[i],
        p: a.p_n[i],
        i: a.i_n[i],
        d: a.d_n[i],
        unsaturated: a.unsaturated_n[i],
        output: a.force_n[i],
    };
    ControllerOutput {
        force_request_n: a.force_n,
        terms: [t(0), t(1)],
    }
}

/// One value of a configuration fingerprint, named by its config key. Hello samples carry
/// them (see [`crate::transport::shm::exchange::Wire::hello`]), so that a mismatch names
/// the first key that differs and both values instead of two opaque hashes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerprintField {
    /// The config key, e.g. `controller.kp`.
    pub key: &'static str,
    /// Its value (enums as their index, the period in µs).
    pub value: f64,
}

impl FingerprintField {
    /// `value` as the config spells it.
    pub fn show(key: &str, value: f64) -> String {
        let names: &[&str] = match key {
            "controller.mode" => &["passive", "active"],
            "controller.error_signal" => &["relative", "absolute"],
            "controller.law" => &["skyhook_pid", "lqr", "lqg"],
            _ => &[],
        };
        match names.get(value as usize) {
            Some(n) if value.fract() == 0.0 && value >= 0.0 => format!("\"{n}\""),
            _ => format!("{value}"),
        }
    }
}

fn fingerprint_of(tag: u64, fields: &[FingerprintField]) -> u64 {
    let mut words = vec![tag];
    words.extend(fields.iter().map(|f| f.value.to_bits()));
    fnv1a(&words)
}

fn controller_fields_of(
    mode: ControllerMode,
    error_signal: ErrorSignal,
    g: &PidGains,
    max_force_n: f64,
    period_us: f64,
) -> Vec<FingerprintField> {
    let f = |key, value| FingerprintField { key, value };
    vec![
        f("controller.kp", g.kp),
        f("controller.ki", g.ki),
        f("controller.kd", g.kd),
        f("controller.derivative_filter_n", g.derivative_filter_n),
        f("controller.anti_windup_kb", g.anti_windup_kb),
        f("actuator.max_force_n", max_force_n),
        f("run.period_us", period_us),
        f("controller.mode", mode as u64 as f64),
        f("controller.error_signal", error_signal as u64 as f64),
    ]
}

fn rig_fields_of(a: &ActuatorLimits, period_us: f64) -> Vec<FingerprintField> {
    let f = |key, value| FingerprintField { key, value };
    vec![
        f("actuator.max_slew_n_per_s", a.max_slew_n_per_s),
        f("actuator.max_force_n", a.max_force_n),
        f("run.period_us", period_us),
        f("actuator.bandwidth_hz", a.bandwidth_hz),
    ]
}

/// The period in µs, exactly as configured (`dt_s` is `period_us · 1e-6`).
fn period_us_of(dt_s: f64) -> f64 {
    (dt_s * 1e6).round()
}

/// Config keys of the designed LQR gain entries in a fingerprint, `K[axle][state]`.
const LQR_K_KEYS: [[&str; 8]; 2] = [
    [
        "controller.lqr: designed K[front][xc]",
        "controller.lqr: designed K[front][pitch]",
        "controller.lqr: designed K[front][x1]",
        "controller.lqr: designed K[front][x2]",
        "controller.lqr: designed K[front][xc_dot]",
        "controller.lqr: designed K[front][pitch_rate]",
        "controller.lqr: designed K[front][x1_dot]",
        "controller.lqr: designed K[front][x2_dot]",
    ],
    [
        "controller.lqr: designed K[rear][xc]",
        "controller.lqr: designed K[rear][pitch]",
        "controller.lqr: designed K[rear][x1]",
        "controller.lqr: designed K[rear][x2]",
        "controller.lqr: designed K[rear][xc_dot]",
        "controller.lqr: designed K[rear][pitch_rate]",
        "controller.lqr: designed K[rear][x1_dot]",
        "controller.lqr: designed K[rear][x2_dot]",
    ],
];

/// Config keys of the designed force-gain entries, `K_f[axle][force]`.
const LQR_KF_KEYS: [[&str; 2]; 2] = [
    [
        "controller.lqr: designed K_f[front][front force]",
        "controller.lqr: designed K_f[front][rear force]",
    ],
    [
        "controller.lqr: designed K_f[rear][front force]",
        "controller.lqr: designed K_f[rear][rear force]",
    ],
];

/// The fields of [`controller_fingerprint`], from a resolved setup: the skyhook-PID's
/// nine (the whole fingerprint of `law = "skyhook_pid"` and of passive runs, unchanged
/// since ABI v2), then for a state-feedback law `controller.law` (1 = lqr, 2 = lqg), the
/// designed gains K and K_f (they carry the vehicle, the weights and the period), the
/// comfort weight `controller.lqr.body_acc_wk` (0: no Wk filter in the law), and for the
/// LQG the observer's configuration (its design follows from it and the vehicle).
pub fn controller_fields(setup: &ModelSetup) -> Vec<FingerprintField> {
    let mut fields = controller_fields_of(
        setup.mode,
        setup.error_signal,
        &setup.gains,
        setup.actuator.max_force_n,
        period_us_of(setup.dt_s),
    );
    let Some(lqr) = setup
        .lqr
        .as_ref()
        .filter(|_| setup.mode == ControllerMode::Active)
    else {
        return fields;
    };
    let f = |key, value| FingerprintField { key, value };
    let law = if setup.observer.is_some() { 2.0 } else { 1.0 };
    fields.push(f("controller.law", law));
    for (axle, keys) in LQR_K_KEYS.iter().enumerate() {
        for (j, key) in keys.iter().enumerate() {
            fields.push(f(key, lqr.k[axle][j]));
        }
    }
    for (axle, keys) in LQR_KF_KEYS.iter().enumerate() {
        for (j, key) in keys.iter().enumerate() {
            fields.push(f(key, lqr.k_force[axle][j]));
        }
    }
    fields.push(f("controller.lqr.body_acc_wk", lqr.weights.body_acc_wk));
    if let Some(o) = &setup.observer {
        let spec = &o.spec;
        fields.extend([
            f(
                "controller.observer.body_acc_noise_mps2",
                spec.body_acc_noise_mps2,
            ),
            f(
                "controller.observer.deflection_noise_m",
                spec.deflection_noise_m,
            ),
            f(
                "controller.observer.wheel_acc_noise_mps2",
                spec.wheel_acc_noise_mps2,
            ),
            f("controller.observer.road_noise_m", spec.road_noise_m),
            f(
                "controller.observer.road_correlation_s",
                spec.road_correlation_s,
            ),
            // Exact for any seed below 2^53; a larger one still differs in its bits.
            f("controller.observer.seed", spec.seed as f64),
        ]);
    }
    fields
}

/// The fields of [`rig_fingerprint`], from a config.
pub fn rig_fields(cfg: &BenchConfig) -> Vec<FingerprintField> {
    rig_fields_of(&cfg.actuator.limits(), cfg.run.period_us as f64)
}

/// Everything that makes a remote controller compute something different from the
/// in-process one: gains, force limit (saturation and anti-windup), period, mode and error
/// signal, and for the state-feedback laws the designed gains and the observer settings
/// ([`controller_fields`]). Both sides compare it at the hello exchange, so a controller
/// started with another config is refused.
///
/// The slew limit is deliberately not in it: the controller never sees it (the runner's
/// command envelope applies it to every outgoing command, whatever the controller asks
/// for), so two configs that differ only in the slew limit compute the same requests.
/// It is in [`rig_fingerprint`], where it changes what the rig does.
pub fn controller_fingerprint(setup: &ModelSetup) -> u64 {
    fingerprint_of(1, &controller_fields(setup))
}

/// The rig's counterpart of [`controller_fingerprint`]: actuator limits and period.
pub fn rig_fingerprint(setup: &ModelSetup) -> u64 {
    fingerprint_of(2, &rig_fields_of(&setup.actuator, period_us_of(setup.dt_s)))
}

/// Explains a fingerprint mismatch: the first of `ours` whose value differs from
/// `theirs` (what the other side's hello carried, in the same order; it may carry fewer),
/// with both values. `None` if no carried value differs (an older peer, or a difference
/// in a field the sample had no room for).
pub fn first_difference(
    ours: &[FingerprintField],
    theirs: &[f64],
    here: &str,
    there: &str,
) -> Option<String> {
    ours.iter().zip(theirs).find_map(|(f, t)| {
        (f.value.to_bits() != t.to_bits()).then(|| {
            format!(
                "`{}` = {} {there}, {} {here}",
                f.key,
                FingerprintField::show(f.key, *t),
                FingerprintField::show(f.key, f.value)
            )
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ControlLawKind;

    fn fields(cfg: &BenchConfig) -> Vec<FingerprintField> {
        controller_fields(&cfg.model_setup().unwrap())
    }

    fn values(cfg: &BenchConfig) -> Vec<f64> {
        fields(cfg).iter().map(|f| f.value).collect()
    }

    fn lqr(observer: bool) -> BenchConfig {
        let mut cfg = BenchConfig::paper_default();
        cfg.controller.law = ControlLawKind::Lqr;
        if observer {
            cfg.controller.observer.kind = plant::ObserverKind::Kalman;
        }
        cfg
    }

    #[test]
    fn the_skyhook_fingerprint_has_the_nine_pid_fields_and_the_state_feedback_laws_more() {
        let sky = fields(&BenchConfig::paper_default());
        assert_eq!(sky.len(), 9);
        assert_eq!(sky[0].key, "controller.kp");
        let l = fields(&lqr(false));
        let g = fields(&lqr(true));
        // law, K (16), K_f (4), the Wk weight; the LQG adds its six observer settings.
        assert_eq!(
            (l.len(), g.len()),
            (9 + 1 + 16 + 4 + 1, 9 + 1 + 16 + 4 + 1 + 6)
        );
        assert_eq!(l[..9], sky[..]);
        assert_eq!(
            (l[9].key, l[9].value, g[9].value),
            ("controller.law", 1.0, 2.0)
        );
        let setup = lqr(false).model_setup().unwrap();
        let k = setup.lqr.unwrap().k;
        assert_eq!(l[10].value.to_bits(), k[0][0].to_bits());
        assert_eq!(l[10 + 8 + 5].value.to_bits(), k[1][5].to_bits());
        let mut passive = lqr(false);
        passive.controller.mode = ControllerMode::Passive;
        assert_eq!(
            fields(&passive).len(),
            9,
            "a passive run feeds nothing back"
        );
    }

    #[test]
    fn another_vehicle_changes_the_lqr_fingerprint_through_its_gain() {
        let a = lqr(false);
        let mut b = lqr(false);
        b.vehicle.sprung_mass_kg = Some(800.0);
        let (sa, sb) = (a.model_setup().unwrap(), b.model_setup().unwrap());
        assert_ne!(controller_fingerprint(&sa), controller_fingerprint(&sb));
        let why = first_difference(&fields(&a), &values(&b), "here", "there").unwrap();
        assert!(
            why.starts_with("`controller.lqr: designed K[front]"),
            "{why}"
        );
        let mut c = lqr(true);
        c.controller.observer.seed = 99;
        let why = first_difference(&fields(&lqr(true)), &values(&c), "here", "there").unwrap();
        assert_eq!(why, "`controller.observer.seed` = 99 there, 1 here");
        let why = first_difference(&fields(&lqr(false)), &values(&lqr(true)), "here", "there");
        assert_eq!(
            why.unwrap(),
            "`controller.law` = \"lqg\" there, \"lqr\" here"
        );
        // The comfort weight changes K too; the weight itself is a field.
        let mut w = lqr(false);
        w.controller.lqr.body_acc_wk = 1.0;
        let (pw, pl) = (w.model_setup().unwrap(), lqr(false).model_setup().unwrap());
        assert_ne!(controller_fingerprint(&pw), controller_fingerprint(&pl));
        let wf = fields(&w);
        assert_eq!(wf[30].key, "controller.lqr.body_acc_wk");
        assert_eq!((wf[30].value, fields(&lqr(false))[30].value), (1.0, 0.0));
    }

    #[test]
    fn a_mismatch_names_the_first_differing_key_and_both_values() {
        let ours = fields(&BenchConfig::paper_default());
        let mut other = BenchConfig::paper_default();
        other.controller.ki = 500.0;
        other.controller.error_signal = ErrorSignal::Absolute;
        assert_eq!(
            first_difference(&ours, &values(&other), "here", "in the controller").unwrap(),
            "`controller.ki` = 500 in the controller, 450 here"
        );
        other.controller.ki = 450.0;
        let theirs = values(&other);
        assert_eq!(
            first_difference(&ours, &theirs, "here", "there").unwrap(),
            "`controller.error_signal` = \"absolute\" there, \"relative\" here"
        );
        assert_eq!(first_difference(&ours, &theirs[..8], "a", "b"), None);
    }

    #[test]
    fn the_rig_fields_give_the_rig_fingerprint() {
        let mut cfg = BenchConfig::paper_default();
        cfg.run.period_us = 2000;
        let setup = cfg.model_setup().unwrap();
        assert_eq!(
            fingerprint_of(2, &rig_fields(&cfg)),
            rig_fingerprint(&setup)
        );
    }

    #[test]
    fn the_slew_limit_is_in_the_rig_fingerprint_only() {
        let a = BenchConfig::paper_default();
        let mut b = a.clone();
        b.actuator.max_slew_n_per_s = 100_000.0;
        let (sa, sb) = (a.model_setup().unwrap(), b.model_setup().unwrap());
        assert_eq!(controller_fingerprint(&sa), controller_fingerprint(&sb));
        assert_ne!(rig_fingerprint(&sa), rig_fingerprint(&sb));
    }
}
