//! `tracing` set-up shared by every process.

/// Logs to stderr, filtered by `RUST_LOG` (default `info`, Zenoh's own crates `warn`). The daemon captures stderr line
/// by line and prefixes the service name, so lines carry no name of their own.
pub fn init() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .compact()
        .try_init();
}
