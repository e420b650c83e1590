//! Memory for the real-time thread: mlockall, and touching the stack up front so the
//! first deep call in the loop takes no page fault.

use super::explain::errno_name;
use super::sched::{last_errno, StepOutcome};

pub(super) fn lock_memory() -> StepOutcome {
    // SAFETY: no pointers involved.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        return StepOutcome::Done;
    }
    let errno = last_errno();
    let limit = rlimit(libc::RLIMIT_MEMLOCK)
        .map(|l| format!("{} KiB", l / 1024))
        .unwrap_or_else(|| "unlimited".into());
    StepOutcome::Failed(match errno {
        libc::ENOMEM => format!(
            "mlockall: ENOMEM: RLIMIT_MEMLOCK ({limit}) is smaller than the process and there \
             is no CAP_IPC_LOCK; run as root or raise `ulimit -l`"
        ),
        libc::EPERM => "mlockall: EPERM: needs CAP_IPC_LOCK (or a non-zero RLIMIT_MEMLOCK)".into(),
        e => format!("mlockall: {}", errno_name(e)),
    })
}

/// Soft limit of `resource`, `None` when unlimited or unreadable.
pub(super) fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: valid out-pointer.
    if unsafe { libc::getrlimit(resource, &mut lim) } != 0 || lim.rlim_cur == libc::RLIM_INFINITY {
        None
    } else {
        Some(lim.rlim_cur)
    }
}

/// Lowest usable address of the calling thread's stack, if glibc can tell.
pub(super) fn stack_low_addr() -> Option<usize> {
    // SAFETY: attr is initialised by pthread_getattr_np and destroyed after use.
    unsafe {
        let mut attr: libc::pthread_attr_t = std::mem::zeroed();
        if libc::pthread_getattr_np(libc::pthread_self(), &mut attr) != 0 {
            return None;
        }
        let mut addr: *mut libc::c_void = std::ptr::null_mut();
        let mut size: libc::size_t = 0;
        let rc = libc::pthread_attr_getstack(&attr, &mut addr, &mut size);
        libc::pthread_attr_destroy(&mut attr);
        (rc == 0).then_some(addr as usize)
    }
}

/// Touches up to `bytes` of stack below the caller, clamped to what is left.
pub(super) fn prefault_stack(bytes: usize) -> (StepOutcome, usize) {
    // Leave room for the frames of whatever the loop calls after setup and for
    // the guard page; a prefault that overflows would abort the process.
    const HEADROOM_BYTES: usize = 64 * 1024;
    let marker = 0u8;
    let sp = std::hint::black_box(&marker) as *const u8 as usize;
    let available = stack_low_addr()
        .and_then(|low| sp.checked_sub(low))
        .map(|left| left.saturating_sub(HEADROOM_BYTES));
    let (n, outcome) = match available {
        Some(left) if left < bytes => (
            left,
            StepOutcome::Failed(format!(
                "clamped to {} KiB of {} KiB requested: the thread stack is too small",
                left / 1024,
                bytes / 1024
            )),
        ),
        Some(_) => (bytes, StepOutcome::Done),
        None => (
            0,
            StepOutcome::Failed("stack bounds unknown (pthread_getattr_np failed)".into()),
        ),
    };
    touch_stack(n);
    (outcome, n)
}

/// One frame of [`touch_stack`]; small enough that a frame never skips a guard page.
pub(super) const STACK_CHUNK_BYTES: usize = 16 * 1024;

/// Writes one byte per page into a local array, recursing for more; never
/// inlined so each call really gets a fresh frame below the previous one.
#[inline(never)]
pub(super) fn touch_stack(bytes: usize) {
    const PAGE: usize = 4096;
    let mut frame = [0u8; STACK_CHUNK_BYTES];
    let mut i = 0;
    while i < STACK_CHUNK_BYTES.min(bytes) {
        // SAFETY: i < STACK_CHUNK_BYTES; volatile so the write is not elided.
        unsafe { std::ptr::write_volatile(frame.as_mut_ptr().add(i), 1) };
        i += PAGE;
    }
    if bytes > STACK_CHUNK_BYTES {
        touch_stack(bytes - STACK_CHUNK_BYTES);
    }
    // Using the frame after the recursive call keeps it from becoming a tail call.
    std::hint::black_box(&frame);
}
