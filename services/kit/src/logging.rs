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
