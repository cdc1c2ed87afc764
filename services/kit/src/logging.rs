//! `tracing` set-up shared by every process.

/// Logs to stderr, filtered by `RUST_LOG` (default `info`, Zenoh's own crates `warn`). The daemon captures stderr line
/// by line and prefixes the service name, so lines carry no name of their own.
///
/// Zenoh's TLS link warns "Skipping name verification" on every connection: reckon turns that
/// check off on purpose (the fleet's access rules check the certificate's common name, and
/// robots are reached by address), so that crate logs only errors unless `RUST_LOG` names it.
pub fn init() {
    let spec = std::env::var("RUST_LOG").unwrap_or_else(|_| "info,zenoh=warn".into());
    let spec = if spec.contains("zenoh_link_tls") {
        spec
    } else {
        format!("{spec},zenoh_link_tls=error")
    };
    let filter = tracing_subscriber::EnvFilter::try_new(&spec)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .compact()
        .try_init();
}

/// How long a lasting complaint stays quiet before it is logged again [ns].
pub const REPEAT_EVERY_NS: u64 = 10_000_000_000;

/// "Log it again after 10 s": lets a complaint through at once, and the same one again only
/// after [`REPEAT_EVERY_NS`], so that a lasting failure (a bus that keeps failing, a flood of
/// refused commands) neither floods the log nor goes quiet. A different complaint passes at
/// once.
#[derive(Debug, Clone, Default)]
pub struct Limiter {
    last: Option<(String, u64)>,
}

impl Limiter {
    /// True when `complaint` should be logged at `now_ns`.
    pub fn allow(&mut self, complaint: &str, now_ns: u64) -> bool {
        let allowed = match &self.last {
            Some((last, at_ns)) => last != complaint || now_ns >= at_ns + REPEAT_EVERY_NS,
            None => true,
        };
        if allowed {
            self.last = Some((complaint.to_string(), now_ns));
        }
        allowed
    }

    /// Forgets the last complaint (the failure ended): its next one passes at once.
    pub fn reset(&mut self) {
        self.last = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_complaint_passes_once_per_ten_seconds_and_a_new_one_at_once() {
        let mut limiter = Limiter::default();
        let s = 1_000_000_000;
        assert!(limiter.allow("bus failed", 0));
        assert!(!limiter.allow("bus failed", 9 * s));
        assert!(limiter.allow("no device", 9 * s));
        assert!(!limiter.allow("no device", 18 * s));
        assert!(limiter.allow("no device", 19 * s));
    }
}
