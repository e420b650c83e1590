//! `rt-runner run --live`: the Foxglove live view, end to end on loopback.
//!
//! A minimal client written here (tungstenite, the Foxglove WebSocket protocol by hand)
//! checks the advertisements, the read-only parameters, the token gate and the operator
//! stop; `live_node_client_*` runs the real client nobody here wrote
//! (`@foxglove/ws-protocol`'s `FoxgloveClient`, tests/ts/live-client.mjs) against a 10 s
//! run and compares what it received with the MCAP log.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod live_common;

use std::collections::HashMap;
use std::net::TcpStream;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use live_common::{
    config, free_port, node_json, read_log, same_json, spawn_node, ts_dir, wait_for, workdir,
};
use serde_json::{json, Value};
use tungstenite::client::IntoClientRequest;
use tungstenite::{Message, WebSocket};

fn spawn_run(log: &Path, port: u16, duration_s: &str, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args(["run", config().to_str().unwrap(), "--duration", duration_s])
        .args(["--json", "--log", log.to_str().unwrap()])
        .args(["--live", &format!("127.0.0.1:{port}")])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

type Ws = WebSocket<TcpStream>;

/// Connects with the SDK's subprotocol, retrying while the run starts (at most 10 s).
fn connect(url: &str) -> Result<Ws, tungstenite::Error> {
    let t0 = Instant::now();
    loop {
        let mut req = url.into_client_request().unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let host_port = url
            .trim_start_matches("ws://")
            .split(['/', '?'])
            .next()
            .unwrap()
            .to_owned();
        match TcpStream::connect(&host_port) {
            Ok(tcp) => {
                tcp.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
                return tungstenite::client(req, tcp)
                    .map(|(ws, _)| ws)
                    .map_err(|e| match e {
                        tungstenite::HandshakeError::Failure(e) => e,
                        tungstenite::HandshakeError::Interrupted(_) => {
                            tungstenite::Error::ConnectionClosed
                        }
                    });
            }
            Err(_) if t0.elapsed() < Duration::from_secs(10) => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(e) => return Err(tungstenite::Error::Io(e)),
        }
    }
}

/// What the minimal client saw.
#[derive(Default)]
struct Seen {
    /// topic → (channel id, schema as JSON).
    channels: HashMap<String, (u64, Value)>,
    /// service name → id.
    services: HashMap<String, u64>,
    /// subscription id → messages (JSON).
    messages: HashMap<u32, Vec<Value>>,
    /// subscription id → each message's `log_time` (ns).
    stamps: HashMap<u32, Vec<u64>>,
    /// Text messages by `op`.
    ops: Vec<Value>,
    /// Service call responses (call id → payload).
    responses: HashMap<u32, Value>,
}

impl Seen {
    fn take(&mut self, msg: Message) {
        match msg {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                match v["op"].as_str() {
                    Some("advertise") => {
                        for c in v["channels"].as_array().unwrap() {
                            let schema: Value =
                                serde_json::from_str(c["schema"].as_str().unwrap()).unwrap();
                            self.channels.insert(
                                c["topic"].as_str().unwrap().to_owned(),
                                (c["id"].as_u64().unwrap(), schema),
                            );
                        }
                    }
                    Some("advertiseServices") => {
                        for s in v["services"].as_array().unwrap() {
                            self.services.insert(
                                s["name"].as_str().unwrap().to_owned(),
                                s["id"].as_u64().unwrap(),
                            );
                        }
                    }
                    _ => {}
                }
                self.ops.push(v);
            }
            Message::Binary(b) => match b[0] {
                // messageData: sub id u32, timestamp u64, payload.
                0x01 => {
                    let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
                    let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
                    let v: Value = serde_json::from_slice(&b[13..]).unwrap();
                    self.messages.entry(sub).or_default().push(v);
                    self.stamps.entry(sub).or_default().push(t);
                }
                // serviceCallResponse: service id, call id, encoding length, encoding, payload.
                0x03 => {
                    let call = u32::from_le_bytes(b[5..9].try_into().unwrap());
                    let n = u32::from_le_bytes(b[9..13].try_into().unwrap()) as usize;
                    let v = serde_json::from_slice(&b[13 + n..]).unwrap_or(Value::Null);
                    self.responses.insert(call, v);
                }
                _ => {}
            },
            _ => {}
        }
    }

    /// Reads until `done` holds (at most `limit`).
    fn until(&mut self, ws: &mut Ws, limit: Duration, done: impl Fn(&Seen) -> bool) {
        let t0 = Instant::now();
        while !done(self) {
            assert!(t0.elapsed() < limit, "timed out; ops seen: {:?}", self.ops);
            match ws.read() {
                Ok(m) => self.take(m),
                Err(e) => panic!("read failed: {e}; ops seen: {:?}", self.ops),
            }
        }
    }
}

fn subscribe(ws: &mut Ws, subs: &[(u32, u64)]) {
    let subs: Vec<Value> = subs
        .iter()
        .map(|(id, ch)| json!({ "id": id, "channelId": ch }))
        .collect();
    ws.send(Message::text(
        json!({ "op": "subscribe", "subscriptions": subs }).to_string(),
    ))
    .unwrap();
}

fn call_service(ws: &mut Ws, service: u64, call: u32) {
    let mut b = vec![0x02];
    b.extend((service as u32).to_le_bytes());
    b.extend(call.to_le_bytes());
    b.extend(4u32.to_le_bytes());
    b.extend(b"json");
    b.extend(b"{}");
    ws.send(Message::binary(b)).unwrap();
}

/// The MCAP channel schemas by topic.
fn log_schemas(path: &Path) -> HashMap<String, Value> {
    let bytes = std::fs::read(path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().unwrap();
            (c.topic.clone(), serde_json::from_slice(&s.data).unwrap())
        })
        .collect()
}

/// The stop ends the run with the ramp: after `from_cycle` each command moves at most
/// the slew limit per cycle toward zero and the last row is zero and disabled.
fn assert_ramped_to_zero(actuator: &[Value], from_cycle: u64) {
    let rows: Vec<&Value> = actuator
        .iter()
        .filter(|v| v["cycle"].as_u64().unwrap() >= from_cycle)
        .collect();
    assert!(rows.len() > 1, "rows after the stop: {}", rows.len());
    for corner in ["front", "rear"] {
        let mut prev = rows[0][corner]["commanded_n"].as_f64().unwrap();
        for r in &rows[1..] {
            let f = r[corner]["commanded_n"].as_f64().unwrap();
            assert!(f.abs() <= 5000.0, "{corner}: {f} N");
            assert!(
                (f - prev).abs() <= 200.0 + 1e-6,
                "{corner}: slew {}",
                f - prev
            );
            prev = f;
        }
        let last = rows.last().unwrap();
        assert_eq!(last[corner]["commanded_n"].as_f64(), Some(0.0));
        assert_eq!(last[corner]["enabled"].as_bool(), Some(false));
    }
}

#[test]
fn channels_parameters_and_the_stop_service_over_the_live_view() {
    let dir = workdir("stop");
    let log = dir.join("run.mcap");
    let port = free_port();
    let child = spawn_run(&log, port, "8", &[]);
    let mut ws = connect(&format!("ws://127.0.0.1:{port}")).expect("connect to the live view");
    let local = ws.get_ref().local_addr().unwrap();
    let mut seen = Seen::default();
    let topics = [
        "/plant/state",
        "/road/input",
        "/controller",
        "/actuator",
        "/timing",
        "/fault",
        "/bench/status",
        "/actuator/envelope",
        "/plant/state/envelope",
    ];
    seen.until(&mut ws, Duration::from_secs(10), |s| {
        topics.iter().all(|t| s.channels.contains_key(*t)) && s.services.contains_key("/bench/stop")
    });
    let ch = |t: &str| seen.channels[t].0;
    subscribe(
        &mut ws,
        &[
            (1, ch("/actuator")),
            (2, ch("/bench/status")),
            (3, ch("/fault")),
        ],
    );
    // Wait until the bench is active and forces are commanded.
    seen.until(&mut ws, Duration::from_secs(10), |s| {
        s.messages.get(&2).is_some_and(|m| {
            m.last()
                .is_some_and(|v| v["phase"] == "active" && v["cycles_seen"].as_u64() > Some(300))
        })
    });

    // The live log_time is the file's: ns since the Unix epoch, so it is near the wall
    // clock now (a monotonic stamp would be some minutes after boot, i.e. 1970).
    let now_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    for sub in [1, 2] {
        let t = *seen.stamps[&sub].last().unwrap();
        assert!(
            t.abs_diff(now_ns) < 5_000_000_000,
            "subscription {sub}: live log_time {t} ns is not the wall clock ({now_ns} ns)"
        );
    }

    // Parameters: the config is readable, and a write is refused with a message.
    ws.send(Message::text(
        json!({ "op": "getParameters", "parameterNames": [], "id": "g1" }).to_string(),
    ))
    .unwrap();
    seen.until(&mut ws, Duration::from_secs(5), |s| {
        s.ops
            .iter()
            .any(|o| o["op"] == "parameterValues" && o["id"] == "g1")
    });
    let values = seen
        .ops
        .iter()
        .find(|o| o["op"] == "parameterValues" && o["id"] == "g1")
        .unwrap()["parameters"]
        .clone();
    let kp = values
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "config.controller.kp")
        .unwrap_or_else(|| panic!("config.controller.kp in {values}"));
    assert_eq!(kp["value"].as_f64(), Some(1200.0));
    ws.send(Message::text(
        json!({ "op": "setParameters", "parameters": [{ "name": "config.controller.kp", "value": 99999.0 }], "id": "s1" })
            .to_string(),
    ))
    .unwrap();
    seen.until(&mut ws, Duration::from_secs(5), |s| {
        s.ops.iter().any(|o| o["op"] == "status")
            && s.ops
                .iter()
                .any(|o| o["op"] == "parameterValues" && o["id"] == "s1")
    });
    let status = seen.ops.iter().find(|o| o["op"] == "status").unwrap();
    assert!(
        status["message"].as_str().unwrap().contains("read-only"),
        "{status}"
    );
    let after = seen
        .ops
        .iter()
        .find(|o| o["op"] == "parameterValues" && o["id"] == "s1")
        .unwrap();
    assert_eq!(
        after["parameters"][0]["value"].as_f64(),
        Some(1200.0),
        "{after}"
    );

    // The stop.
    call_service(&mut ws, seen.services["/bench/stop"], 7);
    seen.until(&mut ws, Duration::from_secs(5), |s| {
        s.responses.contains_key(&7)
    });
    assert_eq!(seen.responses[&7]["stopping"], true);
    // /fault carries the operator stop live too.
    seen.until(&mut ws, Duration::from_secs(5), |s| {
        s.messages
            .get(&3)
            .is_some_and(|m| m.iter().any(|f| f["kind"] == "operator_stop"))
    });
    let (code, report, stderr) = wait_for(child, Duration::from_secs(20));
    assert_eq!(code, 130, "an operator stop exits like SIGINT: {stderr}");
    assert_eq!(report["end_reason"], "stopped", "{stderr}");
    let trips: Vec<&str> = report["trips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["reason"].as_str().unwrap())
        .collect();
    assert_eq!(trips, ["operator_stop"]);
    assert!(
        report["cycles"].as_u64().unwrap() < 7000,
        "stopped early: {report}"
    );

    let msgs = read_log(&log);
    let fault = msgs["/fault"]
        .iter()
        .find(|f| f["kind"] == "operator_stop")
        .expect("operator_stop in /fault");
    let stop_cycle = fault["cycle"].as_u64().unwrap();
    let summary = &msgs["/summary"][0]["run"];
    assert_eq!(
        summary["live"]["operator_stop"]["client"],
        local.to_string(),
        "the client's address: {summary}"
    );
    assert_eq!(summary["live"]["clients"][0]["addr"], local.to_string());
    assert_eq!(summary["trips"][0]["reason"], "operator_stop");
    assert_eq!(summary["live"]["refused_parameter_sets"], 1);
    assert_ramped_to_zero(&msgs["/actuator"], stop_cycle);

    // The live channels carry the log's schemas.
    let schemas = log_schemas(&log);
    for t in [
        "/plant/state",
        "/road/input",
        "/controller",
        "/actuator",
        "/timing",
        "/fault",
    ] {
        assert_eq!(
            seen.channels[t].1, schemas[t],
            "{t}: the live schema is the log's"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_token_is_required_before_anything_is_advertised() {
    let dir = workdir("token");
    let token_file = dir.join("token");
    std::fs::write(&token_file, "0123456789abcdef-live\n").unwrap();
    let log = dir.join("run.mcap");
    let port = free_port();
    let child = spawn_run(
        &log,
        port,
        "3",
        &["--live-token-file", token_file.to_str().unwrap()],
    );
    let url = format!("ws://127.0.0.1:{port}");
    // A reset (not a refusal, not an admission) is retried a few times: it was seen once,
    // in a full suite run, on the first connection while the run was starting. Any
    // admission fails at once, and every attempt's error is in the message.
    let mut errors = Vec::new();
    loop {
        match connect(&url) {
            Err(tungstenite::Error::Http(r)) => {
                assert_eq!(r.status(), 401);
                break;
            }
            Err(tungstenite::Error::Io(e)) if errors.len() < 3 => {
                errors.push(e.to_string());
                std::thread::sleep(Duration::from_millis(300));
            }
            Err(e) => panic!("expected a 401, got {e} (after {errors:?})"),
            Ok(_) => panic!("a client without the token was admitted"),
        }
    }
    if !errors.is_empty() {
        eprintln!("the token check answered 401 after {errors:?}");
    }
    match connect(&format!("{url}/?token=wrong-token-0123456")) {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 401),
        other => panic!("expected a 401, got {:?}", other.map(|_| ())),
    }
    let mut ws = connect(&format!("{url}/?token=0123456789abcdef-live")).expect("with the token");
    let mut seen = Seen::default();
    seen.until(&mut ws, Duration::from_secs(10), |s| {
        s.channels.contains_key("/bench/status")
    });
    drop(ws);
    let (code, report, stderr) = wait_for(child, Duration::from_secs(20));
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(report["end_reason"], "completed");
    std::fs::remove_dir_all(&dir).ok();

    // A non-loopback address is refused before anything runs (nothing is bound).
    let out = Command::new(env!("CARGO_BIN_EXE_rt-runner"))
        .args([
            "run",
            config().to_str().unwrap(),
            "--duration",
            "1",
            "--no-log",
        ])
        .args(["--live", "0.0.0.0:1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--live-public"), "{err}");
}

#[test]
fn a_client_that_never_reads_costs_the_loop_nothing() {
    let dir = workdir("stall");
    let log = dir.join("run.mcap");
    let port = free_port();
    let child = spawn_run(&log, port, "4", &[]);
    let mut ws = connect(&format!("ws://127.0.0.1:{port}")).expect("connect");
    let mut seen = Seen::default();
    seen.until(&mut ws, Duration::from_secs(10), |s| {
        s.channels.contains_key("/bench/status")
    });
    let subs: Vec<(u32, u64)> = seen
        .channels
        .values()
        .enumerate()
        .map(|(i, (id, _))| (i as u32 + 1, *id))
        .collect();
    subscribe(&mut ws, &subs);
    // From here on the client reads nothing until the run has ended. Meanwhile the
    // runner's resident memory is sampled every 200 ms after its first second.
    let rss = rss_sampler(child.id());
    let (code, report, stderr) = wait_for(child, Duration::from_secs(20));
    let rss_kib = rss.join().unwrap();
    assert!(rss_kib.len() >= 5, "too few RSS samples: {rss_kib:?}");
    let spread_kib = rss_kib.iter().max().unwrap() - rss_kib.iter().min().unwrap();
    process_note(&format!(
        "stalled client: runner RSS spread {spread_kib} KiB over {} samples",
        rss_kib.len()
    ));
    assert!(
        spread_kib <= 2 * 1024,
        "a stalled client grew the runner's memory by {spread_kib} KiB (bound 2 MiB): {rss_kib:?}"
    );
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(report["end_reason"], "completed");
    assert_eq!(report["log"]["dropped"], 0, "the log lost nothing");
    let cycles = report["timing"]["cycles"].as_u64().unwrap();
    let overruns = report["timing"]["overruns"].as_u64().unwrap_or(0);
    // Loose: a stalled client must not make the loop late (a strict ratio is a benchmark).
    assert!(
        overruns * 100 <= cycles,
        "{overruns} overruns in {cycles} cycles"
    );
    let msgs = read_log(&log);
    let live = &msgs["/summary"][0]["run"]["live"];
    assert_eq!(live["clients"].as_array().unwrap().len(), 1, "{live}");
    drop(ws);
    std::fs::remove_dir_all(&dir).ok();
}

/// The test's own progress line (stderr, kept by the harness with `--nocapture`).
fn process_note(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// Samples `pid`'s VmRSS (KiB) every 200 ms, from 1 s after the call until the process
/// is gone.
fn rss_sampler(pid: u32) -> std::thread::JoinHandle<Vec<u64>> {
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(1));
        let mut out = Vec::new();
        while let Ok(status) = std::fs::read_to_string(format!("/proc/{pid}/status")) {
            let Some(kib) = status
                .lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            else {
                // A zombie has no VmRSS: the run is over.
                break;
            };
            out.push(kib);
            std::thread::sleep(Duration::from_millis(200));
        }
        out
    })
}

/// The real client: `@foxglove/ws-protocol`'s FoxgloveClient in Node
/// (tests/ts/live-client.mjs; `scripts/install-test-deps.sh` installs its modules).
#[test]
fn live_node_client_sees_the_logs_values_and_stops_the_run() {
    ts_dir(); // the npm modules, checked before the run starts
    let dir = workdir("node");
    let log = dir.join("run.mcap");
    let port = free_port();
    let child = spawn_run(&log, port, "10", &[]);
    // Stop after 6 s of the active phase: the run is 10 s of road.
    let node = spawn_node(
        "live-client.mjs",
        &[&format!("ws://127.0.0.1:{port}"), "6", "40"],
    );
    let (code, report, stderr) = wait_for(child, Duration::from_secs(40));
    let seen = node_json(node);
    assert_eq!(code, 130, "stopped by the operator: {stderr}");
    assert_eq!(
        seen["stop_response"]["stopping"], true,
        "{}",
        seen["stop_response"]
    );
    assert!(
        seen["closed"].as_bool().unwrap(),
        "the server closed at the end"
    );
    assert_eq!(report["trips"][0]["reason"], "operator_stop");

    let log_msgs = read_log(&log);
    let summary = &log_msgs["/summary"][0]["run"];
    assert_eq!(summary["trips"][0]["reason"], "operator_stop");
    let window = summary["live"]["window_cycles"].as_u64().unwrap();
    assert_eq!(window, 10, "1 kHz at the default 100 Hz");
    let topics = [
        "/plant/state",
        "/road/input",
        "/controller",
        "/actuator",
        "/timing",
    ];
    for topic in topics {
        let live = seen["messages"][topic].as_array().unwrap();
        assert!(!live.is_empty(), "{topic}: nothing received");
        let by_cycle: HashMap<u64, &Value> = log_msgs[topic]
            .iter()
            .map(|v| (v["cycle"].as_u64().unwrap(), v))
            .collect();
        // Every live message is the log's message of the same cycle, byte for byte in value.
        for v in live {
            let c = v["cycle"].as_u64().unwrap();
            let logged = by_cycle
                .get(&c)
                .unwrap_or_else(|| panic!("{topic}: cycle {c} not in the log"));
            assert!(same_json(v, logged), "{topic} cycle {c}: {v} vs {logged}");
        }
        // ≥ 95 % of the windows that ended while the client was subscribed.
        let first = live[0]["cycle"].as_u64().unwrap();
        let last = live.last().unwrap()["cycle"].as_u64().unwrap();
        let expected = (first..=last).filter(|c| (c + 1) % window == 0).count();
        assert!(
            live.len() * 100 >= expected * 95,
            "{topic}: {} of {expected} decimated messages",
            live.len()
        );
        assert!(expected > 500, "{topic}: only {expected} windows watched");
        // The envelope holds the window's extremes around the published sample.
        let env = seen["messages"][format!("{topic}/envelope")]
            .as_array()
            .unwrap();
        assert!(
            env.len() * 100 >= expected * 95,
            "{topic}/envelope: {}",
            env.len()
        );
    }
    // The spike check on real data: each envelope's max of |body acceleration| equals
    // the largest in the log over its window.
    let state_by_cycle: HashMap<u64, f64> = log_msgs["/plant/state"]
        .iter()
        .map(|v| {
            (
                v["cycle"].as_u64().unwrap(),
                v["body_acc_mps2"].as_f64().unwrap(),
            )
        })
        .collect();
    for e in seen["messages"]["/plant/state/envelope"]
        .as_array()
        .unwrap()
    {
        let (c0, c1) = (
            e["min"]["cycle"].as_u64().unwrap(),
            e["max"]["cycle"].as_u64().unwrap(),
        );
        let window_max = (c0..=c1)
            .map(|c| state_by_cycle[&c])
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(e["max"]["body_acc_mps2"].as_f64(), Some(window_max), "{e}");
    }
    // /bench/status: 10 Hz, and the phase sequence of a stopped run.
    let status = seen["messages"]["/bench/status"].as_array().unwrap();
    assert!(status.len() >= 50, "{} status messages", status.len());
    let last = status.last().unwrap();
    let phases: Vec<&str> = last["phases_seen"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_str().unwrap())
        .collect();
    // The same sequence as the log's own phases, ending in the safe state.
    let mut logged: Vec<&str> = Vec::new();
    for v in &log_msgs["/actuator"] {
        let p = v["phase"].as_str().unwrap();
        if logged.last() != Some(&p) {
            logged.push(p);
        }
    }
    assert_eq!(phases, logged, "the phase sequence");
    assert!(
        phases.contains(&"active") && phases.last() == Some(&"safe"),
        "{phases:?}"
    );
    assert!(
        status.iter().any(|s| s["phase"] == "active"),
        "the status showed the active phase while it lasted"
    );
    assert!(
        last["trips"]
            .as_array()
            .unwrap()
            .contains(&json!("operator_stop")),
        "{last}"
    );
    assert!(last["force_share_max"].as_f64().unwrap() > 0.0, "{last}");
    std::fs::remove_dir_all(&dir).ok();
}
