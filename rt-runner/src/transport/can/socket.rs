//! The SocketCAN layer: one raw CAN socket, non-blocking, with an exact receive filter
//! and error frames enabled.
//!
//! Everything on the per-cycle path (`send`, `recv_until`) is a plain `read`/`write`/
//! `ppoll` on the file descriptor: no allocation, no blocking past the caller's
//! `CLOCK_MONOTONIC` deadline. The `socketcan` crate is used only to open the socket and
//! set its options, once.

use std::os::fd::AsRawFd;

use can_protocol::CanFrame;
use std::os::fd::{FromRawFd, OwnedFd};

use socketcan::{CanAddr, CanFilter, CanSocket, SocketOptions};

use crate::rt::monotonic_now_ns;

/// Error classes the runner subscribes to (`CAN_RAW_ERR_FILTER`): all of them, so that
/// bus-off, error-passive and restarts are all seen and counted.
pub const ALL_ERRORS_MASK: u32 = libc::CAN_ERR_MASK;

/// Mask for an exact standard-ID filter entry: all 11 ID bits, and the EFF and RTR flags
/// must be clear, so neither a 29-bit frame with the same low bits nor a remote frame
/// with our ID gets through.
const EXACT_SFF_MASK: u32 = libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG;

/// `CAN_ERR_CRTL` detail bits (byte 1) meaning error-passive.
const CRTL_PASSIVE: u8 = (libc::CAN_ERR_CRTL_RX_PASSIVE | libc::CAN_ERR_CRTL_TX_PASSIVE) as u8;
/// `CAN_ERR_CRTL` detail bits (byte 1) meaning error-warning.
const CRTL_WARNING: u8 = (libc::CAN_ERR_CRTL_RX_WARNING | libc::CAN_ERR_CRTL_TX_WARNING) as u8;

/// A CAN error frame as the kernel reports it (`CAN_ERR_FLAG` set in the ID).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ErrorFrame {
    /// Error class bits (`can_id & CAN_ERR_MASK`, e.g. `CAN_ERR_BUSOFF`).
    pub class: u32,
    /// Detail bytes (layout in `linux/can/error.h`).
    pub data: [u8; 8],
}

impl ErrorFrame {
    /// The controller went bus-off: it no longer takes part in the bus.
    pub fn is_bus_off(&self) -> bool {
        self.class & libc::CAN_ERR_BUSOFF != 0
    }

    /// The controller reports error-passive (RX or TX).
    pub fn is_error_passive(&self) -> bool {
        self.class & libc::CAN_ERR_CRTL != 0 && self.data[1] & CRTL_PASSIVE != 0
    }

    /// The controller reports error-warning (RX or TX).
    pub fn is_error_warning(&self) -> bool {
        self.class & libc::CAN_ERR_CRTL != 0 && self.data[1] & CRTL_WARNING != 0
    }

    /// The controller was restarted (after bus-off).
    pub fn is_restarted(&self) -> bool {
        self.class & libc::CAN_ERR_RESTARTED != 0
    }

    /// The raw `can_id` of this error frame (with `CAN_ERR_FLAG`), for injecting it.
    pub fn raw_id(&self) -> u32 {
        libc::CAN_ERR_FLAG | (self.class & libc::CAN_ERR_MASK)
    }
}

/// What one receive attempt produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecvEvent {
    /// A classic data frame with an 11-bit ID, and its receive time (CLOCK_MONOTONIC, ns).
    Frame(CanFrame, u64),
    /// An error frame.
    Error(ErrorFrame),
    /// A frame the filter should have kept out (29-bit, remote or over-long); counted by
    /// the caller.
    Unexpected,
    /// Nothing arrived before the deadline.
    Timeout,
    /// The socket failed (interface down or gone); the errno.
    Down(i32),
}

/// Why a frame could not be sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendError {
    /// The transmit queue is full (`ENOBUFS` / `EAGAIN`): the bus is congested or nobody
    /// acknowledges.
    QueueFull,
    /// The interface is down or gone; the errno.
    Down(i32),
    /// Any other failure; the errno.
    Other(i32),
}

/// A frame transport: the real socket, or an in-memory rig in unit tests.
pub trait FrameIo {
    /// Sends one frame without blocking.
    fn send(&mut self, frame: &CanFrame) -> Result<(), SendError>;
    /// Returns the next received event, waiting at most until `deadline_ns`
    /// (CLOCK_MONOTONIC); a deadline in the past only checks what is queued.
    fn recv_until(&mut self, deadline_ns: u64) -> RecvEvent;
}

/// A raw SocketCAN socket bound to one interface.
#[derive(Debug)]
pub struct RawCanSocket {
    sock: CanSocket,
    iface: String,
}

fn errno() -> i32 {
    std::io::Error::last_os_error().raw_os_error().unwrap_or(0)
}

fn is_down_errno(e: i32) -> bool {
    matches!(e, libc::ENETDOWN | libc::ENODEV | libc::ENXIO | libc::EBADF)
}

/// Why a CAN socket could not be opened. All are refusals: nothing was sent.
#[derive(Debug, thiserror::Error)]
pub enum SocketError {
    /// An empty or over-long interface name.
    #[error("cannot open CAN interface `{0}`: expected an interface name of 1 to 15 characters")]
    Name(String),
    /// The interface cannot be resolved or bound, or the socket created (the message
    /// names the interface and suggests a fix).
    #[error("{msg}")]
    Open {
        /// The interface.
        iface: String,
        /// The OS error.
        source: std::io::Error,
        /// The whole message, with the hint.
        msg: String,
    },
    /// A socket option (`what`) could not be set.
    #[error("CAN interface `{iface}`: cannot set {what}: {source}")]
    Option {
        /// The interface.
        iface: String,
        /// The option, e.g. `CAN_RAW_FILTER`.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The interface is administratively down.
    #[error("cannot use CAN interface `{0}`: it is down — `ip link set up {0}`")]
    Down(String),
}

fn open_error(iface: &str, e: std::io::Error) -> SocketError {
    let msg = open_message(iface, &e);
    SocketError::Open {
        iface: iface.to_string(),
        source: e,
        msg,
    }
}

/// Explains an open failure, naming the interface and the likely fix.
fn open_message(iface: &str, e: &std::io::Error) -> String {
    let hint = match e.raw_os_error() {
        Some(libc::ENODEV) => format!(
            " — is the vcan module loaded and the interface created? \
             (`modprobe vcan && ip link add dev {iface} type vcan && ip link set up {iface}`; \
             on a rig check `can.iface` and `ip -details link show`)"
        ),
        Some(libc::EAFNOSUPPORT) | Some(libc::EPROTONOSUPPORT) => {
            " — this kernel has no SocketCAN support (modules `can`, `can-raw`); \
             run the vcan tests in the qemu guest (.ci/vcan-suite.sh)"
                .to_string()
        }
        Some(libc::EPERM) | Some(libc::EACCES) => " — permission denied".to_string(),
        _ => String::new(),
    };
    format!("cannot open CAN interface `{iface}`: {e}{hint}")
}

/// `IFF_UP` from sysfs; `None` if it cannot be read (then the socket errors tell).
fn iface_is_up(iface: &str) -> Option<bool> {
    let text = std::fs::read_to_string(format!("/sys/class/net/{iface}/flags")).ok()?;
    let flags = u32::from_str_radix(text.trim().trim_start_matches("0x"), 16).ok()?;
    Some(flags & libc::IFF_UP as u32 != 0)
}

/// The sysfs root that decides what is real: `/sys`, or `RT_RUNNER_SYSFS_ROOT` (so a test
/// can fake a real `can0`).
pub fn sysfs_root() -> std::path::PathBuf {
    std::env::var_os("RT_RUNNER_SYSFS_ROOT")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| "/sys".into())
}

/// What sysfs says about a CAN interface, for the real-rig guard (`cmd::arming`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IfaceKind {
    /// A virtual interface (vcan): present under `devices/virtual/net`, no device behind it.
    Virtual,
    /// Present, with a device behind it: real hardware.
    Real,
    /// Not classifiable (missing from sysfs, an unreadable tree, a name that is not a
    /// plain interface name); the reason, for the refusal. The guard counts it as real.
    Unknown(String),
}

/// Classifies `iface` under `sysfs_root` (see [`sysfs_root`]). The one function that
/// decides whether an interface is virtual; it fails closed: only an interface that is
/// positively found under `devices/virtual/net` is [`IfaceKind::Virtual`].
pub fn classify_iface(sysfs_root: &std::path::Path, iface: &str) -> IfaceKind {
    // A name with a `/` or a `.`/`..` would walk out of the sysfs directory and could
    // make any path look like a virtual interface.
    if iface.is_empty() || iface.len() > 15 || iface.contains('/') || iface == "." || iface == ".."
    {
        return IfaceKind::Unknown(format!("`{iface}` is not a plain interface name"));
    }
    let present = |p: std::path::PathBuf| -> Result<bool, String> {
        p.try_exists()
            .map_err(|e| format!("cannot read {}: {e}", p.display()))
    };
    let class = sysfs_root.join("class/net").join(iface);
    match present(class.clone()) {
        Err(e) => return IfaceKind::Unknown(e),
        Ok(false) => return IfaceKind::Unknown(format!("{} is missing", class.display())),
        Ok(true) => {}
    }
    match present(sysfs_root.join("devices/virtual/net").join(iface)) {
        Ok(true) => IfaceKind::Virtual,
        Ok(false) => IfaceKind::Real,
        Err(e) => IfaceKind::Unknown(e),
    }
}

impl RawCanSocket {
    /// Opens `iface`, receiving exactly the standard IDs in `rx_ids` and the error classes
    /// in `error_mask`. Errors name the interface and suggest a fix.
    pub fn open(iface: &str, rx_ids: &[u16], error_mask: u32) -> Result<Self, SocketError> {
        let filters: Vec<CanFilter> = rx_ids
            .iter()
            .map(|&id| CanFilter::new(u32::from(id), EXACT_SFF_MASK))
            .collect();
        Self::open_with(iface, Some(&filters), error_mask)
    }

    /// Opens `iface` receiving every frame and every error class (a bus monitor).
    pub fn open_monitor(iface: &str) -> Result<Self, SocketError> {
        Self::open_with(iface, None, ALL_ERRORS_MASK)
    }

    fn open_with(
        iface: &str,
        filters: Option<&[CanFilter]>,
        error_mask: u32,
    ) -> Result<Self, SocketError> {
        if iface.is_empty() || iface.len() > 15 {
            return Err(SocketError::Name(iface.to_string()));
        }
        // Resolve the name first: a missing interface is the common mistake.
        let addr = CanAddr::from_iface(iface).map_err(|e| open_error(iface, e))?;
        // SAFETY: plain socket(2); the fd is owned by the CanSocket right after.
        let fd = unsafe {
            libc::socket(
                libc::PF_CAN,
                libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC,
                libc::CAN_RAW,
            )
        };
        if fd < 0 {
            return Err(open_error(iface, std::io::Error::last_os_error()));
        }
        // SAFETY: `fd` is a freshly created socket nobody else owns.
        let sock = CanSocket::from(unsafe { OwnedFd::from_raw_fd(fd) });
        let setup = |what: &'static str, r: std::io::Result<()>| {
            r.map_err(|source| SocketError::Option {
                iface: iface.to_string(),
                what,
                source,
            })
        };
        // Filters before bind: a bound socket with the default accept-all filter would
        // queue whatever passes in between (seen under a flood of foreign frames).
        match filters {
            Some([]) => setup("CAN_RAW_FILTER", sock.set_filter_drop_all())?,
            Some(f) => setup("CAN_RAW_FILTER", sock.set_filters(f))?,
            None => setup("CAN_RAW_FILTER", sock.set_filter_accept_all())?,
        }
        setup("CAN_RAW_ERR_FILTER", sock.set_error_filter(error_mask))?;
        // SAFETY: `addr` is a valid sockaddr_can of CanAddr::len() bytes.
        let r = unsafe {
            libc::bind(
                fd,
                addr.as_sockaddr_ptr(),
                CanAddr::len() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(open_error(iface, std::io::Error::last_os_error()));
        }
        if iface_is_up(iface) == Some(false) {
            return Err(SocketError::Down(iface.to_string()));
        }
        Ok(Self {
            sock,
            iface: iface.to_string(),
        })
    }

    /// The interface name.
    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// Asks for a receive buffer of `bytes` (root may exceed `rmem_max`); best effort.
    pub fn set_recv_buffer(&self, bytes: usize) {
        let v = bytes.min(i32::MAX as usize) as libc::c_int;
        for opt in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
            // SAFETY: plain setsockopt with a valid int option value.
            let r = unsafe {
                libc::setsockopt(
                    self.sock.as_raw_fd(),
                    libc::SOL_SOCKET,
                    opt,
                    (&v as *const libc::c_int).cast(),
                    std::mem::size_of::<libc::c_int>() as libc::socklen_t,
                )
            };
            if r == 0 {
                return;
            }
        }
    }

    /// Sends a raw `can_id` (with flags, e.g. an error frame for tests) and payload.
    pub fn send_raw(&self, can_id: u32, data: &[u8]) -> Result<(), SendError> {
        // SAFETY: can_frame is plain integers; all-zero is a valid value.
        let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
        raw.can_id = can_id;
        let n = data.len().min(8);
        raw.can_dlc = n as u8;
        raw.data[..n].copy_from_slice(&data[..n]);
        self.write_raw(&raw)
    }

    fn write_raw(&self, raw: &libc::can_frame) -> Result<(), SendError> {
        let size = std::mem::size_of::<libc::can_frame>();
        loop {
            // SAFETY: `raw` is a valid, fully initialised can_frame of `size` bytes.
            let n = unsafe {
                libc::write(
                    self.sock.as_raw_fd(),
                    (raw as *const libc::can_frame).cast(),
                    size,
                )
            };
            if n == size as isize {
                return Ok(());
            }
            if n >= 0 {
                // CAN_RAW never writes part of a frame; treat it as a failed send.
                return Err(SendError::Other(libc::EIO));
            }
            match errno() {
                libc::EINTR => continue,
                libc::ENOBUFS | libc::EAGAIN => return Err(SendError::QueueFull),
                e if is_down_errno(e) => return Err(SendError::Down(e)),
                e => return Err(SendError::Other(e)),
            }
        }
    }

    /// Waits until the socket is writable or `deadline_ns` passes; true if writable.
    pub fn wait_writable(&self, deadline_ns: u64) -> bool {
        self.poll_until(libc::POLLOUT, deadline_ns)
    }

    fn poll_until(&self, events: libc::c_short, deadline_ns: u64) -> bool {
        loop {
            let now = monotonic_now_ns();
            if now >= deadline_ns {
                return false;
            }
            let left = deadline_ns - now;
            let ts = libc::timespec {
                tv_sec: (left / 1_000_000_000) as libc::time_t,
                tv_nsec: (left % 1_000_000_000) as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd: self.sock.as_raw_fd(),
                events,
                revents: 0,
            };
            // SAFETY: one valid pollfd, a valid timeout, no signal mask change.
            let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
            if r > 0 {
                // POLLERR/POLLHUP also end the wait: the next read/write reports the error.
                return true;
            }
            if r < 0 && errno() != libc::EINTR {
                return true;
            }
            // r == 0 re-checks the clock (ppoll may round the timeout down); EINTR retries
            // with what is left, so a signal never shortens the wait.
        }
    }
}

impl FrameIo for RawCanSocket {
    fn send(&mut self, frame: &CanFrame) -> Result<(), SendError> {
        // SAFETY: can_frame is plain integers; all-zero is a valid value.
        let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
        raw.can_id = u32::from(frame.id) & libc::CAN_SFF_MASK;
        raw.can_dlc = frame.dlc.min(8);
        raw.data = frame.data;
        self.write_raw(&raw)
    }

    fn recv_until(&mut self, deadline_ns: u64) -> RecvEvent {
        let size = std::mem::size_of::<libc::can_frame>();
        loop {
            // SAFETY: can_frame is plain integers; all-zero is a valid value.
            let mut raw: libc::can_frame = unsafe { std::mem::zeroed() };
            // SAFETY: reading at most `size` bytes into a can_frame of `size` bytes.
            let n = unsafe {
                libc::read(
                    self.sock.as_raw_fd(),
                    (&mut raw as *mut libc::can_frame).cast(),
                    size,
                )
            };
            if n == size as isize {
                let t_ns = monotonic_now_ns();
                if raw.can_id & libc::CAN_ERR_FLAG != 0 {
                    return RecvEvent::Error(ErrorFrame {
                        class: raw.can_id & libc::CAN_ERR_MASK,
                        data: raw.data,
                    });
                }
                if raw.can_id & (libc::CAN_EFF_FLAG | libc::CAN_RTR_FLAG) != 0 || raw.can_dlc > 8 {
                    return RecvEvent::Unexpected;
                }
                return RecvEvent::Frame(
                    CanFrame {
                        id: (raw.can_id & libc::CAN_SFF_MASK) as u16,
                        dlc: raw.can_dlc,
                        data: raw.data,
                    },
                    t_ns,
                );
            }
            if n >= 0 {
                // A CAN FD or short frame: not ours.
                return RecvEvent::Unexpected;
            }
            match errno() {
                libc::EINTR => continue,
                libc::EAGAIN => {
                    if !self.poll_until(libc::POLLIN, deadline_ns) {
                        return RecvEvent::Timeout;
                    }
                }
                e if is_down_errno(e) => return RecvEvent::Down(e),
                // ENETDOWN is the usual one; anything else is just as fatal for this link.
                e => return RecvEvent::Down(e),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frame_classes() {
        let busoff = ErrorFrame {
            class: libc::CAN_ERR_BUSOFF,
            data: [0; 8],
        };
        assert!(busoff.is_bus_off() && !busoff.is_error_passive());
        let mut data = [0u8; 8];
        data[1] = libc::CAN_ERR_CRTL_RX_PASSIVE as u8;
        let passive = ErrorFrame {
            class: libc::CAN_ERR_CRTL,
            data,
        };
        assert!(passive.is_error_passive() && !passive.is_bus_off() && !passive.is_error_warning());
        assert_eq!(passive.raw_id(), libc::CAN_ERR_FLAG | libc::CAN_ERR_CRTL);
        let restarted = ErrorFrame {
            class: libc::CAN_ERR_RESTARTED,
            data: [0; 8],
        };
        assert!(restarted.is_restarted());
    }

    #[test]
    fn classification_fails_closed() {
        let root = std::env::temp_dir().join(format!("halfcar-sysfs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(root.join("class/net/can7")).unwrap();
        std::fs::create_dir_all(root.join("class/net/vcan3")).unwrap();
        std::fs::create_dir_all(root.join("devices/virtual/net/vcan3")).unwrap();
        // Virtual only without the class entry: not positively present, so not virtual.
        std::fs::create_dir_all(root.join("devices/virtual/net/ghost0")).unwrap();
        assert_eq!(classify_iface(&root, "vcan3"), IfaceKind::Virtual);
        assert_eq!(classify_iface(&root, "can7"), IfaceKind::Real);
        for name in [
            "can8",
            "ghost0",
            "",
            "..",
            "../../x",
            "averyveryverylongname",
        ] {
            assert!(
                matches!(classify_iface(&root, name), IfaceKind::Unknown(_)),
                "{name:?}: {:?}",
                classify_iface(&root, name)
            );
        }
        // A sysfs root that is not there at all classifies nothing as virtual.
        assert!(matches!(
            classify_iface(&root.join("nope"), "vcan3"),
            IfaceKind::Unknown(_)
        ));
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn open_names_the_interface() {
        // The host kernel may lack CAN entirely or just the interface; either way the
        // message must name the interface.
        let e = RawCanSocket::open("nocan7", &[0x110], ALL_ERRORS_MASK).unwrap_err();
        assert!(
            matches!(&e, SocketError::Open { iface, .. } if iface == "nocan7"),
            "{e}"
        );
        assert!(
            e.to_string().contains("cannot open CAN interface `nocan7`"),
            "{e}"
        );
        let e = RawCanSocket::open("", &[], 0).unwrap_err();
        assert!(matches!(e, SocketError::Name(_)), "{e}");
        assert!(e.to_string().contains("1 to 15 characters"), "{e}");
    }
}
