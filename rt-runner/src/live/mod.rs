//! The live view of a run (`rt-runner run --live`): a Foxglove WebSocket server (the
//! official `foxglove` SDK, what Foxglove's app and `@foxglove/ws-protocol` speak).
//!
//! | file | what |
//! | --- | --- |
//! | `mod.rs` | [`LiveOptions`], [`LiveView`]: the server, the stop service, the parameters |
//! | `tap.rs` | [`LiveTap`]: decimation with min/max envelopes, `/bench/status` |
//! | `gate.rs` | the front door: token check, client addresses, bounded per-client queues |
//! | `tls.rs` | `--live-tls-cert`/`--live-tls-key`: TLS terminated at the gate (`wss://`) |
//! | `tune.rs` | `--live-tune`'s whitelist, its check, the lock-free hand-off to the loop |
//!
//! # Threads
//!
//! Nothing here runs on the real-time thread. The loop's hand-off stays the logger's
//! bounded, non-blocking push; the [`LiveTap`] runs on the logger thread after each
//! record is written ([`crate::log::mcap::RecordTap`]); the SDK runs on its own tokio
//! runtime; the gate on its own threads. A client can therefore slow the live view, never
//! the loop or the log.
//!
//! # Channels
//!
//! The log's own topics and JSON schemas, decimated to `--live-rate-hz`: `/plant/state`,
//! `/road/input`, `/controller`, `/actuator`, `/timing`, each with a `TOPIC/envelope`
//! (the window's min and max, see `tap.rs`); `/fault` (every record); `/bench/status` at
//! 10 Hz. `bench-configs/foxglove-layout.json` therefore works live and on a file.
//!
//! # What a client can do
//!
//! Subscribe, read the parameters (the config; read-only unless `--live-tune`), and call
//! `/bench/stop`, which requests the same safe ramp as SIGINT and is recorded as the trip
//! `operator_stop` with the client's address. With `--live-tune` (which needs a token) the
//! short whitelist of [`tune::WRITABLE`] can be set: gains, an output scale, and limits
//! that may only be tightened; every set request, accepted or refused, is written to
//! `/params` (log and live). Nothing received over the socket can arm, enable or raise a
//! limit: there is no code path for it. See docs/safety.md, "The live view: threat
//! model".

mod gate;
mod params;
mod tap;
mod tls;
pub mod tune;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use foxglove::websocket::service::{Request, Service, ServiceSchema};
use foxglove::websocket::{Capability, Client, Parameter, ParameterValue, ServerListener, Status};
use foxglove::{ChannelBuilder, Context, RawChannel, Schema, WebSocketServer};
use serde_json::{json, Value};

use crate::log::mcap::{
    schema_of, LogSink, PER_CYCLE_TOPICS, TOPIC_FAULT, TOPIC_PARAMS, TOPIC_PLANT_STATE,
    TOPIC_TIMING,
};
use crate::log::record::{FaultRecord, InlineText, LogMessage, ParamRecord};
use crate::rt::clock::monotonic_now_ns;
use crate::supervisor::TripReason;

pub use self::gate::{ClientStats, GateOptions};
pub use self::tap::LiveTap;
pub use self::tls::load_server_config;

/// Default `--live` address: loopback only.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// Default `--live-rate-hz`.
pub const DEFAULT_RATE_HZ: f64 = 100.0;
/// `/bench/status` period, ns (10 Hz).
pub const STATUS_PERIOD_NS: u64 = 100_000_000;
/// Topic of the 10 Hz bench status.
pub const TOPIC_BENCH_STATUS: &str = "/bench/status";
/// The operator-stop service.
pub const STOP_SERVICE: &str = "/bench/stop";
/// Messages the SDK queues for one client between the gate and it. The gate drains that
/// queue at once, so the bound that matters is the gate's (`GateOptions::queue_frames`).
const SDK_BACKLOG: usize = 1024;

/// How to serve the live view.
#[derive(Clone, Debug)]
pub struct LiveOptions {
    /// Where clients connect (`--live ADDR`).
    pub addr: SocketAddr,
    /// Published samples per second on each per-cycle topic (`--live-rate-hz`).
    pub rate_hz: f64,
    /// The gate's options: token, client limit, queue bound.
    pub gate: GateOptions,
    /// `--live-tune`: the whitelist is writable (needs a token, see [`LiveOptions::check`]).
    pub tune: bool,
}

impl LiveOptions {
    /// Refuses `--live-tune` without a token: writing to a running rig needs one, even on
    /// loopback.
    ///
    /// # Errors
    /// [`LiveError::Invalid`], naming both flags.
    pub fn check(&self) -> Result<(), LiveError> {
        if self.tune && self.gate.token.is_none() {
            return Err(LiveError::Invalid(
                "--live-tune needs --live-token-file: parameters are never writable without a token".into(),
            ));
        }
        Ok(())
    }
}

/// Parameters in one set request, at most: more are refused.
const MAX_SET_PARAMETERS: usize = 16;

/// Why the live view could not start; names the flag.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The options are inconsistent (a public address without `--live-public`…).
    #[error("{0}")]
    Invalid(String),
    /// The address could not be bound.
    #[error("--live {addr}: cannot listen: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// The SDK's server did not start.
    #[error("--live: the Foxglove server did not start: {0}")]
    Sdk(String),
}

/// An operator stop as recorded: who asked and when.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct OperatorStop {
    /// The client's address as the gate saw it, or `client N` if the gate did not see the
    /// call (it always does in a run; kept for robustness).
    pub client: String,
    /// The SDK's id of the client.
    pub client_id: u32,
    /// The last cycle the live view had seen when the request arrived.
    pub cycle: u64,
}

/// State shared by the tap (logger thread), the SDK's handlers and the gate.
#[derive(Debug, Default)]
pub(crate) struct LiveShared {
    /// Last cycle the tap saw.
    pub(crate) cycle: AtomicU64,
    /// Messages published (all channels).
    pub(crate) published: AtomicU64,
    /// Connected clients (through the gate).
    pub(crate) clients: AtomicU64,
    /// The logger's drop count at the last status.
    pub(crate) log_dropped: AtomicU64,
    /// Set parameter requests refused.
    pub(crate) refused_sets: AtomicU64,
    /// The first operator stop.
    stop: Mutex<Option<OperatorStop>>,
    /// The address of the last client whose stop call the gate forwarded.
    pub(crate) last_stop_caller: Mutex<Option<SocketAddr>>,
    /// The address of the last client whose setParameters the gate forwarded.
    pub(crate) last_set_caller: Mutex<Option<SocketAddr>>,
    /// One entry per client the gate admitted.
    pub(crate) client_stats: Mutex<Vec<Arc<ClientStats>>>,
    /// Connections whose TLS handshake failed (with `--live-tls-cert`).
    pub(crate) tls_failures: tls::TlsFailures,
}

impl LiveShared {
    pub(crate) fn stop_requested(&self) -> bool {
        self.stop.lock().is_ok_and(|s| s.is_some())
    }

    /// Messages the gate dropped for slow clients, all clients together.
    pub(crate) fn dropped_total(&self) -> u64 {
        self.client_stats.lock().map_or(0, |v| {
            v.iter()
                .map(|c| c.dropped.load(Ordering::Relaxed))
                .sum::<u64>()
        })
    }
}

/// The running live view: the SDK's server behind the gate. Dropping it stops both.
pub struct LiveView {
    addr: SocketAddr,
    /// The gate speaks TLS (`wss://`).
    tls: bool,
    shared: Arc<LiveShared>,
    server: Option<foxglove::WebSocketServerHandle>,
    gate: Option<gate::Gate>,
    window_cycles: u64,
    /// `--live-tune`: the hand-off the loop reads.
    tune_slot: Option<Arc<tune::TuneSlot>>,
    /// The channels' context: the SDK holds it weakly, so it lives as long as the view.
    _ctx: Arc<Context>,
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

/// The server's listener: the parameters, read-only or (`--live-tune`) the whitelist
/// writable.
struct Listener {
    shared: Arc<LiveShared>,
    /// The config's parameters (never writable).
    params: Vec<Parameter>,
    /// The writable values; set requests go through it only with `--live-tune`.
    tuner: Mutex<tune::Tuner>,
    tune: bool,
    /// `/params` goes to the log (and from there to the live view).
    sink: LogSink,
}

/// A float parameter.
fn float_param(name: &str, v: f64) -> Parameter {
    Parameter {
        name: name.to_owned(),
        r#type: None,
        value: Some(ParameterValue::Float64(v)),
    }
}

impl Listener {
    /// Every parameter served: the config's, then the [`tune::WRITABLE`] values in use.
    fn all(&self) -> Vec<Parameter> {
        let current = self.tuner.lock().map(|t| t.current()).ok();
        let mut out = self.params.clone();
        if let Some(c) = current {
            for key in tune::WRITABLE {
                if let Some(v) = c.get(key) {
                    out.push(float_param(key, v));
                }
            }
        }
        out
    }

    /// One set of `p` while `admitted` (the request's rate check): applied through the
    /// tuner, or refused. Returns the `/params` record; the message is for the client.
    fn set_one(
        &self,
        tuner: &mut tune::Tuner,
        admitted: &Result<(), String>,
        p: &Parameter,
        client: Option<SocketAddr>,
    ) -> (ParamRecord, String) {
        let value = match &p.value {
            Some(ParameterValue::Float64(f)) => Some(*f),
            Some(ParameterValue::Integer(i)) => Some(*i as f64),
            _ => None,
        };
        let old = tuner.current().get(&p.name);
        let result = match (admitted, value) {
            (Err(m), _) => Err((m.clone(), format!("{}: {m}", p.name))),
            (Ok(()), None) => {
                let m = "expected a number".to_owned();
                Err((m.clone(), format!("{}: {m}", p.name)))
            }
            (Ok(()), Some(v)) => tuner.set(&p.name, v).map_err(|e| {
                let full = e.to_string();
                // The record names the key asked for; a message about another key (a
                // safety margin that no longer fits under a tightened limit) names it.
                let logged = if e.key == p.name {
                    e.message.clone()
                } else {
                    full.strip_prefix("config error: ")
                        .unwrap_or(&full)
                        .to_owned()
                };
                (logged, full)
            }),
        };
        let mut rec = ParamRecord {
            t_mono_ns: monotonic_now_ns(),
            cycle: Some(self.shared.cycle.load(Ordering::Relaxed)),
            key: InlineText::new(&p.name),
            old,
            new: value,
            client,
            accepted: false,
            message: InlineText::default(),
        };
        let answer = match result {
            Ok(applied) => {
                rec.accepted = true;
                rec.cycle = applied.cycle;
                format!(
                    "{} = {} (was {}), from cycle {}",
                    p.name,
                    value.unwrap_or(f64::NAN),
                    applied.old,
                    applied
                        .cycle
                        .map_or_else(|| "(not yet taken)".to_owned(), |c| c.to_string())
                )
            }
            Err((message, answer)) => {
                rec.message = InlineText::new(&message);
                answer
            }
        };
        (rec, answer)
    }
}

#[allow(deprecated)] // The SDK's ParameterHandler is async-shaped; these two suffice here.
impl ServerListener for Listener {
    fn on_get_parameters(
        &self,
        _client: Client,
        names: Vec<String>,
        _request_id: Option<&str>,
    ) -> Vec<Parameter> {
        self.all()
            .into_iter()
            .filter(|p| names.is_empty() || names.contains(&p.name))
            .collect()
    }

    /// Each parameter is checked and applied in turn; every one, accepted or refused, is
    /// written to `/params`; a refusal is answered with an error status naming the key and
    /// the validator's message. The answer holds the values in use afterwards.
    fn on_set_parameters(
        &self,
        client: Client,
        parameters: Vec<Parameter>,
        _request_id: Option<&str>,
    ) -> Vec<Parameter> {
        let caller = self.shared.last_set_caller.lock().ok().and_then(|a| *a);
        let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
        if let Ok(mut tuner) = self.tuner.lock() {
            let admitted = if !self.tune {
                Err("refused: parameters are read-only in this run (writable only with --live-tune and --live-token-file)".to_owned())
            } else if parameters.len() > MAX_SET_PARAMETERS {
                Err(format!(
                    "refused: at most {MAX_SET_PARAMETERS} parameters per request"
                ))
            } else {
                tuner.admit(Instant::now())
            };
            for p in parameters.iter().take(MAX_SET_PARAMETERS) {
                let (rec, answer) = self.set_one(&mut tuner, &admitted, p, caller);
                if rec.accepted {
                    client.send_status(Status::info(answer));
                } else {
                    self.shared.refused_sets.fetch_add(1, Ordering::Relaxed);
                    client.send_status(Status::error(answer));
                }
                // Not the real-time thread: a full hand-off counts a drop like any other.
                self.sink.push(LogMessage::Param(rec));
            }
        }
        // The answer is the values in use now (unchanged where refused).
        self.on_get_parameters(client, names, None)
    }
}

impl LiveView {
    /// Starts the SDK's server on a loopback port and the gate on `opts.addr`, and
    /// returns the view and the tap to hand to the logger
    /// ([`crate::log::mcap::PendingLog::start_with_tap`]). `sink` receives the
    /// `operator_stop` record. `period_ns` and `force_limit_n` are the run's.
    ///
    /// # Errors
    /// [`LiveError`], naming the flag: a non-loopback address without `--live-public` and
    /// a token, an address in use, an SDK failure.
    pub fn start(
        opts: &LiveOptions,
        cfg: &crate::config::BenchConfig,
        sink: LogSink,
    ) -> Result<(LiveView, LiveTap), LiveError> {
        opts.gate.check(opts.addr)?;
        opts.check()?;
        if !(opts.rate_hz.is_finite() && opts.rate_hz > 0.0) {
            return Err(LiveError::Invalid(format!(
                "--live-rate-hz {}: expected a rate above 0 Hz",
                opts.rate_hz
            )));
        }
        let period_ns = cfg.run.period_us * 1000;
        let cycle_hz = 1e9 / period_ns as f64;
        let window_cycles = (cycle_hz / opts.rate_hz).round().max(1.0) as u64;
        let shared = Arc::new(LiveShared::default());
        // Bind the public side first: an address in use is refused before anything starts.
        let listener =
            std::net::TcpListener::bind(opts.addr).map_err(|source| LiveError::Bind {
                addr: opts.addr,
                source,
            })?;
        let addr = listener.local_addr().map_err(|source| LiveError::Bind {
            addr: opts.addr,
            source,
        })?;
        let ctx = Context::new();
        let channels = make_channels(&ctx)?;
        let tune_slot = Arc::new(tune::TuneSlot::default());
        let stop_shared = Arc::clone(&shared);
        let stop_sink = sink.clone();
        let stop = Service::builder(STOP_SERVICE, ServiceSchema::new("halfcar_hil.Stop"))
            .handler_fn(move |req: Request| -> Result<&'static [u8], String> {
                operator_stop(&stop_shared, &stop_sink, u32::from(req.client_id()));
                Ok(br#"{"stopping":true,"action":"safe ramp to zero, then disable"}"#)
            });
        let server = WebSocketServer::new()
            .context(&ctx)
            .name(concat!("halfcar-hil rt-runner ", env!("CARGO_PKG_VERSION")))
            .bind("127.0.0.1", 0)
            .capabilities([Capability::Services, Capability::Parameters])
            .supported_encodings(["json"])
            .services([stop])
            .message_backlog_size(SDK_BACKLOG)
            .listener(Arc::new(Listener {
                shared: Arc::clone(&shared),
                params: params::config_parameters(cfg),
                tuner: Mutex::new(tune::Tuner::new(cfg, Arc::clone(&tune_slot))),
                tune: opts.tune,
                sink,
            }))
            .start_blocking()
            .map_err(|e| LiveError::Sdk(e.to_string()))?;
        let inner = SocketAddr::from(([127, 0, 0, 1], server.port()));
        let gate = gate::Gate::start(listener, inner, opts.gate.clone(), Arc::clone(&shared))
            .map_err(|e| LiveError::Sdk(format!("the gate did not start: {e}")))?;
        let force_limit_n = cfg.actuator.max_force_n;
        let tap = LiveTap::new(
            channels,
            Arc::clone(&shared),
            window_cycles,
            period_ns,
            force_limit_n,
        );
        Ok((
            LiveView {
                addr,
                tls: opts.gate.tls.is_some(),
                shared,
                server: Some(server),
                gate: Some(gate),
                window_cycles,
                tune_slot: opts.tune.then_some(tune_slot),
                _ctx: ctx,
            },
            tap,
        ))
    }

    /// The address clients connect to (the bound one: port 0 is resolved).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL clients open: `wss://` with `--live-tls-cert`, `ws://` without.
    pub fn url(&self) -> String {
        url(self.addr, self.tls)
    }

    /// What the run prints when the view is up (see [`banner`]).
    pub fn banner(&self) -> String {
        banner(self.addr, self.tls)
    }

    /// `--live-tune`: the hand-off the loop reads ([`tune::TuneReader`]); `None` when the
    /// parameters are read-only.
    pub fn tune_slot(&self) -> Option<Arc<tune::TuneSlot>> {
        self.tune_slot.clone()
    }

    /// The operator stop, if a client asked for one.
    pub fn operator_stop(&self) -> Option<OperatorStop> {
        self.shared.stop.lock().ok().and_then(|s| s.clone())
    }

    /// The live view's part of the run summary: per-client deliveries and drops, the
    /// decimation, the refused parameter writes.
    pub fn summary(&self) -> Value {
        let clients: Vec<Value> = self
            .shared
            .client_stats
            .lock()
            .map(|v| v.iter().map(|c| c.to_json()).collect())
            .unwrap_or_default();
        json!({
            "addr": self.addr.to_string(),
            "window_cycles": self.window_cycles,
            "published": self.shared.published.load(Ordering::Relaxed),
            "refused_parameter_sets": self.shared.refused_sets.load(Ordering::Relaxed),
            "tune": self.tune_slot.is_some(),
            "clients": clients,
            "dropped": self.shared.dropped_total(),
            "operator_stop": self.operator_stop(),
            "tls": self.tls,
            "tls_handshake_failures": self.shared.tls_failures.count.load(Ordering::Relaxed),
            "tls_first_failure": self.shared.tls_failures.first.lock().ok().and_then(|f| f.clone()),
        })
    }

    /// Stops the gate and the server (closing every client).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        if self.gate.is_some() {
            // The last status (published as the logger ended) still reaches the clients.
            std::thread::sleep(std::time::Duration::from_millis(150));
        }
        if let Some(g) = self.gate.take() {
            g.stop();
        }
        if let Some(s) = self.server.take() {
            s.stop().wait_blocking();
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The URL of a view at `addr`: `wss://` with TLS.
fn url(addr: SocketAddr, tls: bool) -> String {
    let scheme = if tls { "wss" } else { "ws" };
    format!("{scheme}://{addr}")
}

/// The lines the run prints when the view is up: the URL, and on a public address
/// without TLS one warning (allowed, as it was before TLS existed, for the configs that
/// do it; but the token is readable on the wire).
fn banner(addr: SocketAddr, tls: bool) -> String {
    let mut out = format!(
        "live view: {} (Foxglove: Open connection, Foxglove WebSocket)",
        url(addr, tls)
    );
    if !addr.ip().is_loopback() && !tls {
        out.push_str("\nrt-runner: warning: live view on a public address without TLS: the token travels in clear (--live-tls-cert/--live-tls-key)");
    }
    out
}

/// The `/bench/stop` handler: the first call records who asked, logs `operator_stop` on
/// `/fault` and requests the safe stop; later calls change nothing.
fn operator_stop(shared: &LiveShared, sink: &LogSink, client_id: u32) {
    let Ok(mut stop) = shared.stop.lock() else {
        return;
    };
    if stop.is_none() {
        let caller = shared.last_stop_caller.lock().ok().and_then(|a| *a);
        let cycle = shared.cycle.load(Ordering::Relaxed);
        *stop = Some(OperatorStop {
            client: caller.map_or_else(|| format!("client {client_id}"), |a| a.to_string()),
            client_id,
            cycle,
        });
        // Not the real-time thread: a failed push is counted as a drop like any other.
        let reason = TripReason::OperatorStop.as_str();
        sink.push(LogMessage::Fault(FaultRecord::event(
            monotonic_now_ns(),
            cycle,
            reason,
            i64::from(client_id),
        )));
        crate::process::request_operator_stop();
    }
}

/// A JSON channel on `ctx` with `schema`.
fn json_channel(
    ctx: &Arc<Context>,
    topic: &str,
    schema: &Value,
) -> Result<Arc<RawChannel>, LiveError> {
    let name = schema["title"].as_str().unwrap_or(topic).to_owned();
    let bytes = serde_json::to_vec(schema).unwrap_or_default();
    ChannelBuilder::new(topic)
        .context(ctx)
        .message_encoding("json")
        .schema(Schema::new(name, "jsonschema", bytes))
        .build_raw()
        .map_err(|e| LiveError::Sdk(format!("channel {topic}: {e}")))
}

/// The schema of `TOPIC/envelope`: the window's sample count, then `min` and `max`, each
/// an object of the topic's own schema.
fn envelope_schema(topic: &str, inner: &Value) -> Value {
    let mut body = inner.clone();
    if let Some(o) = body.as_object_mut() {
        o.remove("$schema");
        o.remove("title");
    }
    let title = format!(
        "{}Envelope",
        inner["title"].as_str().unwrap_or("halfcar_hil.Channel")
    );
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": format!("min and max of every field of {topic} over one live window (booleans: all and any; cycle: first and last; null: a NaN in the window)"),
        "type": "object",
        "properties": {
            "samples": { "type": "integer", "minimum": 1, "description": "records in the window" },
            "min": body.clone(),
            "max": body,
        },
        "required": ["samples", "min", "max"],
        "additionalProperties": false,
    })
}

/// The `/bench/status` schema.
fn status_schema() -> Value {
    let int = |d: &str| json!({ "type": "integer", "description": d });
    let num = |d: &str| json!({ "type": ["number", "null"], "description": d });
    let strings =
        |d: &str| json!({ "type": "array", "items": { "type": "string" }, "description": d });
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "halfcar_hil.BenchStatus",
        "description": "the bench at 10 Hz, from the records the logger wrote",
        "type": "object",
        "properties": {
            "cycle": int("last cycle seen"),
            "phase": { "type": "string", "description": "bench lifecycle phase of the last cycle" },
            "phases_seen": strings("every phase so far, in order"),
            "trips": strings("trip reasons so far, in order"),
            "faults": int("/fault records so far"),
            "cycles_seen": int("cycle records the live view saw"),
            "overruns": int("overrun cycles so far"),
            "force_share": num("largest |commanded force| since the last status over actuator.max_force_n"),
            "force_share_max": num("the same over the whole run"),
            "time_slip_ns": int("scheduled wake-up time behind the nominal timeline (skipped periods), ns"),
            "logger_lag_ns": int("now minus the last cycle's scheduled wake-up, ns"),
            "log_dropped": int("records the real-time hand-off dropped"),
            "live_clients": int("connected live clients"),
            "live_dropped": int("live messages dropped for slow clients"),
            "operator_stop": { "type": "boolean", "description": "an operator stop was requested" },
        },
    })
}

fn make_channels(ctx: &Arc<Context>) -> Result<tap::TapChannels, LiveError> {
    let log_schema = |topic: &str| schema_of(topic).unwrap_or(Value::Null);
    let mut per_cycle = Vec::with_capacity(PER_CYCLE_TOPICS.len());
    let mut envelope = Vec::with_capacity(PER_CYCLE_TOPICS.len());
    for topic in PER_CYCLE_TOPICS {
        let schema = log_schema(topic);
        per_cycle.push(json_channel(ctx, topic, &schema)?);
        envelope.push(json_channel(
            ctx,
            &tap::envelope_topic(topic),
            &envelope_schema(topic, &schema),
        )?);
    }
    let five = |v: Vec<Arc<RawChannel>>| -> [Arc<RawChannel>; 5] {
        v.try_into().expect("five per-cycle topics")
    };
    debug_assert_eq!(PER_CYCLE_TOPICS[0], TOPIC_PLANT_STATE);
    debug_assert_eq!(PER_CYCLE_TOPICS[4], TOPIC_TIMING);
    Ok(tap::TapChannels {
        per_cycle: five(per_cycle),
        envelope: five(envelope),
        fault: json_channel(ctx, TOPIC_FAULT, &log_schema(TOPIC_FAULT))?,
        status: json_channel(ctx, TOPIC_BENCH_STATUS, &status_schema())?,
        params: json_channel(ctx, TOPIC_PARAMS, &log_schema(TOPIC_PARAMS))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_banner_names_the_scheme_and_warns_on_a_public_address_in_clear() {
        let public: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        let local: SocketAddr = "127.0.0.1:8765".parse().unwrap();
        let warning = "without TLS: the token travels in clear";
        let b = banner(public, false);
        assert!(
            b.contains("ws://0.0.0.0:8765") && b.contains(warning),
            "{b}"
        );
        assert_eq!(b.lines().count(), 2, "{b}");
        let b = banner(public, true);
        assert!(
            b.contains("wss://0.0.0.0:8765") && !b.contains(warning),
            "{b}"
        );
        let b = banner(local, false);
        assert!(
            b.contains("ws://127.0.0.1:8765") && !b.contains(warning),
            "{b}"
        );
    }
}
