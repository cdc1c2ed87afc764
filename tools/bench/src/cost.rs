//! What the running stack costs: CPU and memory of every process of the whole simulator stack
//! at the Create 2's 66.7 Hz while the robot drives, how that grows with tools watching every
//! topic, and the logger at ten times the normal rate.

use crate::pipeline::{Watchers, spawn_watchers};
use anyhow::Context;
use reckon_ipc_types::{
    Create2Sensors, HeadingSetpoint, Pose, SimTruth, WheelSpeedCommand, registry, setpoint_mode,
};
use reckon_kit::procfs::{cpu_seconds, rss_kib, voluntary_switches};
use reckon_kit::{IpcNode, Prefix, TopicPublisher, monotonic_ns};
use std::path::Path;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// CPU [% of one core] and RSS [KiB] of one process over a run.
#[derive(Debug, Clone)]
pub struct ProcessCost {
    /// Executable name.
    pub name: String,
    /// CPU.
    pub cpu_percent: f64,
    /// RSS at the end.
    pub rss_kib: u64,
    /// Times per second one of its threads went to sleep and was woken again (voluntary
    /// context switches): what costs CPU in an event-driven process.
    pub wakeups_per_s: f64,
}

/// The executable's name, "(standby)" added for a warm standby.
fn executable(pid: u32) -> String {
    let name = std::fs::read(format!("/proc/{pid}/cmdline"))
        .ok()
        .and_then(|c| {
            let first = c.split(|b| *b == 0).next()?.to_vec();
            let path = String::from_utf8_lossy(&first).to_string();
            Some(path.rsplit('/').next().unwrap_or(&path).to_string())
        })
        .unwrap_or_else(|| format!("pid {pid}"));
    let standby = format!("{}=1", reckon_kit::standby::STANDBY_ENV);
    let is_standby = std::fs::read(format!("/proc/{pid}/environ"))
        .is_ok_and(|environ| environ.split(|b| *b == 0).any(|v| v == standby.as_bytes()));
    if is_standby {
        format!("{name} (standby)")
    } else {
        name
    }
}

fn children(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// CPU of `pids` over `seconds` while `during` runs every 100 ms.
fn measure(pids: &[u32], seconds: f64, mut during: impl FnMut()) -> Vec<ProcessCost> {
    let before: Vec<(Option<f64>, Option<u64>)> = pids
        .iter()
        .map(|p| (cpu_seconds(*p), voluntary_switches(*p)))
        .collect();
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < seconds {
        during();
        std::thread::sleep(Duration::from_millis(100));
    }
    let elapsed = start.elapsed().as_secs_f64();
    pids.iter()
        .zip(before)
        .map(|(pid, (cpu_before, switches_before))| ProcessCost {
            name: executable(*pid),
            cpu_percent: match (cpu_before, cpu_seconds(*pid)) {
                (Some(a), Some(b)) => (b - a) / elapsed * 100.0,
                _ => f64::NAN,
            },
            wakeups_per_s: match (switches_before, voluntary_switches(*pid)) {
                (Some(a), Some(b)) => b.saturating_sub(a) as f64 / elapsed,
                _ => f64::NAN,
            },
            rss_kib: rss_kib(*pid).unwrap_or(0),
        })
        .collect()
}

/// CPU of the robot's processes: every process of `costs` but those named in `excluded` (the
/// simulator, the component a benchmark looks at) [% of one core].
pub fn robot_cpu(costs: &[ProcessCost], excluded: &[&str]) -> f64 {
    costs
        .iter()
        .filter(|c| !excluded.contains(&c.name.as_str()))
        .map(|c| c.cpu_percent)
        .sum()
}

/// CPU [%] and RSS [KiB] of the process `name` in `costs` (NaN, 0 if it is not there).
pub fn process_cost(costs: &[ProcessCost], name: &str) -> (f64, u64) {
    costs
        .iter()
        .find(|c| c.name == name)
        .map_or((f64::NAN, 0), |c| (c.cpu_percent, c.rss_kib))
}

struct Daemon {
    child: Child,
    prefix: String,
}

impl Drop for Daemon {
    fn drop(&mut self) {
        crate::daemon::stop_daemon(&mut self.child, &self.prefix, Duration::from_secs(8));
    }
}

/// What the daemon of [`whole_stack`] is started with beyond its embedded configuration.
#[derive(Debug, Clone, Default)]
pub struct StackExtras {
    /// Arguments (e.g. `--enable bridge`).
    pub args: Vec<String>,
    /// Environment.
    pub env: Vec<(String, String)>,
    /// More programs (with their arguments) started with the watchers and stopped with
    /// them (e.g. Foxglove viewers); counted with the watchers' CPU.
    pub tools: Vec<Vec<String>>,
}

/// The whole simulator stack (`reckond` with its embedded configuration: simulator, serial
/// driver, compass driver, estimator, controller, logger) with the robot driving, and
/// `watchers` tools subscribed to every topic: each process's cost over `seconds`, and the
/// watchers' total CPU.
pub fn whole_stack(
    bin_dir: &Path,
    seconds: f64,
    watchers: Watchers,
    extras: &StackExtras,
) -> anyhow::Result<(Vec<ProcessCost>, f64)> {
    let prefix = format!(
        "bs{}_{}{}_{}_",
        std::process::id(),
        watchers.count,
        if watchers.wake { "w" } else { "" },
        extras.args.len()
    );
    let daemon = Daemon {
        child: Command::new(bin_dir.join("reckond"))
            .args(&extras.args)
            .envs(extras.env.iter().map(|(k, v)| (k, v)))
            .env("RECKON_PREFIX", &prefix)
            .env("RUST_LOG", "warn")
            .stderr(std::process::Stdio::null())
            .spawn()?,
        prefix: prefix.clone(),
    };
    let node = IpcNode::new(&Prefix::new(&prefix)?, "bench")?;
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    std::thread::sleep(Duration::from_secs(4));
    let mut tools: Vec<Child> = spawn_watchers(&std::env::current_exe()?, &prefix, watchers)?;
    for tool in &extras.tools {
        let (program, args) = tool.split_first().context("an empty tool command")?;
        tools.push(
            Command::new(program)
                .args(args)
                .stdout(std::process::Stdio::null())
                .spawn()
                .with_context(|| format!("starting {program}"))?,
        );
    }
    let mut pids = vec![daemon.child.id()];
    pids.extend(children(daemon.child.id()));
    let tool_pids: Vec<u32> = tools.iter().map(Child::id).collect();
    let mut all = pids.clone();
    all.extend(&tool_pids);
    std::thread::sleep(Duration::from_secs(1));
    let mut heading = 0.0f64;
    let mut turned = Instant::now();
    let costs = measure(&all, seconds, || {
        // A slow square: hold a heading, turn 90° every 5 s.
        if turned.elapsed() > Duration::from_secs(5) {
            heading =
                reckon_ipc_types::constants::wrap_angle(heading + std::f64::consts::FRAC_PI_2);
            turned = Instant::now();
        }
        let now = monotonic_ns();
        let _ = setpoints.publish(
            HeadingSetpoint {
                yaw_rad: heading,
                speed_mm_s: 150.0,
                deadline_ns: now + 500_000_000,
                mode: setpoint_mode::HOLD_HEADING,
                ..HeadingSetpoint::default()
            },
            now,
        );
    });
    for tool in &mut tools {
        let _ = tool.kill();
        let _ = tool.wait();
    }
    drop(setpoints);
    drop(node);
    drop(daemon);
    let (stack, tools): (Vec<_>, Vec<_>) = costs
        .into_iter()
        .enumerate()
        .partition(|(i, _)| *i < pids.len());
    let tools_cpu = tools.iter().map(|(_, c)| c.cpu_percent).sum();
    Ok((stack.into_iter().map(|(_, c)| c).collect(), tools_cpu))
}

/// The logger process fed every stack topic at `rate_hz` by this process for `seconds`:
/// its CPU [%], its RSS [KiB], samples published, samples in its files and samples missing.
pub fn logger_at(
    bin_dir: &Path,
    rate_hz: f64,
    seconds: f64,
) -> anyhow::Result<(f64, u64, u64, u64, u64)> {
    let prefix = format!("benchlog{}_{:.0}_", std::process::id(), rate_hz);
    let dir = std::env::temp_dir().join(format!("reckon-bench-{prefix}"));
    let _ = std::fs::remove_dir_all(&dir);
    let node = IpcNode::new(&Prefix::new(&prefix)?, "bench")?;
    let mut sensors = TopicPublisher::<Create2Sensors>::new(&node, registry::CREATE2_SENSORS)?;
    let mut dead_reckoning = TopicPublisher::<Pose>::new(&node, registry::DEAD_RECKONING)?;
    let mut fused = TopicPublisher::<Pose>::new(&node, registry::FUSED_POSE)?;
    let mut truth = TopicPublisher::<SimTruth>::new(&node, registry::SIM_TRUTH)?;
    let mut wheels = TopicPublisher::<WheelSpeedCommand>::new(&node, registry::WHEEL_SPEEDS)?;
    let mut logger = Command::new(bin_dir.join("reckon-logger"))
        .args(["--dir", &dir.display().to_string()])
        .env("RECKON_PREFIX", &prefix)
        .env("RUST_LOG", "warn")
        .spawn()?;
    std::thread::sleep(Duration::from_secs(2));
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let frames = (rate_hz * seconds) as u64;
    let cpu_before = cpu_seconds(logger.id());
    let start = Instant::now();
    let mut published = 0;
    for i in 1..=frames {
        let now = monotonic_ns();
        let sample = Create2Sensors {
            left_encoder_counts: (i * 7) as u16,
            right_encoder_counts: (i * 8) as u16,
            battery_voltage_mv: 16000,
            link_state: 1,
            ..Create2Sensors::default()
        };
        let pose = Pose {
            x_m: i as f64 * 1e-3,
            yaw_rad: (i as f64 * 1e-3).sin(),
            valid: 1,
            ..Pose::default()
        };
        sensors.publish(sample, now)?;
        dead_reckoning.publish(pose, now)?;
        fused.publish(pose, now)?;
        truth.publish(
            SimTruth {
                x_m: pose.x_m,
                ..SimTruth::default()
            },
            now,
        )?;
        wheels.publish(
            WheelSpeedCommand {
                left_mm_s: 100,
                right_mm_s: 100,
                valid_until_ns: now + 150_000_000,
                ..WheelSpeedCommand::default()
            },
            now,
        )?;
        published += 5;
        // Pace by the clock, not by sleeps alone (a sleep overshoots at these rates).
        let due = start + period * i as u32;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    let cpu = match (cpu_before, cpu_seconds(logger.id())) {
        (Some(a), Some(b)) => (b - a) / elapsed * 100.0,
        _ => f64::NAN,
    };
    let rss = rss_kib(logger.id()).unwrap_or(0);
    std::thread::sleep(Duration::from_millis(300));
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(logger.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = logger.wait();
    let files = reckon_logger::files::list_files(&dir);
    let check = reckon_logger::files::check_union(&files)?;
    // The heartbeats, status and events of the logger itself are in the files too: count
    // only the five topics published here.
    let mine: u64 = {
        let mut count = 0;
        for path in &files {
            reckon_logger::files::for_each_message(path, |m| {
                if matches!(
                    m.channel.topic.as_str(),
                    "/create2/sensors"
                        | "/odometry/dead_reckoning"
                        | "/odometry/fused"
                        | "/sim/truth"
                        | "/control/wheel_speeds"
                ) {
                    count += 1;
                }
            })?;
        }
        count
    };
    drop((sensors, dead_reckoning, fused, truth, wheels));
    drop(node);
    reckon_kit::node::remove_prefix_files(&prefix);
    let _ = std::fs::remove_dir_all(&dir);
    Ok((cpu, rss, published, mine, check.missing()))
}

/// The Markdown table of the whole stack's cost over `seconds`, with its explanation.
pub fn stack_report(bin_dir: &Path, seconds: f64) -> anyhow::Result<String> {
    eprintln!("  the whole stack, {seconds:.0} s");
    let (costs, _) = whole_stack(bin_dir, seconds, Watchers::NONE, &StackExtras::default())?;
    let total: f64 = costs.iter().map(|c| c.cpu_percent).sum();
    let without_sim: f64 = costs
        .iter()
        .filter(|c| c.name != "reckon-sim")
        .map(|c| c.cpu_percent)
        .sum();
    let rows: Vec<String> = costs
        .iter()
        .map(|c| {
            format!(
                "| {} | {:.2} % | {:.1} | {} KiB |",
                c.name, c.cpu_percent, c.wakeups_per_s, c.rss_kib
            )
        })
        .collect();
    let robot_wakeups: f64 = costs
        .iter()
        .filter(|c| c.name != "reckon-sim")
        .map(|c| c.wakeups_per_s)
        .sum();
    Ok(format!(
        "The whole simulator stack (`reckond` with its embedded configuration) for {seconds:.0} s, the robot \
driving a square at 150 mm/s, the Create 2 streaming at 66.7 Hz and the compass at 75 Hz; CPU from \
/proc utime+stime (10 ms ticks) as % of one core; wake-ups: voluntary context switches of all its \
threads per second; RSS at the end.\n\n\
| process | CPU | wake-ups/s | RSS |\n|---|---|---|---|\n{}\n| **total** | **{total:.2} %** | | |\n| total without the simulator (what runs on the robot) | **{without_sim:.2} %** | **{robot_wakeups:.0}** | |\n\n\
Target: the robot's processes (without the simulator) under 2.5 % of one core.",
        rows.join("\n"),
    ))
}

/// The Markdown section: the whole stack's cost, its growth with watchers, the logger at 10×.
pub fn report(bin_dir: &Path, seconds: f64, samples: usize) -> anyhow::Result<String> {
    let stack = stack_report(bin_dir, seconds)?;
    let mut growth = vec![
        "| extra subscribers on every topic | loop median | loop p99 | stack CPU (robot's processes) | the watchers' own CPU |".to_string(),
        "|---|---|---|---|---|".to_string(),
    ];
    for watchers in [
        Watchers::NONE,
        Watchers::polled(1),
        Watchers::polled(4),
        Watchers::polled(16),
        Watchers::woken(16),
    ] {
        eprintln!("  with {} watchers", watchers.label());
        let latency = crate::pipeline::reckon_three_hops(bin_dir, samples / 2, watchers)?;
        let (costs, tools_cpu) =
            whole_stack(bin_dir, seconds / 2.0, watchers, &StackExtras::default())?;
        let robot: f64 = costs
            .iter()
            .filter(|c| c.name != "reckon-sim")
            .map(|c| c.cpu_percent)
            .sum();
        growth.push(format!(
            "| {} | {:.1} µs | {:.1} µs | {robot:.2} % | {tools_cpu:.2} % |",
            watchers.label(),
            latency.median,
            latency.p99
        ));
    }
    eprintln!("  the logger at 1× and 10×");
    let mut logger = vec![
        "| rate | samples/s published | logger CPU | RSS | samples in the files | missing |"
            .to_string(),
        "|---|---|---|---|---|---|".to_string(),
    ];
    for factor in [1.0, 10.0] {
        let rate = 66.7 * factor;
        let (cpu, rss, published, logged, missing) = logger_at(bin_dir, rate, seconds / 2.0)?;
        logger.push(format!(
            "| {factor:.0}× ({rate:.0} Hz × 5 topics) | {:.0} | {cpu:.2} % | {rss} KiB | {logged} of {published} | {missing} |",
            published as f64 / (seconds / 2.0)
        ));
    }
    Ok(format!(
        "{stack}\n\n\
### Cost growth with tools watching\n\n\
Extra `reckon-bench watch` processes, each subscribed to every sensor, pose and command topic, \
drained on a 20 ms timer as the tools do by default (no listener), and, for comparison, woken on \
every sample (`--wake`). Loop latency: the three-hop measurement of the section above (sensors published \
→ wheel command received), {} loops per row; CPU over {:.0} s.\n\n{}\n\n\
### Logger at 10× the normal rate\n\n\
This process publishes sensors, both poses, truth and wheel commands at 66.7 Hz and at 667 Hz into a \
real `reckon-logger` for {:.0} s; missing = sequence gaps over its files (`reckon log check`).\n\n{}",
        samples / 2,
        seconds / 2.0,
        growth.join("\n"),
        seconds / 2.0,
        logger.join("\n"),
    ))
}
