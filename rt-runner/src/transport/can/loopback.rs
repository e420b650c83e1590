//! An in-memory rig (and controller ECU, [`LoopbackEcu`]) behind the [`FrameIo`] trait: [`CanActuators`](super::CanActuators)
//! talks to a [`RigCore`] without a socket, so the link logic, the E2E handling and
//! every injected fault can be tested on a host without SocketCAN (and without real
//! time: waits end as soon as nothing is queued). A [`LoopbackHandle`] reaches the rig
//! while the link is owned by a bench. The rig's clock is synthetic: it stands still
//! until [`LoopbackHandle::advance_ns`] moves it, so watchdog tests are deterministic.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, MutexGuard};

use can_protocol::CanFrame;

use super::ecu_core::{EcuCore, EcuStats};
use super::rig_core::{RigCore, RigStats, SafeCause};
use super::socket::{ErrorFrame, FrameIo, RecvEvent, SendError};

/// Receive timeouts (≈ cycles) between two RigStatus heartbeats of the loopback rig.
const LOOPBACK_STATUS_EVERY_CYCLES: u64 = 10;

struct Shared {
    core: RigCore,
    queue: VecDeque<(u64, RecvEvent)>,
    /// Receive waits that found nothing (≈ cycles: every `read_feedback` ends with one).
    timeouts: u64,
    delay_cycles: u64,
    sent: Option<Vec<CanFrame>>,
    queue_full_next: u32,
    down: bool,
    /// The rig's synthetic clock, ns.
    now_ns: u64,
}

/// A rig answering synchronously, with an optional answer delay in cycles.
pub struct LoopbackRig {
    shared: Arc<Mutex<Shared>>,
}

/// Controls a [`LoopbackRig`] from outside the link.
#[derive(Clone)]
pub struct LoopbackHandle {
    shared: Arc<Mutex<Shared>>,
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl LoopbackRig {
    /// A loopback around `core`, capturing the frames the runner sends if `capture`.
    pub fn new(core: RigCore, capture: bool) -> Self {
        Self {
            shared: Arc::new(Mutex::new(Shared {
                core,
                queue: VecDeque::with_capacity(1024),
                timeouts: 0,
                delay_cycles: 0,
                sent: capture.then(|| Vec::with_capacity(1 << 16)),
                queue_full_next: 0,
                down: false,
                now_ns: 0,
            })),
        }
    }

    /// A handle to steer the rig while a bench owns the link.
    pub fn handle(&self) -> LoopbackHandle {
        LoopbackHandle {
            shared: self.shared.clone(),
        }
    }
}

impl LoopbackHandle {
    /// Another runner's socket on the same bus and rig: a second session against a rig
    /// that served the first (the rig's state, counters and watchdog carry over).
    pub fn second_session(&self) -> LoopbackRig {
        LoopbackRig {
            shared: self.shared.clone(),
        }
    }

    /// Answers become visible this many cycles after their command (0: at once).
    pub fn set_delay_cycles(&self, n: u64) {
        lock(&self.shared).delay_cycles = n;
    }

    /// The interface is gone: every call fails with `ENETDOWN`.
    pub fn set_down(&self, down: bool) {
        lock(&self.shared).down = down;
    }

    /// The next `n` sends find the transmit queue full.
    pub fn set_queue_full_next(&self, n: u32) {
        lock(&self.shared).queue_full_next = n;
    }

    /// Queues an error frame for the runner.
    pub fn inject_error(&self, e: ErrorFrame) {
        lock(&self.shared).queue.push_back((0, RecvEvent::Error(e)));
    }

    /// Queues an arbitrary frame for the runner (foreign IDs, forged feedback).
    pub fn inject_frame(&self, f: CanFrame) {
        lock(&self.shared)
            .queue
            .push_back((0, RecvEvent::Frame(f, 0)));
    }

    /// Every frame the runner sent so far (empty unless capturing).
    pub fn sent(&self) -> Vec<CanFrame> {
        lock(&self.shared).sent.clone().unwrap_or_default()
    }

    /// The rig's counters.
    pub fn rig_stats(&self) -> RigStats {
        *lock(&self.shared).core.stats()
    }

    /// Moves the rig's clock on by `ns` and lets the rig act on it (watchdog, ramp).
    pub fn advance_ns(&self, ns: u64) {
        let mut s = lock(&self.shared);
        s.now_ns += ns;
        let now = s.now_ns;
        s.core.tick(now);
    }

    /// Queues the rig's RigStatus heartbeat for the runner, as rig-sim sends it every
    /// status period; false if the rig sends none (`no_heartbeat`).
    pub fn queue_rig_status(&self) -> bool {
        let mut s = lock(&self.shared);
        let uptime_ms = (s.now_ns / 1_000_000) as u32;
        match s.core.status_frame(uptime_ms) {
            Some(f) => {
                s.queue.push_back((0, RecvEvent::Frame(f, 0)));
                true
            }
            None => false,
        }
    }

    /// Why the rig has latched its safe state, if it has.
    pub fn rig_safe_state(&self) -> Option<SafeCause> {
        lock(&self.shared).core.safe_state()
    }
}

impl FrameIo for LoopbackRig {
    fn send(&mut self, frame: &CanFrame) -> Result<(), SendError> {
        let mut s = lock(&self.shared);
        if s.down {
            return Err(SendError::Down(libc::ENETDOWN));
        }
        if s.queue_full_next > 0 {
            s.queue_full_next -= 1;
            return Err(SendError::QueueFull);
        }
        if let Some(sent) = &mut s.sent {
            sent.push(*frame);
        }
        let now = s.now_ns;
        if let Some((_, answer)) = s.core.on_frame(frame, now) {
            let visible = s.timeouts + s.delay_cycles;
            s.queue.push_back((visible, RecvEvent::Frame(answer, 0)));
        }
        Ok(())
    }

    fn recv_until(&mut self, _deadline_ns: u64) -> RecvEvent {
        let mut s = lock(&self.shared);
        if s.down {
            return RecvEvent::Down(libc::ENETDOWN);
        }
        match s.queue.front() {
            Some(&(visible, ev)) if visible <= s.timeouts => {
                s.queue.pop_front();
                ev
            }
            _ => {
                s.timeouts += 1;
                // The rig's heartbeat, every few cycles, as a rig on a bus sends it.
                if s.timeouts % LOOPBACK_STATUS_EVERY_CYCLES == 1 {
                    let uptime_ms = s.timeouts as u32;
                    if let Some(f) = s.core.status_frame(uptime_ms) {
                        let visible = s.timeouts;
                        let t_ns = crate::rt::monotonic_now_ns();
                        s.queue.push_back((visible, RecvEvent::Frame(f, t_ns)));
                    }
                }
                RecvEvent::Timeout
            }
        }
    }
}

/// An in-memory controller ECU behind the [`FrameIo`] trait: a
/// [`CanController`](super::CanController) talks to an [`EcuCore`] without a socket.
/// Its answers become visible `late_cycles` receive waits after the body frame that
/// completed their set (from the fault plan's `inject_from` answer on), the cycle
/// equivalent of `ecu-sim --late-us`.
pub struct LoopbackEcu {
    shared: Arc<Mutex<EcuShared>>,
}

/// Controls a [`LoopbackEcu`] from outside the link.
#[derive(Clone)]
pub struct LoopbackEcuHandle {
    shared: Arc<Mutex<EcuShared>>,
}

struct EcuShared {
    core: EcuCore,
    queue: VecDeque<(u64, RecvEvent)>,
    timeouts: u64,
    late_cycles: u64,
    sent: Vec<CanFrame>,
    answered: Vec<CanFrame>,
}

fn lock_ecu(m: &Mutex<EcuShared>) -> MutexGuard<'_, EcuShared> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl LoopbackEcu {
    /// A loopback around `core`, answering `late_cycles` late once its faults apply.
    pub fn new(core: EcuCore, late_cycles: u64) -> Self {
        Self {
            shared: Arc::new(Mutex::new(EcuShared {
                core,
                queue: VecDeque::with_capacity(64),
                timeouts: 0,
                late_cycles,
                sent: Vec::with_capacity(1 << 14),
                answered: Vec::with_capacity(1 << 14),
            })),
        }
    }

    /// A handle to inspect the ECU while a bench owns the link.
    pub fn handle(&self) -> LoopbackEcuHandle {
        LoopbackEcuHandle {
            shared: self.shared.clone(),
        }
    }
}

impl LoopbackEcuHandle {
    /// The ECU's counters.
    pub fn stats(&self) -> EcuStats {
        *lock_ecu(&self.shared).core.stats()
    }
}

impl FrameIo for LoopbackEcu {
    fn send(&mut self, frame: &CanFrame) -> Result<(), SendError> {
        let mut s = lock_ecu(&self.shared);
        s.sent.push(*frame);
        if let Some((n, answers)) = s.core.on_frame(frame) {
            let late = if n >= s.core.faults().inject_from.max(1) {
                s.late_cycles
            } else {
                0
            };
            let visible = s.timeouts + late;
            for a in answers {
                s.answered.push(a);
                s.queue.push_back((visible, RecvEvent::Frame(a, 0)));
            }
        }
        Ok(())
    }

    fn recv_until(&mut self, _deadline_ns: u64) -> RecvEvent {
        let mut s = lock_ecu(&self.shared);
        match s.queue.front() {
            Some(&(visible, ev)) if visible <= s.timeouts => {
                s.queue.pop_front();
                ev
            }
            _ => {
                s.timeouts += 1;
                RecvEvent::Timeout
            }
        }
    }
}
