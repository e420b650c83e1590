//! Liveness of the runner's peers, answered off the real-time thread.
//!
//! Asking iceoryx2 whether a node is alive lists every node of the domain: hundreds of
//! allocations and 50–500 µs. The loop thread must not pay that in a cycle, so a link
//! that misses an answer only *pokes* this watcher (an atomic store and a futex wake) and
//! reads the verdict with an atomic load in a later cycle. The watcher thread is spawned
//! by the main thread before the loop thread raises its priority, so it runs at normal
//! priority (and a SCHED_DEADLINE loop thread, which may not create threads, never has to).

use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::{JoinHandle, Thread};
use std::time::Duration;

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;

use super::service::{Ipc, PeerState};

/// Which peer of the runner a slot watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerSlot {
    /// The controller process.
    Controller = 0,
    /// The shm rig process.
    Rig = 1,
}

impl PeerSlot {
    fn label(self) -> &'static str {
        match self {
            PeerSlot::Controller => "controller",
            PeerSlot::Rig => "shm rig",
        }
    }
}

const STATE_ALIVE: u8 = 0;
const STATE_DEAD: u8 = 1;
const STATE_GONE: u8 = 2;

#[derive(Default)]
struct Slot {
    peer: Mutex<Option<(UniqueNodeId, u32)>>,
    /// Set when the link ends the exchange itself: a peer that exits after our stop
    /// sample is not a lost peer.
    retired: AtomicBool,
    poke: AtomicBool,
    state: AtomicU8,
    queries: AtomicU64,
}

struct Shared {
    bench_id: String,
    stop: AtomicBool,
    slots: [Slot; 2],
    thread: OnceLock<Thread>,
}

/// The watcher thread; stops and joins on drop.
pub struct PeerWatch {
    shared: Arc<Shared>,
    handle: Option<JoinHandle<()>>,
}

/// A link's view of its slot in the watcher: `Send + Sync`, cheap to clone.
#[derive(Clone)]
pub struct PeerHandle {
    shared: Arc<Shared>,
    slot: PeerSlot,
}

impl PeerWatch {
    /// Starts the watcher for `bench_id`. With `realtime`, it runs at SCHED_FIFO 1: above
    /// every normal process (a busy build must not delay the verdict past the miss
    /// limit) and below every real-time thread of the bench.
    pub fn start(bench_id: &str, realtime: bool) -> Result<Self, super::service::ServiceError> {
        let shared = Arc::new(Shared {
            bench_id: bench_id.to_string(),
            stop: AtomicBool::new(false),
            slots: Default::default(),
            thread: OnceLock::new(),
        });
        let s = shared.clone();
        let handle = std::thread::Builder::new()
            .name("halfcar-shm-watch".into())
            .spawn(move || {
                if realtime {
                    let p = libc::sched_param { sched_priority: 1 };
                    // SAFETY: plain syscall on the calling thread. Failure (no privilege)
                    // leaves it at normal priority, which still works, only slower.
                    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) };
                }
                watch_loop(&s)
            })
            .map_err(|e| {
                super::service::ServiceError::Failed(format!(
                    "cannot start the shm liveness watcher: {e}"
                ))
            })?;
        let _ = shared.thread.set(handle.thread().clone());
        Ok(Self {
            shared,
            handle: Some(handle),
        })
    }

    /// The handle a link uses for `slot`.
    pub fn handle(&self, slot: PeerSlot) -> PeerHandle {
        PeerHandle {
            shared: self.shared.clone(),
            slot,
        }
    }
}

impl Drop for PeerWatch {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.thread().unpark();
            let _ = h.join();
        }
    }
}

impl PeerHandle {
    fn slot(&self) -> &Slot {
        &self.shared.slots[self.slot as usize]
    }

    /// Names the peer node to watch (once connected; allocation-free afterwards).
    pub fn register(&self, node: UniqueNodeId, pid: u32) {
        *self.slot().peer.lock().unwrap_or_else(|e| e.into_inner()) = Some((node, pid));
        self.slot().retired.store(false, Ordering::Release);
        self.slot().state.store(STATE_ALIVE, Ordering::Relaxed);
    }

    /// Records a verdict found by the link itself (the final check at the end of a run)
    /// and says so once, like the watcher.
    pub fn set_lost(&self, state: PeerState) {
        let v = match state {
            PeerState::Dead => STATE_DEAD,
            PeerState::Gone => STATE_GONE,
            _ => return,
        };
        if self.slot().state.swap(v, Ordering::AcqRel) == STATE_ALIVE {
            report_lost(&self.shared.bench_id, self.slot, self.pid(), v);
        }
    }

    /// Ends watching: the link is about to stop the peer, whose exit is then expected.
    pub fn retire(&self) {
        self.slot().retired.store(true, Ordering::Release);
    }

    /// Asks for a liveness check. Real-time safe: no allocation, no lock, one futex wake.
    #[inline]
    pub fn poke(&self) {
        self.slot().poke.store(true, Ordering::Release);
        if let Some(t) = self.shared.thread.get() {
            t.unpark();
        }
    }

    /// True once the watcher found the peer dead or gone. Real-time safe.
    #[inline]
    pub fn is_lost(&self) -> bool {
        self.slot().state.load(Ordering::Acquire) != STATE_ALIVE
    }

    /// The last verdict.
    pub fn state(&self) -> PeerState {
        match self.slot().state.load(Ordering::Acquire) {
            STATE_DEAD => PeerState::Dead,
            STATE_GONE => PeerState::Gone,
            _ => PeerState::Alive,
        }
    }

    /// Pid of the registered peer (0 if unknown).
    pub fn pid(&self) -> u32 {
        self.slot()
            .peer
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .map_or(0, |(_, pid)| pid)
    }

    /// Liveness queries run so far.
    pub fn queries(&self) -> u64 {
        self.slot().queries.load(Ordering::Relaxed)
    }
}

fn watch_loop(s: &Shared) {
    while !s.stop.load(Ordering::Relaxed) {
        std::thread::park_timeout(Duration::from_millis(100));
        for (i, slot) in s.slots.iter().enumerate() {
            if !slot.poke.swap(false, Ordering::Acquire) || slot.retired.load(Ordering::Acquire) {
                continue;
            }

            let Some((id, pid)) = *slot.peer.lock().unwrap_or_else(|e| e.into_inner()) else {
                continue;
            };
            slot.queries.fetch_add(1, Ordering::Relaxed);
            let verdict = match Node::<Ipc>::state_of(Config::global_config(), id) {
                Ok(Some(NodeState::Alive(_))) => STATE_ALIVE,
                Ok(Some(NodeState::Dead(_))) => STATE_DEAD,
                Ok(None) => STATE_GONE,
                // Permissions or inconsistent files: no verdict; the miss counter decides.
                _ => STATE_ALIVE,
            };
            if slot.retired.load(Ordering::Acquire) {
                continue;
            }
            let before = slot.state.swap(verdict, Ordering::Release);
            if verdict != STATE_ALIVE && before == STATE_ALIVE {
                let slot_id = if i == 0 {
                    PeerSlot::Controller
                } else {
                    PeerSlot::Rig
                };
                report_lost(&s.bench_id, slot_id, pid, verdict);
            }
        }
    }
}

fn report_lost(bench_id: &str, slot: PeerSlot, pid: u32, verdict: u8) {
    let how = if verdict == STATE_DEAD {
        "died (its iceoryx2 node is dead)"
    } else {
        "is gone (its iceoryx2 node no longer exists)"
    };
    crate::process::stderr_line(format_args!(
        "rt-runner: shm: the {} process of bench '{bench_id}' (pid {pid}) {how}; going to the safe state",
        slot.label()
    ));
}
