//! Memory for the control path: a service the daemon starts with `RECKON_LOCK_MEMORY=1`
//! (`lock_memory = true` in its table) locks its pages (`mlockall`) and pre-faults a stack
//! reserve, so that no page fault waits on the disk or the allocator in the middle of a step.

/// Set by the daemon for a service whose table has `lock_memory = true`.
pub const LOCK_MEMORY_ENV: &str = "RECKON_LOCK_MEMORY";

/// Stack touched once at start, so later steps find it mapped [bytes].
pub const STACK_RESERVE_BYTES: usize = 256 * 1024;

/// What [`lock_memory`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Locked {
    /// Current and future pages are locked.
    All,
    /// The pages mapped now are locked; later ones (iceoryx2's segments) are not, as the
    /// memory-lock limit would refuse them.
    CurrentOnly,
}

/// Locks memory when the daemon asked for it; says what happened (or why not) in the log.
pub fn lock_memory_if_asked() {
    if std::env::var_os(LOCK_MEMORY_ENV).is_none_or(|v| v != "1") {
        return;
    }
    match lock_memory() {
        Ok(Locked::All) => tracing::debug!("memory locked (current and future pages)"),
        Ok(Locked::CurrentOnly) => tracing::warn!(
            "memory lock limit (RLIMIT_MEMLOCK) too small for future pages: only the pages mapped now are locked; raise LimitMEMLOCK= or run with CAP_IPC_LOCK"
        ),
        Err(error) => tracing::warn!("cannot lock memory ({error}): running unlocked"),
    }
}

/// Pre-faults [`STACK_RESERVE_BYTES`] of stack and locks the process's memory: current and
/// future pages when the memory-lock limit allows it (256 MiB or more, or CAP_IPC_LOCK), else
/// the current ones only (locking future pages under a small limit would make iceoryx2's
/// later mappings fail).
pub fn lock_memory() -> Result<Locked, nix::Error> {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    prefault_stack();
    // Enough for a service's own pages and the iceoryx2 segments it maps (tens of MB).
    const ENOUGH_BYTES: u64 = 256 << 20;
    let unlimited = nix::sys::resource::getrlimit(nix::sys::resource::Resource::RLIMIT_MEMLOCK)
        .is_ok_and(|(soft, _)| soft == nix::sys::resource::RLIM_INFINITY || soft >= ENOUGH_BYTES);
    let privileged = has_ipc_lock();
    if unlimited || privileged {
        mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)?;
        Ok(Locked::All)
    } else {
        mlockall(MlockAllFlags::MCL_CURRENT)?;
        Ok(Locked::CurrentOnly)
    }
}

/// True when this process has CAP_IPC_LOCK in its effective set (root usually does, root in a
/// container often does not): only then is the memory-lock limit no limit.
fn has_ipc_lock() -> bool {
    const CAP_IPC_LOCK: u32 = 14;
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|status| {
            status
                .lines()
                .find_map(|line| line.strip_prefix("CapEff:"))
                .and_then(|hex| u64::from_str_radix(hex.trim(), 16).ok())
        })
        .is_some_and(|effective| effective & (1 << CAP_IPC_LOCK) != 0)
}

#[inline(never)]
fn prefault_stack() {
    let mut reserve = [0u8; STACK_RESERVE_BYTES];
    for page in reserve.chunks_mut(4096) {
        page[0] = 1;
    }
    std::hint::black_box(&mut reserve);
}
