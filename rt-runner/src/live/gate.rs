//! The gate: the live view's front door, a small WebSocket-aware TCP relay in front of
//! the SDK's server (which listens on a loopback port of its own).
//!
//! The `foxglove` SDK (0.30) has no hook to refuse a client at connect time, does not
//! expose a client's address, and counts the messages its per-client queue drops nowhere
//! we can read. The gate does these three things:
//!
//! - **Token** (with `--live-token-file`): the HTTP upgrade request must carry it, as
//!   `?token=…` in the URL or an `Authorization: Bearer …` header, or it is answered
//!   `401` and closed before a byte reaches the SDK, so no channel is ever advertised.
//! - **Addresses**: each admitted client's peer address is kept in [`ClientStats`], and a
//!   service call (`/bench/stop` is the only service) is attributed to it.
//! - **Bounded queues**: frames from the SDK to a client go through a queue of
//!   [`GateOptions::queue_frames`] frames (each at most [`MAX_FRAME_BYTES`]). When it is
//!   full a data message is dropped and counted for that client; a full queue for a
//!   control message (an advertisement, a service answer) disconnects the client, as the
//!   SDK itself does. A client that accepts no byte for [`WRITE_TIMEOUT`] is disconnected.
//!   The SDK's own queue never fills, because the gate drains it at once.
//!
//! At most [`GateOptions::max_clients`] clients at a time; more are answered `503`.
//!
//! With [`GateOptions::tls`] (`--live-tls-cert`/`--live-tls-key`) the gate terminates TLS
//! first (`tls.rs`) and all of the above runs on the decrypted stream, unchanged.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

use super::{tls, LiveError, LiveShared};

/// Largest WebSocket frame the gate relays, either way, bytes.
pub const MAX_FRAME_BYTES: u64 = 1 << 20;
/// Largest HTTP upgrade request (or response) head, bytes.
const MAX_HEAD_BYTES: usize = 8 * 1024;
/// How long a client may take to send its upgrade request.
const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a client may refuse every byte before it is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);
/// Clients listed in the summary; later ones are counted, not listed (a client that
/// reconnects in a loop must not grow memory).
const MAX_LISTED_CLIENTS: usize = 256;

/// Who may connect, and how much each client may hold.
#[derive(Clone, Debug)]
pub struct GateOptions {
    /// `--live-public`: a non-loopback address may be bound.
    pub public: bool,
    /// `--live-token-file`'s content: every client must present it.
    pub token: Option<String>,
    /// Clients at a time.
    pub max_clients: usize,
    /// Frames queued per client.
    pub queue_frames: usize,
    /// `--live-tls-cert`/`--live-tls-key`: clients connect with TLS (`wss://`).
    pub tls: Option<Arc<rustls::ServerConfig>>,
}

impl Default for GateOptions {
    fn default() -> Self {
        GateOptions {
            public: false,
            token: None,
            max_clients: 4,
            queue_frames: 1024,
            tls: None,
        }
    }
}

impl GateOptions {
    /// Refuses a non-loopback address without `--live-public`, and `--live-public`
    /// without a token.
    ///
    /// # Errors
    /// [`LiveError::Invalid`], naming the flag.
    pub fn check(&self, addr: SocketAddr) -> Result<(), LiveError> {
        if !addr.ip().is_loopback() && !self.public {
            return Err(LiveError::Invalid(format!(
                "--live {addr}: not a loopback address; serving the live view beyond this machine needs --live-public and --live-token-file"
            )));
        }
        if self.public && self.token.is_none() {
            return Err(LiveError::Invalid(
                "--live-public needs --live-token-file: a public live view without a token is refused".into(),
            ));
        }
        if self.max_clients == 0 || self.queue_frames == 0 {
            return Err(LiveError::Invalid(
                "--live: the client limit and the queue bound must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// One admitted client, for the summary.
#[derive(Debug)]
pub struct ClientStats {
    /// Peer address.
    pub addr: SocketAddr,
    /// Data messages delivered to its socket.
    pub delivered: AtomicU64,
    /// Data messages dropped because its queue was full.
    pub dropped: AtomicU64,
    /// Why it ended (empty while connected).
    pub ended: Mutex<String>,
    started: Instant,
    seconds: Mutex<f64>,
}

impl ClientStats {
    fn new(addr: SocketAddr) -> Self {
        ClientStats {
            addr,
            delivered: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            ended: Mutex::new(String::new()),
            started: Instant::now(),
            seconds: Mutex::new(f64::NAN),
        }
    }

    fn end(&self, why: &str) {
        if let Ok(mut e) = self.ended.lock() {
            if e.is_empty() {
                *e = why.to_owned();
            }
        }
        if let Ok(mut s) = self.seconds.lock() {
            *s = self.started.elapsed().as_secs_f64();
        }
    }

    /// As the summary lists it.
    pub(super) fn to_json(&self) -> Value {
        let seconds = self.seconds.lock().map_or(f64::NAN, |s| *s);
        json!({
            "addr": self.addr.to_string(),
            "delivered": self.delivered.load(Ordering::Relaxed),
            "dropped": self.dropped.load(Ordering::Relaxed),
            "connected_s": if seconds.is_finite() { json!(seconds) } else { json!(self.started.elapsed().as_secs_f64()) },
            "ended": self.ended.lock().map(|e| e.clone()).unwrap_or_default(),
        })
    }
}

/// The running gate.
pub(super) struct Gate {
    stop: Arc<AtomicBool>,
    sockets: Arc<Mutex<Vec<TcpStream>>>,
    thread: Option<JoinHandle<()>>,
}

impl Gate {
    pub(super) fn start(
        listener: TcpListener,
        inner: SocketAddr,
        opts: GateOptions,
        shared: Arc<LiveShared>,
    ) -> io::Result<Gate> {
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let sockets = Arc::new(Mutex::new(Vec::new()));
        let (t_stop, t_sockets) = (Arc::clone(&stop), Arc::clone(&sockets));
        let thread = thread::Builder::new()
            .name("live-gate".into())
            .spawn(move || {
                while !t_stop.load(Ordering::Relaxed) {
                    match listener.accept() {
                        Ok((s, peer)) => {
                            let ctx = Conn {
                                inner,
                                opts: opts.clone(),
                                shared: Arc::clone(&shared),
                                sockets: Arc::clone(&t_sockets),
                            };
                            let _ = thread::Builder::new()
                                .name("live-client".into())
                                .spawn(move || ctx.serve(s, peer));
                        }
                        Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                            thread::sleep(Duration::from_millis(10));
                        }
                        Err(_) => thread::sleep(Duration::from_millis(10)),
                    }
                }
            })?;
        Ok(Gate {
            stop,
            sockets,
            thread: Some(thread),
        })
    }

    pub(super) fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Ok(v) = self.sockets.lock() {
            for s in v.iter() {
                let _ = s.shutdown(Shutdown::Both);
            }
        }
    }
}

/// What a connection's threads share.
struct Conn {
    inner: SocketAddr,
    opts: GateOptions,
    shared: Arc<LiveShared>,
    sockets: Arc<Mutex<Vec<TcpStream>>>,
}

/// Reads an HTTP head up to and including the blank line, one byte at a time so that
/// nothing of the first WebSocket frame behind it is consumed (the frame relays parse
/// from a frame boundary). Heads are a few hundred bytes and read once per connection.
fn read_head(s: &mut impl Read) -> io::Result<Vec<u8>> {
    let mut buf = Vec::with_capacity(512);
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        if buf.len() > MAX_HEAD_BYTES {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "HTTP head too long",
            ));
        }
        if s.read(&mut byte)? == 0 {
            return Err(io::ErrorKind::UnexpectedEof.into());
        }
        buf.push(byte[0]);
    }
    Ok(buf)
}

/// Answers a refused client with `response` and closes so that the answer arrives: the
/// write side is shut first (a FIN after the answer), then whatever the client still
/// sends is read and dropped for a moment. Closing a socket with unread input makes the
/// kernel send a reset, which can reach the client before it has read the answer.
fn refuse(client: &TcpStream, r: &mut ClientRead, w: &mut ClientWrite, response: &[u8]) {
    if w.write_all(response).and_then(|()| w.flush()).is_err() {
        return;
    }
    let _ = client.shutdown(Shutdown::Write);
    let _ = client.set_read_timeout(Some(Duration::from_millis(200)));
    let mut sink = [0u8; 1024];
    for _ in 0..16 {
        match r.read(&mut sink) {
            Ok(n) if n > 0 => {}
            _ => break,
        }
    }
}

/// Compares without an early exit, so the time taken does not tell how much matched.
fn same_secret(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// The token the upgrade request carries: `?token=` (or `&token=`) in the target, or an
/// `Authorization: Bearer` header.
pub(super) fn presented_token(head: &str) -> Option<&str> {
    let mut lines = head.split("\r\n");
    let target = lines.next()?.split(' ').nth(1)?;
    if let Some((_, query)) = target.split_once('?') {
        for pair in query.split('&') {
            if let Some(v) = pair.strip_prefix("token=") {
                return Some(v);
            }
        }
    }
    lines.find_map(|l| {
        let (name, value) = l.split_once(':')?;
        if !name.trim().eq_ignore_ascii_case("authorization") {
            return None;
        }
        let value = value.trim();
        value
            .get(..7)
            .filter(|p| p.eq_ignore_ascii_case("bearer "))
            .map(|_| value[7..].trim())
    })
}

/// One WebSocket frame: its raw bytes (header and payload as on the wire).
struct Frame {
    raw: Vec<u8>,
    opcode: u8,
    /// The first payload byte, unmasked (the foxglove binary opcode), if any.
    first: Option<u8>,
    /// Where the payload starts in `raw`, and its mask (zeros: unmasked).
    payload_at: usize,
    mask: [u8; 4],
}

impl Frame {
    /// A client's text frame carrying a `setParameters` request (read up to
    /// [`MAX_SNIFF_BYTES`]; the relay forwards the frame unchanged either way).
    fn is_set_parameters(&self) -> bool {
        if self.opcode != OP_TEXT || self.raw.len() - self.payload_at > MAX_SNIFF_BYTES {
            return false;
        }
        let text: Vec<u8> = self.raw[self.payload_at..]
            .iter()
            .enumerate()
            .map(|(i, b)| b ^ self.mask[i % 4])
            .collect();
        serde_json::from_slice::<Value>(&text)
            .is_ok_and(|v| v["op"].as_str() == Some("setParameters"))
    }
}

/// Reads one frame; refuses one over [`MAX_FRAME_BYTES`].
fn read_frame(s: &mut impl Read) -> io::Result<Frame> {
    let mut raw = vec![0u8; 2];
    s.read_exact(&mut raw)?;
    let opcode = raw[0] & 0x0f;
    let masked = raw[1] & 0x80 != 0;
    let len = match raw[1] & 0x7f {
        126 => {
            let mut b = [0u8; 2];
            s.read_exact(&mut b)?;
            raw.extend_from_slice(&b);
            u64::from(u16::from_be_bytes(b))
        }
        127 => {
            let mut b = [0u8; 8];
            s.read_exact(&mut b)?;
            raw.extend_from_slice(&b);
            u64::from_be_bytes(b)
        }
        n => u64::from(n),
    };
    if len > MAX_FRAME_BYTES {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            "frame too large",
        ));
    }
    let mut mask = [0u8; 4];
    if masked {
        s.read_exact(&mut mask)?;
        raw.extend_from_slice(&mask);
    }
    let start = raw.len();
    raw.resize(start + len as usize, 0);
    s.read_exact(&mut raw[start..])?;
    let first = raw.get(start).map(|b| b ^ mask[0]);
    Ok(Frame {
        raw,
        opcode,
        first,
        payload_at: start,
        mask,
    })
}

/// WebSocket binary frame.
const OP_BINARY: u8 = 0x2;
/// WebSocket text frame (the foxglove JSON requests).
const OP_TEXT: u8 = 0x1;
/// Largest client text frame the gate reads to attribute a `setParameters` to its client.
const MAX_SNIFF_BYTES: usize = 64 * 1024;
/// foxglove server binary opcode: message data (droppable).
const FG_MESSAGE_DATA: u8 = 0x01;
/// foxglove client binary opcode: service call request.
const FG_SERVICE_CALL: u8 = 0x02;

/// A client's byte stream, either way: the socket itself, or its TLS halves.
type ClientRead = Box<dyn Read + Send>;
/// See [`ClientRead`].
type ClientWrite = Box<dyn Write + Send>;

impl Conn {
    /// The client's two directions: clones of the socket in clear; with TLS, the halves of
    /// the encrypted stream once the handshake is done (or `None`: it failed, and was
    /// counted).
    fn open(&self, client: &TcpStream, peer: SocketAddr) -> Option<(ClientRead, ClientWrite)> {
        let Some(config) = &self.opts.tls else {
            let (r, w) = (client.try_clone().ok()?, client.try_clone().ok()?);
            return Some((Box::new(r), Box::new(w)));
        };
        match tls::handshake(config, client, Instant::now() + HANDSHAKE_TIMEOUT) {
            Ok((r, w)) => Some((Box::new(r), Box::new(w))),
            Err(why) => {
                self.shared.tls_failures.record(peer, &why);
                None
            }
        }
    }

    fn serve(self, client: TcpStream, peer: SocketAddr) {
        // The write timeout from the start: a client that reads nothing cannot hold a
        // refusal (or the TLS handshake) open either.
        let _ = client.set_write_timeout(Some(WRITE_TIMEOUT));
        let Some((mut client_r, mut client_w)) = self.open(&client, peer) else {
            return;
        };
        let _ = client.set_read_timeout(Some(HANDSHAKE_TIMEOUT));
        let Ok(head) = read_head(&mut client_r) else {
            return;
        };
        let text = String::from_utf8_lossy(&head);
        if let Some(token) = &self.opts.token {
            let ok =
                presented_token(&text).is_some_and(|t| same_secret(t.as_bytes(), token.as_bytes()));
            if !ok {
                refuse(
                    &client,
                    &mut client_r,
                    &mut client_w,
                    b"HTTP/1.1 401 Unauthorized\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                );
                return;
            }
        }
        if self.shared.clients.fetch_add(1, Ordering::Relaxed) >= self.opts.max_clients as u64 {
            self.shared.clients.fetch_sub(1, Ordering::Relaxed);
            refuse(
                &client,
                &mut client_r,
                &mut client_w,
                b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            );
            return;
        }
        let stats = Arc::new(ClientStats::new(peer));
        if let Ok(mut v) = self.shared.client_stats.lock() {
            if v.len() < MAX_LISTED_CLIENTS {
                v.push(Arc::clone(&stats));
            }
        }
        let why = self.relay(client, (client_r, client_w), &head, peer, &stats);
        stats.end(&why);
        self.shared.clients.fetch_sub(1, Ordering::Relaxed);
    }

    /// Relays one admitted client until either side ends; returns why it ended. `client`
    /// is the socket (timeouts, shutdown), `streams` what is read from and written to it.
    fn relay(
        &self,
        client: TcpStream,
        streams: (ClientRead, ClientWrite),
        head: &[u8],
        peer: SocketAddr,
        stats: &Arc<ClientStats>,
    ) -> String {
        let Ok(mut inner) = TcpStream::connect(self.inner) else {
            return "the server did not accept the connection".into();
        };
        if inner.write_all(head).is_err() {
            return "the server closed".into();
        }
        let Ok(inner_r) = inner.try_clone() else {
            return "cannot clone the sockets".into();
        };
        let (client_r, client_w) = streams;
        if let Ok(mut v) = self.sockets.lock() {
            v.retain(|s| s.peer_addr().is_ok());
            if let (Ok(a), Ok(b)) = (client.try_clone(), inner.try_clone()) {
                v.push(a);
                v.push(b);
            }
        }
        let _ = client.set_read_timeout(None);
        let _ = client.set_write_timeout(Some(WRITE_TIMEOUT));
        let (Ok(pc), Ok(pi)) = (client.try_clone(), inner.try_clone()) else {
            return "cannot clone the sockets".into();
        };
        let pair = Arc::new((pc, pi));
        let close = move |p: &(TcpStream, TcpStream)| {
            let _ = p.0.shutdown(Shutdown::Both);
            let _ = p.1.shutdown(Shutdown::Both);
        };
        let (tx, rx) = crossbeam_channel::bounded::<Frame>(self.opts.queue_frames);
        let why = Arc::new(Mutex::new(String::new()));
        let set_why = |w: &Arc<Mutex<String>>, s: &str| {
            if let Ok(mut g) = w.lock() {
                if g.is_empty() {
                    *g = s.to_owned();
                }
            }
        };
        thread::scope(|scope| {
            // Client to server: frames relayed as they are, service calls attributed.
            let up_why = Arc::clone(&why);
            let up_pair = Arc::clone(&pair);
            let shared = Arc::clone(&self.shared);
            scope.spawn(move || {
                let mut from = client_r;
                let mut to = inner;
                while let Ok(f) = read_frame(&mut from) {
                    if f.opcode == OP_BINARY && f.first == Some(FG_SERVICE_CALL) {
                        if let Ok(mut a) = shared.last_stop_caller.lock() {
                            *a = Some(peer);
                        }
                    }
                    if f.is_set_parameters() {
                        if let Ok(mut a) = shared.last_set_caller.lock() {
                            *a = Some(peer);
                        }
                    }
                    if to.write_all(&f.raw).is_err() {
                        break;
                    }
                }
                set_why(&up_why, "the client closed");
                close(&up_pair);
            });
            // Server to queue: the upgrade answer, then frames; data dropped when full.
            let down_why = Arc::clone(&why);
            let down_pair = Arc::clone(&pair);
            let down_stats = Arc::clone(stats);
            scope.spawn(move || {
                let mut from = inner_r;
                let Ok(head) = read_head(&mut from) else {
                    set_why(&down_why, "the server refused the upgrade");
                    close(&down_pair);
                    return;
                };
                let _ = tx.send(Frame {
                    raw: head,
                    opcode: 0,
                    first: None,
                    payload_at: 0,
                    mask: [0; 4],
                });
                while let Ok(f) = read_frame(&mut from) {
                    let data = f.opcode == OP_BINARY && f.first == Some(FG_MESSAGE_DATA);
                    match tx.try_send(f) {
                        Ok(()) => {}
                        Err(crossbeam_channel::TrySendError::Full(_)) if data => {
                            down_stats.dropped.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(_) => {
                            set_why(&down_why, "its queue was full for a control message");
                            break;
                        }
                    }
                }
                set_why(&down_why, "the server closed");
                close(&down_pair);
            });
            // Queue to client.
            let out_why = Arc::clone(&why);
            let out_stats = Arc::clone(stats);
            scope.spawn(move || {
                let mut to = client_w;
                for f in rx.iter() {
                    let data = f.opcode == OP_BINARY && f.first == Some(FG_MESSAGE_DATA);
                    if to.write_all(&f.raw).is_err() {
                        set_why(&out_why, "it stopped reading (write timeout)");
                        break;
                    }
                    if data {
                        out_stats.delivered.fetch_add(1, Ordering::Relaxed);
                    }
                }
                close(&pair);
            });
        });
        let w = why.lock().map(|g| g.clone()).unwrap_or_default();
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_token_is_read_from_the_query_or_the_bearer_header() {
        let q = "GET /?a=1&token=s3cret HTTP/1.1\r\nHost: x\r\n\r\n";
        assert_eq!(presented_token(q), Some("s3cret"));
        let h = "GET / HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer abc\r\n\r\n";
        assert_eq!(presented_token(h), Some("abc"));
        let none = "GET / HTTP/1.1\r\nHost: x\r\nX-Token: abc\r\n\r\n";
        assert_eq!(presented_token(none), None);
        assert!(same_secret(b"abc", b"abc"));
        assert!(!same_secret(b"abc", b"abd") && !same_secret(b"abc", b"abcd"));
    }

    #[test]
    fn public_addresses_need_the_flag_and_a_token() {
        let public: SocketAddr = "0.0.0.0:8765".parse().unwrap();
        let local: SocketAddr = "127.0.0.1:8765".parse().unwrap();
        let err = GateOptions::default()
            .check(public)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("--live-public") && err.contains("0.0.0.0:8765"),
            "{err}"
        );
        let no_token = GateOptions {
            public: true,
            ..GateOptions::default()
        };
        let err = no_token.check(public).unwrap_err().to_string();
        assert!(err.contains("--live-token-file"), "{err}");
        let ok = GateOptions {
            public: true,
            token: Some("t".into()),
            ..GateOptions::default()
        };
        assert!(ok.check(public).is_ok());
        assert!(GateOptions::default().check(local).is_ok());
    }

    #[test]
    fn frames_are_read_whole_and_unmasked_for_the_opcode() {
        // A masked client binary frame: opcode 2, payload [0x02, 0xAA].
        let mask = [1u8, 2, 3, 4];
        let wire = [0x82, 0x82, 1, 2, 3, 4, 0x02 ^ 1, 0xAA ^ 2];
        let f = read_frame(&mut &wire[..]).unwrap();
        assert_eq!((f.opcode, f.first), (OP_BINARY, Some(FG_SERVICE_CALL)));
        assert_eq!(f.raw, wire);
        let _ = mask;
        // 16-bit length, unmasked.
        let mut wire = vec![0x82, 126, 0x01, 0x00];
        wire.extend(std::iter::repeat_n(1u8, 256));
        let f = read_frame(&mut &wire[..]).unwrap();
        assert_eq!(f.raw.len(), 4 + 256);
        assert_eq!(f.first, Some(FG_MESSAGE_DATA));
        // A masked client text frame with a setParameters request is recognised.
        let text = br#"{"op":"setParameters","parameters":[]}"#;
        let mut wire = vec![0x81, 0x80 | text.len() as u8, 9, 8, 7, 6];
        wire.extend(
            text.iter()
                .enumerate()
                .map(|(i, b)| b ^ [9, 8, 7, 6][i % 4]),
        );
        assert!(read_frame(&mut &wire[..]).unwrap().is_set_parameters());
        let other = br#"{"op":"subscribe","subscriptions":[]}"#;
        let mut wire = vec![0x81, other.len() as u8];
        wire.extend_from_slice(other);
        assert!(!read_frame(&mut &wire[..]).unwrap().is_set_parameters());
        // Too large: refused before reading the payload.
        let huge = [0x82, 127, 0, 0, 0, 0, 0x10, 0, 0, 0];
        assert!(read_frame(&mut &huge[..]).is_err());
    }
}
