//! Restart latency of reckond (SIGKILL → first heartbeat of the replacement, backoff 0) and
//! the CPU the daemon and the services use while the stack idles on the simulator.

use crate::stats::summarise;
use anyhow::{Context, bail};
use iceoryx2::prelude::*;
use reckon_ipc_types::{DaemonEvent, event_kind, registry};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicSubscriber};
use std::path::Path;
use std::time::{Duration, Instant};

pub use reckon_kit::procfs::{cpu_seconds, rss_kib};

struct Stack {
    child: std::process::Child,
    prefix: String,
    dir: std::path::PathBuf,
}

/// Stops a `reckond` the benchmarks started (SIGTERM, SIGKILL after `grace`) and removes its
/// prefix's shared memory and its run dir.
pub fn stop_daemon(child: &mut std::process::Child, prefix: &str, grace: Duration) {
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(child.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let start = Instant::now();
    while start.elapsed() < grace {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let _ = child.kill();
    let _ = child.wait();
    reckon_kit::node::remove_stack_files(prefix);
}

impl Drop for Stack {
    fn drop(&mut self) {
        stop_daemon(&mut self.child, &self.prefix, Duration::from_secs(5));
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn start_stack(bin_dir: &Path, tag: &str) -> anyhow::Result<Stack> {
    let prefix = format!("bench{}{tag}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("reckon-bench-{prefix}"));
    std::fs::create_dir_all(&dir)?;
    let config = format!(
        r#"log_dir = "{dir}"

[services.simulator]
command = "reckon-sim"
args = ["--link", "{{run_dir}}/create2"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 1000
period_s = 1

[services.serial-driver]
command = "reckon-serial-driver"
args = ["--port", "{{run_dir}}/create2"]
depends_on = ["simulator"]
backoff_initial_ms = 0
backoff_max_ms = 0
backoff_jitter = 0.0
max_restarts = 1000
period_s = 1

[services.compass-driver]
command = "reckon-compass-driver"
args = ["--bus", "sim:{{run_dir}}/i2c-1"]
depends_on = ["simulator"]
max_restarts = 1000
period_s = 1
"#,
        dir = dir.display()
    );
    let path = dir.join("stack.toml");
    std::fs::write(&path, config)?;
    let child = std::process::Command::new(bin_dir.join("reckond"))
        .arg(&path)
        .env("RECKON_PREFIX", &prefix)
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::null())
        .spawn()
        .context("starting reckond (build every binary first)")?;
    Ok(Stack { child, prefix, dir })
}

/// Waits for the next event of `kind` for `service`; returns it.
fn next_event(
    waitset: &WaitSet<reckon_kit::Ipc>,
    events: &TopicSubscriber<DaemonEvent>,
    kind: u8,
    service: &str,
    timeout: Duration,
) -> anyhow::Result<DaemonEvent> {
    let deadline = Instant::now() + timeout;
    loop {
        let mut found = None;
        events.drain(|event| {
            if found.is_none() && event.kind == kind && event.service.as_str() == service {
                found = Some(*event);
            }
        })?;
        if let Some(event) = found {
            return Ok(event);
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            bail!(
                "no {} event for {service} within {timeout:?}",
                event_kind::name(kind)
            );
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                left.min(Duration::from_millis(100)),
            )
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
}

/// Kills the serial driver `kills` times and reports the restart latency distribution, then
/// measures the daemon's and the services' CPU over `idle_s` of an idle stack.
pub fn restart_latency(bin_dir: &Path, kills: usize, idle_s: f64) -> anyhow::Result<String> {
    let stack = start_stack(bin_dir, "r")?;
    let prefix = Prefix::new(&stack.prefix)?;
    let node = IpcNode::new(&prefix, "bench")?;
    let events = TopicSubscriber::<DaemonEvent>::new(
        &node,
        registry::DAEMON_EVENTS,
        SubscriberOptions::everything(registry::DAEMON_EVENTS),
    )?;
    let waitset = reckon_kit::node::waitset()?;
    let _guard = waitset
        .attach_notification(events.listener())
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut ready = next_event(
        &waitset,
        &events,
        event_kind::READY,
        "serial-driver",
        Duration::from_secs(20),
    )?;
    let mut latencies_ms = Vec::with_capacity(kills);
    for round in 0..kills {
        // Let the replacement settle (its reader thread opens the port) before the next kill.
        std::thread::sleep(Duration::from_millis(100));
        nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(ready.pid as i32),
            nix::sys::signal::Signal::SIGKILL,
        )?;
        ready = next_event(
            &waitset,
            &events,
            event_kind::READY,
            "serial-driver",
            Duration::from_secs(10),
        )
        .with_context(|| format!("restart {round}"))?;
        latencies_ms.push(ready.value as f64 / 1000.0);
        if round % 20 == 19 {
            eprintln!("  {} of {kills} restarts", round + 1);
        }
    }
    let summary = summarise(&mut latencies_ms);
    // Idle: let the stack run, then read CPU use over the interval.
    std::thread::sleep(Duration::from_secs(1));
    let simulator = next_pid(&stack, "reckon-sim");
    let compass = next_pid(&stack, "reckon-compass-");
    let pids = [
        ("reckond", stack.child.id()),
        ("reckon-serial-driver", ready.pid),
        ("reckon-compass-driver (75 Hz)", compass.unwrap_or(0)),
        ("reckon-sim (OI + HMC5883L)", simulator.unwrap_or(0)),
    ];
    let before: Vec<Option<f64>> = pids.iter().map(|(_, pid)| cpu_seconds(*pid)).collect();
    let start = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(idle_s));
    let elapsed = start.elapsed().as_secs_f64();
    let mut rows = Vec::new();
    for ((name, pid), before) in pids.iter().zip(before) {
        if let (Some(before), Some(after)) = (before, cpu_seconds(*pid)) {
            rows.push(format!(
                "| {name} | {:.2} % | {} KiB |",
                (after - before) / elapsed * 100.0,
                rss_kib(*pid).unwrap_or(0)
            ));
        }
    }
    Ok(format!(
        "| restart latency, SIGKILL of reckon-serial-driver, backoff 0 | n | median | p99 | p99.9 | max |\n|---|---|---|---|---|---|\n{}\n\n\
Measured by the daemon from the SIGCHLD of the killed process to the first heartbeat of the replacement \
(published in its READY event and in `reckon status`). The daemon's wait is deadline-driven and its \
dead-node cleanup runs on a thread of its own, which a restart waits for (200 ms at most). The stack's \
runtime dir is on tmpfs, as `/run/reckon` is on the robot (in a disk-backed /tmp, iceoryx2's fsyncs add \
about 10 ms).\n\n\
CPU over {idle_s:.0} s of the running stack (simulator streaming at 66.7 Hz, nothing driving), from /proc utime+stime (10 ms ticks):\n\n\
| process | CPU (of one core) | RSS |\n|---|---|---|\n{}",
        summary.row("crash detected → replacement ready", "ms"),
        rows.join("\n")
    ))
}

fn next_pid(stack: &Stack, name: &str) -> Option<u32> {
    // Children of the daemon with that executable name.
    let children = std::fs::read_to_string(format!(
        "/proc/{}/task/{}/children",
        stack.child.id(),
        stack.child.id()
    ))
    .ok()?;
    children
        .split_whitespace()
        .filter_map(|p| p.parse::<u32>().ok())
        .find(|pid| {
            std::fs::read_to_string(format!("/proc/{pid}/comm"))
                .is_ok_and(|comm| comm.trim() == name)
        })
}
