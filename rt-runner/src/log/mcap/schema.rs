//! The JSON Schema of every channel (schema encoding `jsonschema`).

use serde_json::{json, Value};

use super::writer::Topic;

/// A float that may be `null` (written for NaN and ±∞).
fn number(description: &str) -> Value {
    json!({ "type": ["number", "null"], "description": description })
}

fn unsigned(description: &str) -> Value {
    json!({ "type": "integer", "minimum": 0, "description": description })
}

fn boolean(description: &str) -> Value {
    json!({ "type": "boolean", "description": description })
}

/// A closed object: every listed property required, no others allowed.
fn object(description: &str, properties: &[(&str, Value)]) -> Value {
    let props: serde_json::Map<String, Value> = properties
        .iter()
        .map(|(k, v)| ((*k).to_owned(), v.clone()))
        .collect();
    let required: Vec<&str> = properties.iter().map(|(k, _)| *k).collect();
    json!({
        "type": "object",
        "description": description,
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
}

/// Top-level schema: `object` plus `$schema` and `title` (the MCAP schema name).
fn top_level(title: &str, mut schema: Value) -> Value {
    schema["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    schema["title"] = json!(title);
    schema
}

fn counter_properties() -> Vec<(&'static str, Value)> {
    vec![
        ("cycles_written", unsigned("cycle records written so far")),
        ("faults_written", unsigned("fault records written so far")),
        (
            "can_frames_written",
            unsigned("CAN frame records written so far"),
        ),
        (
            "dropped",
            unsigned("records dropped so far (channel full or logger gone)"),
        ),
    ]
}

/// The schema of `topic`'s messages.
pub(super) fn schema_for(topic: Topic) -> Value {
    match topic {
        Topic::PlantState => plant_state(),
        Topic::RoadInput => road_input(),
        Topic::Controller => controller(),
        Topic::Actuator => actuator(),
        Topic::Timing => timing(),
        Topic::Fault => fault(),
        Topic::CanFrames => can_frame(),
        Topic::LoggerStatus => logger_status(),
        Topic::Summary => summary(),
        Topic::Params => params(),
    }
}

/// `/params`.
fn params() -> Value {
    let nullable_number = |d: &str| json!({ "type": ["number", "null"], "description": d });
    top_level(
        "halfcar_hil.ParamChange",
        object(
            "a live parameter set request (--live-tune), accepted or refused",
            &[
                (
                    "t_mono_ns",
                    unsigned("CLOCK_MONOTONIC time of the answer, ns"),
                ),
                (
                    "cycle",
                    json!({ "type": ["integer", "null"], "minimum": 0, "description": "the cycle the change took effect at (accepted) or the last cycle seen (refused); null: accepted but not yet taken by the loop as the run ended" }),
                ),
                (
                    "key",
                    json!({ "type": "string", "description": "the parameter as the client named it" }),
                ),
                (
                    "old",
                    nullable_number("the value in use before (null: not writable)"),
                ),
                (
                    "new",
                    nullable_number("the value asked for (null: not a number)"),
                ),
                (
                    "client",
                    json!({ "type": ["string", "null"], "description": "the client's address as the gate saw it" }),
                ),
                ("accepted", boolean("the change was applied")),
                (
                    "message",
                    json!({ "type": "string", "description": "why it was refused (the config validator's message); empty when accepted" }),
                ),
            ],
        ),
    )
}

/// The `cycle` property every per-cycle channel has.
fn cycle() -> (&'static str, Value) {
    ("cycle", unsigned("cycle index from 0"))
}

/// `/plant/state`.
fn plant_state() -> Value {
    top_level(
        "halfcar_hil.PlantState",
        object(
            "plant state at the start of the cycle",
            &[
                cycle(),
                ("sim_time_s", number("simulated time, s")),
                ("xc_m", number("body bounce, m (up positive)")),
                ("pitch_rad", number("body pitch, rad (nose-down positive)")),
                ("x1_m", number("front wheel hop, m")),
                ("x2_m", number("rear wheel hop, m")),
                ("xc_dot_mps", number("body bounce velocity, m/s")),
                ("pitch_rate_radps", number("pitch rate, rad/s")),
                ("x1_dot_mps", number("front wheel velocity, m/s")),
                ("x2_dot_mps", number("rear wheel velocity, m/s")),
                ("body_acc_mps2", number("body vertical acceleration, m/s^2")),
            ],
        ),
    )
}

/// `/road/input`.
fn road_input() -> Value {
    top_level(
        "halfcar_hil.RoadInput",
        object(
            "road heights under the tyres",
            &[
                cycle(),
                ("y1_m", number("front road input, m")),
                ("y2_m", number("rear road input, m")),
            ],
        ),
    )
}

/// `/controller`.
fn controller() -> Value {
    let corner = object(
        "one corner's controller internals",
        &[
            ("error_mps", number("error signal, m/s")),
            ("p_n", number("proportional term, N")),
            ("i_n", number("integral term, N")),
            ("d_n", number("filtered derivative term, N")),
            ("command_n", number("command after the safety envelope, N")),
        ],
    );
    top_level(
        "halfcar_hil.Controller",
        object(
            "controller internals per corner",
            &[cycle(), ("front", corner.clone()), ("rear", corner)],
        ),
    )
}

/// `/actuator`.
fn actuator() -> Value {
    let corner = object(
        "one actuator",
        &[
            ("commanded_n", number("force commanded this cycle, N")),
            ("measured_n", number("force measured and applied, N")),
            ("enabled", boolean("actuator enabled")),
        ],
    );
    top_level(
        "halfcar_hil.Actuator",
        object(
            "actuator forces per corner",
            &[
                cycle(),
                ("front", corner.clone()),
                ("rear", corner),
                (
                    "phase",
                    json!({
                        "type": "string",
                        "description": "bench lifecycle phase: connecting, ready, armed, active, holding, ramping_down, safe"
                    }),
                ),
            ],
        ),
    )
}

/// `/timing`.
fn timing() -> Value {
    top_level(
        "halfcar_hil.Timing",
        object(
            "timing of the cycle",
            &[
                cycle(),
                (
                    "t_mono_ns",
                    unsigned("CLOCK_MONOTONIC time of the scheduled wake-up, ns (log_time is this as wall time)"),
                ),
                (
                    "wake_latency_ns",
                    json!({ "type": "integer", "description": "actual minus scheduled wake-up, ns" }),
                ),
                (
                    "exec_ns",
                    unsigned("wake-up to end of the cycle's work, ns"),
                ),
                (
                    "period_ns",
                    unsigned("time since the previous wake-up, ns (0 on the first cycle)"),
                ),
                ("overrun", boolean("the cycle overran")),
            ],
        ),
    )
}

/// `/fault`.
fn fault() -> Value {
    top_level(
        "halfcar_hil.Fault",
        object(
            "a fault or safety event",
            &[
                ("t_mono_ns", unsigned("CLOCK_MONOTONIC time, ns")),
                ("cycle", unsigned("cycle at which the event was raised")),
                (
                    "kind",
                    json!({ "type": "string", "description": "machine-readable kind" }),
                ),
                (
                    "detail",
                    json!({ "type": "integer", "description": "free numeric detail (a trip's axle, -1 for none)" }),
                ),
                (
                    "value",
                    number("the measured value behind the event (null: none)"),
                ),
                ("limit", number("the limit it crossed (null: none)")),
            ],
        ),
    )
}

/// `/can/frames`.
fn can_frame() -> Value {
    top_level(
        "halfcar_hil.CanFrame",
        object(
            "a raw CAN frame",
            &[
                (
                    "t_mono_ns",
                    unsigned("CLOCK_MONOTONIC time of tx or rx, ns"),
                ),
                (
                    "id",
                    json!({ "type": "integer", "minimum": 0, "maximum": 2047, "description": "11-bit identifier" }),
                ),
                (
                    "dlc",
                    json!({ "type": "integer", "minimum": 0, "maximum": 15, "description": "data length code" }),
                ),
                (
                    "data",
                    json!({
                        "type": "array",
                        "items": { "type": "integer", "minimum": 0, "maximum": 255 },
                        "maxItems": 8,
                        "description": "payload: the first min(dlc, 8) bytes",
                    }),
                ),
                ("tx", boolean("transmitted by the runner (false: received)")),
            ],
        ),
    )
}

/// `/logger/status`.
fn logger_status() -> Value {
    top_level(
        "halfcar_hil.LoggerStatus",
        object(
            "logger counters, written before each periodic flush",
            &counter_properties(),
        ),
    )
}

/// `/summary`: the counters and the run's own summary.
fn summary() -> Value {
    let mut props = counter_properties();
    props.push((
        "run",
        json!({ "description": "run summary passed by the runner (any JSON)" }),
    ));
    let mut schema = object("end-of-run summary", &props);
    // Open, so the runner's summary can grow without a schema change here.
    schema["additionalProperties"] = json!(true);
    top_level("halfcar_hil.Summary", schema)
}
