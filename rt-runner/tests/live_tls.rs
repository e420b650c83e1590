//! `rt-runner run --live --live-tls-cert … --live-tls-key …`: the live view over TLS
//! (`wss://`), terminated at the gate, end to end on loopback.
//!
//! The certificate is made here (rcgen): a test CA and a leaf for `localhost` and
//! `127.0.0.1` signed by it. The real Foxglove client (`@foxglove/ws-protocol` in Node,
//! tests/ts/live-tls.mjs, on Node's own TLS stack) connects trusting that CA and must see
//! the log's values; a client that does not trust it, a plain `ws://` client and one that
//! stalls in the handshake must get nothing and leave the run unharmed.

// Allowed: a test binary's diagnostics go to the test harness's captured output, not through `process` (rt-runner/clippy.toml).
#![allow(clippy::disallowed_macros)]

mod live_common;

use std::collections::HashMap;
use std::io::Read;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use live_common::{
    config, free_port, node_json, read_log, same_json, spawn_node, ts_dir, wait_for, workdir,
};
use serde_json::Value;
use tungstenite::client::IntoClientRequest;

const TOKEN: &str = "0123456789abcdef-tls";

/// The test CA's certificate, and a leaf certificate and key it signed, as PEM files in
/// `dir`: (ca, cert, key).
fn make_certs(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params
        .distinguished_name
        .push(DnType::CommonName, "halfcar-hil test CA");
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let leaf_key = KeyPair::generate().unwrap();
    let leaf = CertificateParams::new(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])
        .unwrap()
        .signed_by(&leaf_key, &ca)
        .unwrap();
    let paths = (
        dir.join("ca.pem"),
        dir.join("cert.pem"),
        dir.join("key.pem"),
    );
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, leaf.pem()).unwrap();
    std::fs::write(&paths.2, leaf_key.serialize_pem()).unwrap();
    (paths.0, paths.1, paths.2)
}

fn run_cmd(log: &Path, duration_s: &str, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rt-runner"));
    c.args(["run", config().to_str().unwrap(), "--duration", duration_s])
        .args(["--json", "--log", log.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// Connects to `port` on loopback, retrying while the run starts (at most 10 s).
fn tcp(port: u16) -> TcpStream {
    let t0 = Instant::now();
    loop {
        match TcpStream::connect(("127.0.0.1", port)) {
            Ok(s) => return s,
            Err(e) if t0.elapsed() > Duration::from_secs(10) => panic!("connect: {e}"),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// A plain `ws://` upgrade (with the right token) to the TLS port: what it got back.
fn plain_client(port: u16) -> String {
    let s = tcp(port);
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut req = format!("ws://127.0.0.1:{port}/?token={TOKEN}")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    match tungstenite::client(req, s) {
        Ok((mut ws, _)) => format!("admitted: {:?}", ws.read()),
        Err(e) => format!("refused: {e}"),
    }
}

fn spawn_tls_run(log: &Path, port: u16, cert: &Path, key: &Path, token: &Path) -> Child {
    let live = format!("127.0.0.1:{port}");
    run_cmd(log, "5", &["--live", &live])
        .args(["--live-tls-cert", cert.to_str().unwrap()])
        .args(["--live-tls-key", key.to_str().unwrap()])
        .args(["--live-token-file", token.to_str().unwrap()])
        .spawn()
        .unwrap()
}

#[test]
fn a_wss_foxglove_client_sees_the_logs_values_and_bad_clients_get_nothing() {
    ts_dir(); // the npm modules, checked before the run starts
    let dir = workdir("tls");
    let (ca, cert, key) = make_certs(&dir);
    let token = dir.join("token");
    std::fs::write(&token, format!("{TOKEN}\n")).unwrap();
    let log = dir.join("run.mcap");
    let port = free_port();
    let child = spawn_tls_run(&log, port, &cert, &key, &token);

    // A client that connects and then sends nothing: dropped once the handshake
    // deadline passes, while the others are served meanwhile.
    let mut stalled = tcp(port);
    let stalled_at = Instant::now();
    stalled
        .set_read_timeout(Some(Duration::from_secs(8)))
        .unwrap();
    let node = spawn_node(
        "live-tls.mjs",
        &[
            &format!("wss://127.0.0.1:{port}/?token={TOKEN}"),
            ca.to_str().unwrap(),
            "30",
        ],
    );
    let plain = plain_client(port);
    let mut byte = [0u8; 1];
    let stalled_read = stalled.read(&mut byte);
    let stalled_s = stalled_at.elapsed().as_secs_f64();

    let seen = node_json(node);
    let (code, report, stderr) = wait_for(child, Duration::from_secs(40));
    assert_eq!(code, 0, "the run ended normally: {stderr}");
    assert_eq!(report["end_reason"], "completed");
    assert_eq!(report["log"]["dropped"], 0, "the log lost nothing");
    assert!(stderr.contains("wss://127.0.0.1:"), "{stderr}");
    // Closed by the gate (end of stream, or a reset) after the 3 s handshake deadline,
    // not at the end of the 5 s run nor by this side's 8 s timeout.
    assert!(
        !matches!(stalled_read, Ok(n) if n > 0) && (2.5..4.5).contains(&stalled_s),
        "the stalled client: {stalled_read:?} after {stalled_s:.1} s"
    );
    assert!(
        plain.starts_with("refused"),
        "a plain ws:// client got in: {plain}"
    );
    assert!(
        seen["untrusted"].is_string() && seen["untrusted"] != "opened",
        "a client that does not trust the CA: {}",
        seen["untrusted"]
    );
    assert_eq!(seen["no_token"], 401, "over TLS, no token, no entry");
    assert!(
        seen["closed"].as_bool().unwrap(),
        "the server closed at the end"
    );

    // The summary: TLS on, the three bad connections counted once each (not per byte),
    // the Node client admitted.
    let log_msgs = read_log(&log);
    let live = &log_msgs["/summary"][0]["run"]["live"];
    eprintln!(
        "live summary: {live}\nplain client: {plain}\nuntrusted client: {}",
        seen["untrusted"]
    );
    assert_eq!(live["tls"], true, "{live}");
    assert_eq!(
        live["tls_handshake_failures"], 3,
        "stalled, plain and untrusted: {live}"
    );
    assert_eq!(live["clients"].as_array().unwrap().len(), 1, "{live}");

    // What the Node client received over wss:// is the log, value for value.
    for topic in ["/plant/state", "/actuator"] {
        let got = seen["messages"][topic].as_array().unwrap();
        assert!(got.len() > 100, "{topic}: {} messages", got.len());
        let by_cycle: HashMap<u64, &Value> = log_msgs[topic]
            .iter()
            .map(|v| (v["cycle"].as_u64().unwrap(), v))
            .collect();
        for v in got {
            let c = v["cycle"].as_u64().unwrap();
            let logged = by_cycle
                .get(&c)
                .unwrap_or_else(|| panic!("{topic}: cycle {c} not in the log"));
            assert!(same_json(v, logged), "{topic} cycle {c}: {v} vs {logged}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn tls_flags_are_checked_before_anything_runs() {
    let dir = workdir("tls-flags");
    let (_, cert, key) = make_certs(&dir);
    let log = dir.join("run.mcap");
    let live = format!("127.0.0.1:{}", free_port());
    let refused = |extra: &[&str]| -> String {
        let out = run_cmd(&log, "1", &["--live", &live])
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).into_owned();
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(!log.exists(), "{extra:?}: nothing runs, no log is written");
        err
    };
    let (cert_s, key_s) = (cert.to_str().unwrap(), key.to_str().unwrap());
    let err = refused(&["--live-tls-cert", cert_s]);
    assert!(
        err.contains("--live-tls-cert needs --live-tls-key"),
        "{err}"
    );
    let err = refused(&["--live-tls-key", key_s]);
    assert!(
        err.contains("--live-tls-key needs --live-tls-cert"),
        "{err}"
    );
    // The certificate given as the key: named, with what was expected.
    let err = refused(&["--live-tls-cert", cert_s, "--live-tls-key", cert_s]);
    assert!(
        err.contains("--live-tls-key") && err.contains("cert.pem") && err.contains("private key"),
        "{err}"
    );
    let missing = dir.join("nope.pem");
    let err = refused(&[
        "--live-tls-cert",
        missing.to_str().unwrap(),
        "--live-tls-key",
        key_s,
    ]);
    assert!(
        err.contains("--live-tls-cert") && err.contains("nope.pem"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
