//! Logger benchmarks: sustained write throughput of the recorder on one core with the real
//! sample types, and the logger process's CPU and file growth at the stack's real rate.

use crate::daemon::cpu_seconds;
use reckon_ipc_types::{Create2Sensors, Pose, SimTruth, registry};
use reckon_logger::files::FileOptions;
use reckon_logger::recorder::Recorder;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

/// Samples/s through `Recorder::record` into a real file (zstd, 256 KiB chunks, 1 s flushes).
pub fn throughput() -> anyhow::Result<(f64, f64, f64)> {
    let dir = std::env::temp_dir().join(format!("reckon-bench-log-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let options = FileOptions {
        dir: dir.clone(),
        max_file_bytes: 1 << 40,
        max_file_ns: u64::MAX / 2,
        chunk_bytes: 256 * 1024,
        metadata: BTreeMap::new(),
    };
    let mut recorder = Recorder::new(options, &Default::default(), 0);
    let mut sensors = Create2Sensors {
        battery_voltage_mv: 16000,
        link_state: 1,
        ..Create2Sensors::default()
    };
    let mut truth = SimTruth::default();
    let mut pose = Pose {
        valid: 1,
        ..Pose::default()
    };
    let frames = 150_000u64;
    let start = Instant::now();
    for i in 1..=frames {
        let now = i * 15_000_000;
        sensors.header.sequence = i;
        sensors.header.published_ns = now;
        sensors.left_encoder_counts = (i * 7) as u16;
        sensors.right_encoder_counts = (i * 8) as u16;
        truth.header = sensors.header;
        truth.x_m = i as f64 * 1e-3;
        pose.header = sensors.header;
        pose.x_m = i as f64 * 1e-3 + 1e-6 * (i % 17) as f64;
        pose.yaw_rad = (i as f64 * 1e-4).sin();
        for (topic, bytes) in [
            (
                registry::CREATE2_SENSORS,
                reckon_ipc_types::layout::as_bytes(&sensors),
            ),
            (
                registry::SIM_TRUTH,
                reckon_ipc_types::layout::as_bytes(&truth),
            ),
            (
                registry::DEAD_RECKONING,
                reckon_ipc_types::layout::as_bytes(&pose),
            ),
            (
                registry::FUSED_POSE,
                reckon_ipc_types::layout::as_bytes(&pose),
            ),
        ] {
            recorder.record(topic, bytes, &sensors.header, 1, now);
        }
        if i % 66 == 0 {
            recorder.tick(now);
        }
    }
    recorder.finish_file();
    let seconds = start.elapsed().as_secs_f64();
    let samples = recorder.stats.written as f64;
    // Each pose sample also writes a PoseInFrame and a FrameTransform.
    let messages = samples + 2.0 * 2.0 * frames as f64;
    let bytes: u64 = reckon_logger::files::list_files(&dir)
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    let _ = std::fs::remove_dir_all(&dir);
    Ok((
        samples / seconds,
        messages / seconds,
        bytes as f64 / messages,
    ))
}

/// The logger in the running simulator stack: CPU share and bytes per hour over `seconds`.
pub fn at_stack_rate(bin_dir: &Path, seconds: f64) -> anyhow::Result<(f64, f64, u64)> {
    let prefix = format!("bench{}l_", std::process::id());
    let dir = std::env::temp_dir().join(format!("reckon-bench-{prefix}"));
    std::fs::create_dir_all(&dir)?;
    let mcap_dir = dir.join("mcap");
    let config = format!(
        "log_dir = \"{dir}\"\n\n[services.simulator]\ncommand = \"reckon-sim\"\nargs = [\"--link\", \"{{run_dir}}/create2\"]\n\n\
[services.serial-driver]\ncommand = \"reckon-serial-driver\"\nargs = [\"--port\", \"{{run_dir}}/create2\"]\ndepends_on = [\"simulator\"]\n\n\
[services.odometry]\ncommand = \"reckon-odometry\"\nargs = [\"--fresh\", \"--checkpoint\", \"{{run_dir}}/odometry.checkpoint\"]\ndepends_on = [\"serial-driver\"]\n\n\
[services.heading-controller]\ncommand = \"reckon-heading-controller\"\ndepends_on = [\"odometry\"]\n\n\
[services.logger]\ncommand = \"reckon-logger\"\nargs = [\"--dir\", \"{mcap}\"]\n",
        dir = dir.display(),
        mcap = mcap_dir.display()
    );
    let path = dir.join("stack.toml");
    std::fs::write(&path, config)?;
    let mut daemon = std::process::Command::new(bin_dir.join("reckond"))
        .arg(&path)
        .env("RECKON_PREFIX", &prefix)
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::null())
        .spawn()?;
    std::thread::sleep(Duration::from_secs(3));
    let logger = find_child(daemon.id(), "reckon-logger");
    let size = || {
        reckon_logger::files::list_active(&mcap_dir)
            .iter()
            .chain(reckon_logger::files::list_files(&mcap_dir).iter())
            .filter_map(|p| std::fs::metadata(p).ok())
            .map(|m| m.len())
            .sum::<u64>()
    };
    let (cpu_before, size_before) = (logger.and_then(cpu_seconds), size());
    let start = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let elapsed = start.elapsed().as_secs_f64();
    let (cpu_after, size_after) = (logger.and_then(cpu_seconds), size());
    let rss = logger.and_then(crate::daemon::rss_kib).unwrap_or(0);
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(daemon.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = daemon.wait();
    reckon_kit::node::remove_stack_files(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
    let cpu = match (cpu_before, cpu_after) {
        (Some(a), Some(b)) => (b - a) / elapsed * 100.0,
        _ => f64::NAN,
    };
    // Files grow in whole chunks at each 1 s flush: measure over the interval, scale to 1 h.
    let per_hour = (size_after.saturating_sub(size_before)) as f64 / elapsed * 3600.0;
    Ok((cpu, per_hour, rss))
}

fn find_child(parent: u32, name: &str) -> Option<u32> {
    let children =
        std::fs::read_to_string(format!("/proc/{parent}/task/{parent}/children")).ok()?;
    children
        .split_whitespace()
        .filter_map(|p| p.parse::<u32>().ok())
        .find(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/comm")).is_ok_and(|c| c.trim() == name)
        })
}

/// The Markdown section.
pub fn report(bin_dir: &Path) -> anyhow::Result<String> {
    let (samples_s, messages_s, bytes_per_message) = throughput()?;
    let (cpu, per_hour, rss) = at_stack_rate(bin_dir, 20.0)?;
    Ok(format!(
        "| measurement | figure |\n|---|---|\n\
| sustained write throughput, one core, real sample types (sensors, truth, two poses per 15 ms frame) | **{samples_s:.0} samples/s** ({messages_s:.0} MCAP messages/s with the Foxglove PoseInFrame and FrameTransform of each pose; target ≥ 100 000) |\n\
| compressed size | {bytes_per_message:.1} B per MCAP message |\n\
| logger CPU in the running simulator stack (every topic at its real rate, 20 s) | **{cpu:.2} %** of one core (target < 1 %), RSS {rss} KiB |\n\
| file size per hour of the stack | **{:.1} MB/h** |",
        per_hour / 1e6
    ))
}
