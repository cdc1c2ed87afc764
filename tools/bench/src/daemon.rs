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

fn start_stack(bin_dir: &Path, tag: &str, standby: bool) -> anyhow::Result<Stack> {
    let prefix = format!("bench{}{tag}_", std::process::id());
    let dir = std::env::temp_dir().join(format!("reckon-bench-{prefix}"));
    std::fs::create_dir_all(&dir)?;
    // Every service restarts at once, as often as the benchmark kills it.
    let table = |name: &str, command: &str, args: &str, depends_on: &str, standby: bool| {
        format!(
            "\n[services.{name}]\ncommand = \"{command}\"\nargs = [{args}]\ndepends_on = [{depends_on}]\n\
backoff_initial_ms = 0\nbackoff_max_ms = 0\nbackoff_jitter = 0.0\nmax_restarts = 1000\nperiod_s = 1\nstandby = {standby}\n"
        )
    };
    let config = [
        format!("log_dir = \"{}\"\n", dir.display()),
        table(
            "simulator",
            "reckon-sim",
            r#""--link", "{run_dir}/create2""#,
            "",
            false,
        ),
        table(
            "serial-driver",
            "reckon-serial-driver",
            r#""--port", "{run_dir}/create2""#,
            r#""simulator""#,
            standby,
        ),
        table(
            "compass-driver",
            "reckon-compass-driver",
            r#""--bus", "sim:{run_dir}/i2c-1""#,
            r#""simulator""#,
            false,
        ),
        table(
            "odometry",
            "reckon-odometry",
            "",
            r#""serial-driver""#,
            standby,
        ),
        table(
            "heading-controller",
            "reckon-heading-controller",
            "",
            r#""odometry""#,
            standby,
        ),
    ]
    .concat();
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

/// What a round waits for: an event of `service` that `matches`.
type Wanted<'a> = (&'a str, &'a dyn Fn(&DaemonEvent) -> bool);

/// Waits until each of `wanted` happened (in any order); returns the first event of each.
fn wait_for(
    waitset: &WaitSet<reckon_kit::Ipc>,
    events: &TopicSubscriber<DaemonEvent>,
    wanted: &[Wanted],
    timeout: Duration,
) -> anyhow::Result<Vec<DaemonEvent>> {
    let deadline = Instant::now() + timeout;
    let mut found: Vec<Option<DaemonEvent>> = vec![None; wanted.len()];
    loop {
        events.drain(|event| {
            for (slot, (service, matches)) in found.iter_mut().zip(wanted) {
                if slot.is_none() && event.service.as_str() == *service && matches(event) {
                    *slot = Some(*event);
                }
            }
        })?;
        if found.iter().all(Option::is_some) {
            return Ok(found.into_iter().flatten().collect());
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            let missing: Vec<&str> = wanted
                .iter()
                .zip(&found)
                .filter(|(_, slot)| slot.is_none())
                .map(|((service, _), _)| *service)
                .collect();
            bail!("an awaited daemon event of {missing:?} did not come within {timeout:?}");
        }
        waitset
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                left.min(Duration::from_millis(100)),
            )
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
}

fn is_ready(event: &DaemonEvent) -> bool {
    event.kind == event_kind::READY
}

fn is_standby_ready(event: &DaemonEvent) -> bool {
    event.kind == event_kind::INFO && event.message.as_str().starts_with("standby ready")
}

/// The control path's services, each killed in turn.
const KILLED: [&str; 3] = ["serial-driver", "odometry", "heading-controller"];

/// A stack whose control-path services were each killed `kills` times: per service the
/// restart latencies [ms], and its pid and its standby's pid now.
struct Killed {
    stack: Stack,
    latencies_ms: Vec<Vec<f64>>,
    pids: Vec<(u32, Option<u32>)>,
}

/// Kills each of [`KILLED`] `kills` times, each time once its replacement (and, with
/// `standby`, its next standby) is ready.
fn kill_rounds(bin_dir: &Path, kills: usize, standby: bool) -> anyhow::Result<Killed> {
    let stack = start_stack(bin_dir, if standby { "w" } else { "c" }, standby)?;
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
    let wanted = |service: &'static str| -> Vec<Wanted<'static>> {
        if standby {
            vec![(service, &is_ready), (service, &is_standby_ready)]
        } else {
            vec![(service, &is_ready)]
        }
    };
    let all: Vec<Wanted> = KILLED.iter().flat_map(|&service| wanted(service)).collect();
    let first = wait_for(&waitset, &events, &all, Duration::from_secs(30))?;
    let per_service = if standby { 2 } else { 1 };
    let mut pids: Vec<(u32, Option<u32>)> = first
        .chunks(per_service)
        .map(|events| (events[0].pid, events.get(1).map(|e| e.pid)))
        .collect();
    let mut latencies_ms = vec![Vec::with_capacity(kills); KILLED.len()];
    for (index, service) in KILLED.iter().enumerate() {
        let wanted = wanted(service);
        for round in 0..kills {
            // Let the replacement settle (the driver's reader opens the port) before the next kill.
            std::thread::sleep(Duration::from_millis(100));
            nix::sys::signal::kill(
                nix::unistd::Pid::from_raw(pids[index].0 as i32),
                nix::sys::signal::Signal::SIGKILL,
            )?;
            let events = wait_for(&waitset, &events, &wanted, Duration::from_secs(10))
                .with_context(|| format!("{service}: restart {round}"))?;
            latencies_ms[index].push(events[0].value as f64 / 1000.0);
            pids[index] = (events[0].pid, events.get(1).map(|e| e.pid));
        }
        eprintln!("  {service}: {kills} restarts");
    }
    Ok(Killed {
        stack,
        latencies_ms,
        pids,
    })
}

/// Kills each control-path service `kills` times without and with a warm standby and reports
/// the restart latency distributions, then measures the daemon's and the services' CPU over
/// `idle_s` of the idle stack (the one with the standbys).
pub fn restart_latency(bin_dir: &Path, kills: usize, idle_s: f64) -> anyhow::Result<String> {
    eprintln!("  cold restarts (a new process each time)");
    let mut cold = kill_rounds(bin_dir, kills, false)?;
    drop(cold.stack);
    eprintln!("  warm standbys (promoted, then a new standby)");
    let mut warm = kill_rounds(bin_dir, kills, true)?;
    let stack = &warm.stack;
    // Idle: let the stack run, then read CPU use over the interval.
    std::thread::sleep(Duration::from_secs(1));
    let simulator = next_pid(stack, "reckon-sim");
    let compass = next_pid(stack, "reckon-compass-");
    let mut pids = vec![("reckond".to_string(), stack.child.id())];
    for (service, (active, standby)) in KILLED.iter().zip(&warm.pids) {
        pids.push((format!("reckon-{service}"), *active));
        pids.push((
            format!("reckon-{service}, its standby"),
            standby.unwrap_or(0),
        ));
    }
    pids.push(("reckon-compass-driver (75 Hz)".into(), compass.unwrap_or(0)));
    pids.push(("reckon-sim (OI + HMC5883L)".into(), simulator.unwrap_or(0)));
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
    let mut latency_rows = Vec::new();
    for (index, service) in KILLED.iter().enumerate() {
        latency_rows.push(
            summarise(&mut cold.latencies_ms[index])
                .row(&format!("{service}, cold: a new process"), "ms"),
        );
        latency_rows.push(
            summarise(&mut warm.latencies_ms[index])
                .row(&format!("{service}, warm standby promoted"), "ms"),
        );
    }
    Ok(format!(
        "| restart latency after SIGKILL, backoff 0 | n | median | p99 | p99.9 | max |\n|---|---|---|---|---|---|\n{}\n\n\
Measured by the daemon from the SIGCHLD of the killed process to the first heartbeat of the replacement \
(published in its READY event and in `reckon status`), {kills} kills of each service, each once the \
replacement and (warm) the next standby were ready. Cold: the daemon spawns a new process once the \
dead-node cleanup (on a thread of its own) is done, and it execs, creates its nodes and ports and \
beats. Warm (`standby = true`): a second process already has its nodes and ports open and waits; the \
daemon signals it (SIGUSR1) at once, it beats, then opens the serial port (driver) or reads the \
checkpoint (estimator), and a new standby starts after the cleanup. The stack's runtime dir is \
{run_dir}.\n\n\
CPU over {idle_s:.0} s of the running stack with the standbys (simulator streaming at 66.7 Hz, nothing driving), from /proc utime+stime (10 ms ticks):\n\n\
| process | CPU (of one core) | RSS |\n|---|---|---|\n{}",
        latency_rows.join("\n"),
        rows.join("\n"),
        run_dir = run_dir_kind(&warm.stack.prefix),
    ))
}

/// "on tmpfs" or "on disk", for the stack's runtime dir.
fn run_dir_kind(prefix: &str) -> String {
    let Ok(prefix) = Prefix::new(prefix) else {
        return "unknown".into();
    };
    let dir = reckon_kit::paths::runtime_dir(&prefix);
    let tmpfs = nix::sys::statfs::statfs(&dir)
        .is_ok_and(|fs| fs.filesystem_type() == nix::sys::statfs::TMPFS_MAGIC);
    format!(
        "{} ({})",
        dir.display(),
        if tmpfs { "tmpfs" } else { "not tmpfs" }
    )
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
