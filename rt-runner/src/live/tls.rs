//! TLS at the gate (`--live-tls-cert`, `--live-tls-key`): the live view speaks `wss://`
//! on its one port, and the gate's token check, addresses and bounded queues work as they
//! do in clear, on the decrypted stream.
//!
//! The gate's threads are blocking std threads, and each client's relay reads and writes
//! it from two threads at once. A [`rustls::ServerConnection`] is one state machine, so the
//! two halves ([`TlsRead`], [`TlsWrite`]) share it behind a mutex that is never held while
//! waiting for the client to send: the reader waits on the socket unlocked, then feeds
//! what arrived; the writer encrypts and writes under the lock, so records leave in order
//! (a client that stops reading is cut by the socket's write timeout, as in clear).
//!
//! The handshake runs before the upgrade request is read, against one deadline
//! ([`handshake`]): a client that stalls in it is dropped when the deadline passes, on its
//! own thread, so it holds up no one else. A client that speaks plain HTTP to a TLS gate
//! fails the handshake: it gets an alert, never a channel, and the failure is counted
//! once for the connection ([`TlsFailures`]).

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use rustls::{ServerConfig, ServerConnection};

use super::LiveError;

/// TLS bytes read from the socket at a time: small enough that what one read decrypts
/// always fits rustls's buffer of received plaintext (16 KiB), which the reader empties
/// before it reads again.
const READ_CHUNK_BYTES: usize = 4096;

/// The server side of the gate's TLS: the certificate chain and key of `--live-tls-cert`
/// and `--live-tls-key`, checked to match, with rustls's `ring` provider and its safe
/// defaults (TLS 1.2 and 1.3, no client certificates: clients are authenticated by the
/// token).
///
/// # Errors
/// [`LiveError::Invalid`] naming the flag and the file: unreadable, no PEM certificate or
/// private key in it, a key rustls cannot use, or a key that is not the certificate's.
pub fn load_server_config(cert: &Path, key: &Path) -> Result<Arc<ServerConfig>, LiveError> {
    let read = |flag: &str, p: &Path| {
        std::fs::read(p)
            .map_err(|e| LiveError::Invalid(format!("{flag} {}: cannot read: {e}", p.display())))
    };
    let cert_pem = read("--live-tls-cert", cert)?;
    let key_pem = read("--live-tls-key", key)?;
    let chain: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<_, _>>()
        .map_err(|e| {
            LiveError::Invalid(format!(
                "--live-tls-cert {}: expected PEM certificates: {e}",
                cert.display()
            ))
        })?;
    if chain.is_empty() {
        return Err(LiveError::Invalid(format!(
            "--live-tls-cert {}: expected a PEM certificate (-----BEGIN CERTIFICATE-----), found none",
            cert.display()
        )));
    }
    let private = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| {
        LiveError::Invalid(format!(
            "--live-tls-key {}: expected a PEM private key (PKCS#8, PKCS#1 or SEC1): {e}",
            key.display()
        ))
    })?;
    // Deprecated since rustls 0.23.48 only for lacking post-quantum key exchange; the
    // alternative (aws-lc-rs) needs cmake and NASM on every machine that builds this.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| LiveError::Invalid(format!("--live-tls-cert: {e}")))?
        .with_no_client_auth()
        .with_single_cert(chain, private)
        .map_err(|e| {
            LiveError::Invalid(format!(
                "--live-tls-key {} with --live-tls-cert {}: {}",
                key.display(),
                cert.display(),
                match e {
                    rustls::Error::InconsistentKeys(_) => {
                        "the key is not the certificate's (expected the private key of its first certificate)".to_owned()
                    }
                    other => format!("expected a usable private key: {other}"),
                }
            ))
        })?;
    Ok(Arc::new(config))
}

/// Failed TLS handshakes, for the summary: counted once per connection, the first one's
/// peer and reason kept (a client that retries in a loop must not grow memory or flood
/// stderr).
#[derive(Debug, Default)]
pub struct TlsFailures {
    /// Connections whose handshake failed.
    pub count: AtomicU64,
    /// The first failure: peer address and rustls's reason.
    pub first: Mutex<Option<String>>,
}

impl TlsFailures {
    /// Counts one failed connection.
    pub(super) fn record(&self, peer: SocketAddr, why: &str) {
        if self.count.fetch_add(1, Ordering::Relaxed) == 0 {
            if let Ok(mut f) = self.first.lock() {
                *f = Some(format!("{peer}: {why}"));
            }
        }
    }
}

/// One client's TLS state, shared by its two halves.
struct Shared {
    conn: Mutex<ServerConnection>,
    sock: TcpStream,
}

impl Shared {
    fn lock(&self) -> io::Result<std::sync::MutexGuard<'_, ServerConnection>> {
        self.conn
            .lock()
            .map_err(|_| io::Error::other("TLS state poisoned"))
    }
}

/// Writes every pending TLS record to `sock` (under the caller's lock, so in order).
fn flush_tls(conn: &mut ServerConnection, mut sock: &TcpStream) -> io::Result<()> {
    while conn.wants_write() {
        conn.write_tls(&mut sock)?;
    }
    Ok(())
}

/// Feeds `bytes` from the client to `conn`; on a protocol error the alert rustls queued
/// is sent (best effort) and the error returned.
fn feed(conn: &mut ServerConnection, sock: &TcpStream, mut bytes: &[u8]) -> io::Result<()> {
    while !bytes.is_empty() {
        if conn.read_tls(&mut bytes)? == 0 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                "TLS: the record buffer is full",
            ));
        }
        if let Err(e) = conn.process_new_packets() {
            let _ = flush_tls(conn, sock);
            return Err(io::Error::new(io::ErrorKind::InvalidData, e));
        }
    }
    Ok(())
}

/// Runs the server handshake on `sock` until it completes or `deadline` passes; returns
/// the two halves of the encrypted stream. The socket's read timeout is left at what
/// remained of the deadline; the caller sets its own afterwards.
///
/// # Errors
/// Why the handshake failed (for [`TlsFailures`]): a timeout, the client closing, or
/// rustls's reason (a plain-HTTP client, an untrusted certificate's alert…).
pub(super) fn handshake(
    config: &Arc<ServerConfig>,
    sock: &TcpStream,
    deadline: Instant,
) -> Result<(TlsRead, TlsWrite), String> {
    let mut conn = ServerConnection::new(Arc::clone(config)).map_err(|e| e.to_string())?;
    let mut buf = [0u8; READ_CHUNK_BYTES];
    let mut reader = sock;
    while conn.is_handshaking() {
        flush_tls(&mut conn, sock).map_err(|e| format!("writing the handshake: {e}"))?;
        if !conn.is_handshaking() {
            break;
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err("the handshake did not complete in time".into());
        }
        let _ = sock.set_read_timeout(Some(left));
        let n = match reader.read(&mut buf) {
            Ok(0) => return Err("the client closed during the handshake".into()),
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                return Err("the handshake did not complete in time".into());
            }
            Err(e) => return Err(format!("reading the handshake: {e}")),
        };
        feed(&mut conn, sock, &buf[..n]).map_err(|e| e.to_string())?;
    }
    // TLS 1.3: the server's session tickets follow the client's Finished.
    flush_tls(&mut conn, sock).map_err(|e| format!("writing the handshake: {e}"))?;
    let sock = sock.try_clone().map_err(|e| e.to_string())?;
    let shared = Arc::new(Shared {
        conn: Mutex::new(conn),
        sock,
    });
    Ok((
        TlsRead {
            shared: Arc::clone(&shared),
            buf: Box::new([0u8; READ_CHUNK_BYTES]),
        },
        TlsWrite { shared },
    ))
}

/// The reading half of a client's TLS stream: plaintext from the client.
pub(super) struct TlsRead {
    shared: Arc<Shared>,
    buf: Box<[u8; READ_CHUNK_BYTES]>,
}

impl Read for TlsRead {
    fn read(&mut self, out: &mut [u8]) -> io::Result<usize> {
        loop {
            {
                let mut conn = self.shared.lock()?;
                match conn.reader().read(out) {
                    // Ok(0) is the client's close_notify: the end of the stream.
                    Ok(n) => return Ok(n),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
                    Err(e) => return Err(e),
                }
            }
            // Waiting on the socket without the lock: the writer goes on meanwhile.
            let n = (&self.shared.sock).read(&mut self.buf[..])?;
            if n == 0 {
                return Ok(0);
            }
            let mut conn = self.shared.lock()?;
            feed(&mut conn, &self.shared.sock, &self.buf[..n])?;
            // A key update's answer, an alert: sent under the lock, in order.
            flush_tls(&mut conn, &self.shared.sock)?;
        }
    }
}

/// The writing half of a client's TLS stream: plaintext to the client, encrypted and
/// written at once (under the socket's write timeout).
pub(super) struct TlsWrite {
    shared: Arc<Shared>,
}

impl Write for TlsWrite {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let mut conn = self.shared.lock()?;
        let n = conn.writer().write(data)?;
        flush_tls(&mut conn, &self.shared.sock)?;
        Ok(n)
    }

    fn flush(&mut self) -> io::Result<()> {
        let mut conn = self.shared.lock()?;
        flush_tls(&mut conn, &self.shared.sock)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A self-signed certificate for `localhost` and its key, as PEM, in `dir`.
    fn self_signed(dir: &Path, name: &str) -> (std::path::PathBuf, std::path::PathBuf) {
        let ck = rcgen::generate_simple_self_signed(vec!["localhost".to_owned()]).unwrap();
        let cert = dir.join(format!("{name}.crt"));
        let key = dir.join(format!("{name}.key"));
        std::fs::write(&cert, ck.cert.pem()).unwrap();
        std::fs::write(&key, ck.signing_key.serialize_pem()).unwrap();
        (cert, key)
    }

    fn err(cert: &Path, key: &Path) -> String {
        load_server_config(cert, key).unwrap_err().to_string()
    }

    #[test]
    fn pem_files_are_refused_naming_the_flag_and_the_file() {
        let dir = std::env::temp_dir().join(format!("halfcar-tls-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (cert, key) = self_signed(&dir, "a");
        let (_, other_key) = self_signed(&dir, "b");
        assert!(load_server_config(&cert, &key).is_ok());

        let missing = dir.join("missing.pem");
        let e = err(&missing, &key);
        assert!(
            e.starts_with("--live-tls-cert ")
                && e.contains("missing.pem")
                && e.contains("cannot read"),
            "{e}"
        );
        let e = err(&cert, &missing);
        assert!(
            e.starts_with("--live-tls-key ") && e.contains("missing.pem"),
            "{e}"
        );

        // A key file that holds a certificate, not a key.
        let e = err(&cert, &cert);
        assert!(
            e.starts_with("--live-tls-key ") && e.contains("a.crt") && e.contains("private key"),
            "{e}"
        );
        // A certificate file that holds only a key.
        let e = err(&key, &key);
        assert!(
            e.starts_with("--live-tls-cert ") && e.contains("a.key") && e.contains("certificate"),
            "{e}"
        );
        // Garbage in the key file.
        let junk = dir.join("junk.key");
        std::fs::write(
            &junk,
            "-----BEGIN PRIVATE KEY-----\nAAAA\n-----END PRIVATE KEY-----\n",
        )
        .unwrap();
        let e = err(&cert, &junk);
        assert!(
            e.contains("--live-tls-key") && e.contains("junk.key"),
            "{e}"
        );
        // Another certificate's key.
        let e = err(&cert, &other_key);
        assert!(
            e.contains("--live-tls-key")
                && e.contains("b.key")
                && e.contains("not the certificate's"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
