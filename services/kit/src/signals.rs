//! SIGTERM/SIGINT as a clean stop, for loops that do not wait on a WaitSet (the services'
//! [`crate::wait::Waiter`] among them).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Set when SIGTERM or SIGINT arrived.
#[derive(Debug, Clone)]
pub struct StopFlag(Arc<AtomicBool>);

impl StopFlag {
    /// Installs the handlers. The flag is set on the first signal; a second SIGINT while the
    /// process is still stopping ends it at once (the usual Ctrl-C Ctrl-C).
    pub fn install() -> anyhow::Result<Self> {
        let flag = Arc::new(AtomicBool::new(false));
        for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
            signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&flag))?;
            signal_hook::flag::register(signal, Arc::clone(&flag))?;
        }
        Ok(Self(flag))
    }

    /// A flag that no signal sets (for tests and embedded use).
    pub fn manual() -> Self {
        Self(Arc::new(AtomicBool::new(false)))
    }

    /// True once a stop was requested.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// Requests a stop.
    pub fn set(&self) {
        self.0.store(true, Ordering::Relaxed);
    }
}
