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

pub(super) fn schema_for(topic: Topic) -> Value {
    let cycle = ("cycle", unsigned("cycle index from 0"));
    match topic {
        Topic::PlantState => top_level(
            "halfcar_hil.PlantState",
            object(
                "plant state at the start of the cycle",
                &[
                    cycle,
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
        ),
        Topic::RoadInput => top_level(
            "halfcar_hil.RoadInput",
            object(
                "road heights under the tyres",
                &[
                    cycle,
                    ("y1_m", number("front road input, m")),
                    ("y2_m", number("rear road input, m")),
                ],
            ),
        ),
        Topic::Controller => {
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
                    &[cycle, ("front", corner.clone()), ("rear", corner)],
                ),
            )
        }
        Topic::Actuator => {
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
                        cycle,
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
        Topic::Timing => top_level(
            "halfcar_hil.Timing",
            object(
                "timing of the cycle",
                &[
                    cycle,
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
        ),
        Topic::Fault => top_level(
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
        ),
        Topic::CanFrames => top_level(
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
        ),
        Topic::LoggerStatus => top_level(
            "halfcar_hil.LoggerStatus",
            object(
                "logger counters, written before each periodic flush",
                &counter_properties(),
            ),
        ),
        Topic::Summary => {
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
    }
}
