//! Helpers shared by the live view's test binaries (`live.rs`, `live_tune.rs`): working
//! directories, the paper config, free ports, waiting for a run, reading its log.

#![allow(dead_code)] // Each binary uses its own subset.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// A fresh working directory for test `name` of this process.
pub fn workdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("halfcar-live-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The paper's 40 km/h pothole config.
pub fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../bench-configs/paper-40kmh.toml")
}

/// A loopback port nobody listens on right now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Waits for `child` at most `limit`, then kills it (and fails).
pub fn wait_for(mut child: Child, limit: Duration) -> (i32, Value, String) {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > limit {
            child.kill().ok();
            let out = child.wait_with_output().unwrap();
            panic!(
                "the run did not end within {limit:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let report = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
    (out.status.code().unwrap_or(-1), report, stderr)
}

/// Every message of the MCAP file: topic → list of JSON.
pub fn read_log(path: &Path) -> BTreeMap<String, Vec<Value>> {
    let bytes = std::fs::read(path).unwrap();
    let mut out: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v = serde_json::from_slice(&m.data).unwrap();
        out.entry(m.channel.topic.clone()).or_default().push(v);
    }
    out
}

/// Equal JSON, numbers compared as f64: JavaScript writes 0.0 back as `0` and cannot
/// tell -0 from 0, so the node client's re-serialised numbers are compared by value.
pub fn same_json(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => x.as_f64() == y.as_f64(),
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| same_json(v, w)))
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(v, w)| same_json(v, w))
        }
        _ => a == b,
    }
}

/// `tests/ts`, after checking that its npm modules are installed (the Node clients need
/// `@foxglove/ws-protocol` and `ws`).
pub fn ts_dir() -> PathBuf {
    let ts = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/ts");
    assert!(
        ts.join("node_modules/@foxglove/ws-protocol").is_dir()
            && ts.join("node_modules/ws").is_dir(),
        "tests/ts needs its npm modules: bash scripts/install-test-deps.sh (or npm ci in tests/ts)"
    );
    ts
}

/// Starts the Node client `tests/ts/SCRIPT` with `args`, its output piped.
pub fn spawn_node(script: &str, args: &[&str]) -> Child {
    Command::new("node")
        .arg(ts_dir().join(script))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("node is needed for the live client test (scripts/install-test-deps.sh)")
}

/// What a Node client printed as JSON, once it has exited 0.
pub fn node_json(node: Child) -> Value {
    let out = node.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "node: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}
