//! `reckon-soak`: runs the whole stack on the simulator for a given time while killing and
//! hanging random services every 1–3 s and injecting link and sensor faults, with the robot
//! driving a square the whole time; then prints what it survived.
//!
//! With `--load cpu`, a CPU hog runs on every core at normal priority the whole time (the
//! services keep their shipped realtime priorities). Besides faults survived and samples lost it
//! counts **missed safety deadlines**: the robot still moving more than
//! [`SAFETY_LIMIT_NS`] after the last wheel command (the serial driver's 250 ms dead-man plus
//! two Create frames and margin).
//!
//! Not part of the default test run. Example (30 minutes):
//!     cargo build --release --workspace && target/release/reckon-soak --minutes 30 --load cpu
//!
//! It uses its own iceoryx2 prefix and temp dir, like a test, and removes them at the end.
//! Run it from a copy of `target/release/` if you keep building while it runs (the daemon
//! restarts services from the binaries next to it).

use clap::Parser;
use reckon_ipc_types::{
    DaemonEvent, HeadingSetpoint, SimTruth, WheelSpeedCommand, constants::wrap_angle, event_kind,
    registry, setpoint_mode,
};
use reckon_kit::TopicPublisher;
use reckon_kit::topic::{SubscriberOptions, TopicReader};
use reckon_sim::rng::Rng;
use reckon_tests::{Harness, scenario, wait_until};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// Soak test of the whole stack under random faults.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// How long [min].
    #[arg(long, default_value_t = 30.0)]
    minutes: f64,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Shortest time between faults [ms].
    #[arg(long, default_value_t = 1000)]
    min_gap_ms: u64,
    /// Longest time between faults [ms].
    #[arg(long, default_value_t = 3000)]
    max_gap_ms: u64,
    /// Also write the figures (markdown) to this file.
    #[arg(long)]
    report: Option<std::path::PathBuf>,
    /// `cpu`: a CPU hog on every core for the whole run.
    #[arg(long, value_parser = ["cpu"])]
    load: Option<String>,
}

/// The robot must have stopped this long after the last wheel command: the driver's dead-man
/// (250 ms), two Create frames (30 ms) and margin.
const SAFETY_LIMIT_NS: u64 = 400_000_000;

/// A speed above this is moving [mm/s].
const MOVING_MM_S: f64 = 10.0;

const SERVICES: [&str; 6] = [
    "serial-driver",
    "compass-driver",
    "odometry",
    "heading-controller",
    "logger",
    "simulator",
];

/// One fault of the schedule: a `reckon` command line and its kind for the tally.
fn pick_fault(rng: &mut Rng) -> (String, Vec<String>) {
    let service = SERVICES[(rng.next_u64() % SERVICES.len() as u64) as usize].to_string();
    let ms = |rng: &mut Rng, low: f64, high: f64| format!("{:.0}", rng.range(low, high));
    let roll = rng.uniform();
    let args: Vec<String> = if roll < 0.3 {
        vec!["fault".into(), "kill".into(), service.clone()]
    } else if roll < 0.5 {
        // Shorter than the heartbeat timeout: it resumes; longer: it is killed and restarted.
        let hang = ms(rng, 300.0, 2500.0);
        vec![
            "fault".into(),
            "hang".into(),
            service.clone(),
            "--for".into(),
            hang,
        ]
    } else {
        let kinds: [(&str, &str); 8] = [
            ("serial", "garbage"),
            ("serial", "drop"),
            ("serial", "insert"),
            ("serial", "text"),
            ("serial", "unplug"),
            ("encoder", "glitch"),
            ("compass", "emi"),
            ("compass", "bus-error"),
        ];
        let (group, kind) = kinds[(rng.next_u64() % kinds.len() as u64) as usize];
        let mut args = vec!["fault".into(), group.into(), kind.into()];
        if group != "encoder" {
            args.extend(["--for".into(), ms(rng, 300.0, 2000.0)]);
        }
        if kind == "garbage" || kind == "drop" || kind == "insert" {
            args.extend(["--rate".into(), "0.01".into()]);
        }
        if kind == "bus-error" {
            args.extend(["--rate".into(), "0.5".into()]);
        }
        args
    };
    let kind = match args[1].as_str() {
        "kill" | "hang" => format!("{} {service}", args[1]),
        _ => format!("{} {}", args[1], args[2]),
    };
    (kind, args)
}

fn main() -> anyhow::Result<()> {
    reckon_kit::build_info::answer_query();
    let args = Args::parse();
    anyhow::ensure!(
        args.minutes > 0.0 && args.min_gap_ms > 0 && args.min_gap_ms <= args.max_gap_ms,
        "--minutes must be positive and 0 < --min-gap-ms ≤ --max-gap-ms"
    );
    let duration = Duration::from_secs_f64(args.minutes * 60.0);
    let harness = Harness::new("soak", duration + Duration::from_secs(600));
    let config = harness.shipped_config(true);
    let output = harness.dir.join("reckond.out");
    let daemon = scenario::start_daemon(&harness, &config, &output)?;
    eprintln!(
        "soak: stack up (prefix {}); {} min of faults every {}–{} ms",
        harness.prefix, args.minutes, args.min_gap_ms, args.max_gap_ms
    );

    let hogs = if args.load.is_some() {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        for _ in 0..cores {
            let mut hog = std::process::Command::new(reckon_tests::bin("reckon-bench"));
            hog.arg("hog");
            harness.spawn(hog);
        }
        eprintln!("soak: a CPU hog on each of {cores} cores");
        cores
    } else {
        0
    };

    // Read on this loop's 10 ms pace: readers, no listeners (the soak is a watcher too).
    let node = harness.node("soak");
    let truth = TopicReader::<SimTruth>::new(
        &node,
        registry::SIM_TRUTH,
        SubscriberOptions::everything(registry::SIM_TRUTH),
    )?;
    let events = TopicReader::<DaemonEvent>::new(
        &node,
        registry::DAEMON_EVENTS,
        SubscriberOptions::everything(registry::DAEMON_EVENTS),
    )?;
    let wheels = TopicReader::<WheelSpeedCommand>::new(
        &node,
        registry::WHEEL_SPEEDS,
        SubscriberOptions::everything(registry::WHEEL_SPEEDS),
    )?;
    let mut last_command_ns = 0u64;
    let mut missed_deadlines = 0u64;
    let mut in_missed = false;
    let mut longest_after_command_ns = 0u64;
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    let mut rng = Rng::new(args.seed);

    let start = Instant::now();
    let mut next_fault = start + Duration::from_secs(5);
    let mut next_setpoint = start;
    let mut next_sample = start;
    let mut next_progress = start + Duration::from_secs(60);
    let mut heading_rad = 0.0;
    let mut next_turn = start + Duration::from_secs(8);
    let mut injected: BTreeMap<String, u64> = BTreeMap::new();
    let mut refused: BTreeMap<String, u64> = BTreeMap::new();
    let mut not_survived: Vec<String> = Vec::new();
    let mut pending_check: Option<(Instant, String)> = None;
    let mut stopped_since: Option<u64> = None;
    let mut longest_stop_ns = 0u64;
    let mut worst_restart_us = 0u64;
    let mut restarts = 0u64;
    // Service → its restart latencies [ms].
    let mut restart_ms: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut failed_events = 0u64;
    // Service → RSS samples [KiB] with the time they were taken [s].
    let mut rss: BTreeMap<String, Vec<(f64, u64)>> = BTreeMap::new();

    while start.elapsed() < duration {
        let now = Instant::now();
        let now_ns = reckon_kit::monotonic_ns();
        if now >= next_turn {
            heading_rad = wrap_angle(heading_rad + std::f64::consts::FRAC_PI_2);
            next_turn = now + Duration::from_secs(8);
        }
        if now >= next_setpoint {
            setpoints.publish(
                HeadingSetpoint {
                    yaw_rad: heading_rad,
                    speed_mm_s: 150.0,
                    deadline_ns: now_ns + 500_000_000,
                    mode: setpoint_mode::HOLD_HEADING,
                    ..HeadingSetpoint::default()
                },
                now_ns,
            )?;
            next_setpoint = now + Duration::from_millis(100);
        }
        wheels.drain(|w| {
            last_command_ns = last_command_ns.max(w.header.published_ns);
            in_missed = false;
        })?;
        truth.drain(|t| {
            let moving = t.left_speed_mm_s.abs().max(t.right_speed_mm_s.abs()) > MOVING_MM_S;
            if moving && last_command_ns > 0 {
                let after_ns = t.header.acquired_ns.saturating_sub(last_command_ns);
                longest_after_command_ns = longest_after_command_ns.max(after_ns);
                if after_ns > SAFETY_LIMIT_NS && !in_missed {
                    in_missed = true;
                    missed_deadlines += 1;
                    eprintln!(
                        "soak: missed safety deadline at {:.1} s: moving {:.0} ms after the last wheel command",
                        start.elapsed().as_secs_f64(),
                        after_ns as f64 / 1e6
                    );
                }
            }
            match (moving, stopped_since) {
                (false, None) => stopped_since = Some(t.header.acquired_ns),
                (true, Some(since)) => {
                    longest_stop_ns = longest_stop_ns.max(t.header.acquired_ns - since);
                    stopped_since = None;
                }
                _ => {}
            }
        })?;
        events.drain(|e| match e.kind {
            event_kind::READY if e.value > 0 => {
                restarts += 1;
                worst_restart_us = worst_restart_us.max(e.value);
                restart_ms
                    .entry(e.service.as_str().to_string())
                    .or_default()
                    .push(e.value as f64 / 1000.0);
            }
            event_kind::FAILED => failed_events += 1,
            _ => {}
        })?;
        if let Some((due, fault)) = &pending_check
            && now >= *due
        {
            // Survived: every service running again within 10 s of the fault.
            let back = wait_until(Duration::from_secs(8), || {
                harness
                    .status()
                    .is_some_and(|s| reckon_tests::all_running(&s))
            });
            if !back {
                not_survived.push(format!("{fault} at {:.0} s", start.elapsed().as_secs_f64()));
            }
            pending_check = None;
        }
        if now >= next_fault && pending_check.is_none() {
            let (kind, fault) = pick_fault(&mut rng);
            let words: Vec<&str> = fault.iter().map(String::as_str).collect();
            let (ok, _, stderr) = harness.reckon(&words);
            if ok {
                *injected.entry(kind.clone()).or_default() += 1;
                pending_check = Some((Instant::now() + Duration::from_secs(2), kind));
            } else {
                // E.g. the service was restarting at that moment.
                *refused.entry(kind).or_default() += 1;
                if let Some(line) = stderr.lines().next() {
                    eprintln!("soak: fault refused: {line}");
                }
            }
            let gap = rng.range(args.min_gap_ms as f64, args.max_gap_ms as f64);
            next_fault = Instant::now() + Duration::from_millis(gap as u64);
        }
        if now >= next_sample {
            let t = start.elapsed().as_secs_f64();
            for (service, pid) in scenario::service_pids(&harness) {
                if let Some(kib) = reckon_kit::procfs::rss_kib(pid as u32) {
                    rss.entry(service).or_default().push((t, kib));
                }
            }
            if let Some(kib) = reckon_kit::procfs::rss_kib(daemon) {
                rss.entry("reckond".into()).or_default().push((t, kib));
            }
            next_sample = now + Duration::from_secs(10);
        }
        if now >= next_progress {
            eprintln!(
                "soak: {:.0}/{:.0} min, {} faults injected, {} restarts, {} not survived",
                start.elapsed().as_secs_f64() / 60.0,
                args.minutes,
                injected.values().sum::<u64>(),
                restarts,
                not_survived.len()
            );
            next_progress = now + Duration::from_secs(60);
        }
        std::thread::sleep(Duration::from_millis(10));
    }

    // Stop, then count what the log lost.
    let (ok, _, stderr) = harness.reckon(&["down"]);
    anyhow::ensure!(ok, "reckon down: {stderr}");
    harness.wait_exit(daemon, Duration::from_secs(30));
    let files = reckon_tests::mcap_files(&harness.mcap_dir(), true);
    let log = harness.log_check(&files).map_err(anyhow::Error::msg)?;
    let panics = std::fs::read_to_string(&output)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("panicked"))
        .count();

    let total: u64 = injected.values().sum();
    let mut report = String::new();
    report.push_str(&format!(
        "Soak: {} min, seed {}, a fault every {}–{} ms, robot driving a square at 150 mm/s, {}.\n\n",
        args.minutes,
        args.seed,
        args.min_gap_ms,
        args.max_gap_ms,
        if hogs > 0 {
            format!("a CPU hog on each of {hogs} cores")
        } else {
            "no other load".to_string()
        }
    ));
    report.push_str("| figure | value |\n|---|---|\n");
    report.push_str(&format!("| faults injected | {total} |\n"));
    report.push_str(&format!(
        "| faults survived (every service running again within 10 s) | {} |\n",
        total - not_survived.len() as u64
    ));
    report.push_str(&format!(
        "| faults refused (target restarting at that moment) | {} |\n",
        refused.values().sum::<u64>()
    ));
    report.push_str(&format!("| service restarts | {restarts} |\n"));
    report.push_str(&format!(
        "| worst restart latency | {:.1} ms |\n",
        worst_restart_us as f64 / 1000.0
    ));
    report.push_str(&format!("| services marked failed | {failed_events} |\n"));
    report.push_str(&format!(
        "| samples logged / lost (recorded as lost by the logger) | {} / {} ({}) |\n",
        log.samples, log.missing, log.recorded
    ));
    report.push_str(&format!(
        "| longest stop of the robot | {:.2} s |\n",
        longest_stop_ns as f64 / 1e9
    ));
    report.push_str(&format!(
        "| missed safety deadlines (moving > {} ms after the last wheel command) | {missed_deadlines} |\n",
        SAFETY_LIMIT_NS / 1_000_000
    ));
    report.push_str(&format!(
        "| longest motion after the last wheel command | {:.0} ms |\n",
        longest_after_command_ns as f64 / 1e6
    ));
    report.push_str(&format!("| panics in any output | {panics} |\n\n"));
    report.push_str("| fault | injected |\n|---|---|\n");
    for (kind, n) in &injected {
        report.push_str(&format!("| {kind} | {n} |\n"));
    }
    report.push_str(
        "\nRestart latency by service (crash detected → ready, from the daemon's READY events):\n\n\
         | service | restarts | median | p99 | worst |\n|---|---|---|---|---|\n",
    );
    for (service, latencies) in &mut restart_ms {
        latencies.sort_by(f64::total_cmp);
        let at = |q: f64| latencies[((latencies.len() - 1) as f64 * q).round() as usize];
        report.push_str(&format!(
            "| {service} | {} | {:.1} ms | {:.1} ms | {:.1} ms |\n",
            latencies.len(),
            at(0.5),
            at(0.99),
            at(1.0)
        ));
    }
    report.push_str(
        "\nMemory (RSS, KiB; median of the first and of the last 5 minutes, of whichever process\n\
         ran the service then):\n\n| service | first | last | growth |\n|---|---|---|---|\n",
    );
    let window = 300.0_f64.min(args.minutes * 60.0 / 3.0);
    let end_s = start.elapsed().as_secs_f64();
    for (service, samples) in &rss {
        let median = |mut v: Vec<u64>| {
            v.sort_unstable();
            v.get(v.len() / 2).copied().unwrap_or(0)
        };
        let first = median(
            samples
                .iter()
                .filter(|(t, _)| *t <= window)
                .map(|(_, k)| *k)
                .collect(),
        );
        let last = median(
            samples
                .iter()
                .filter(|(t, _)| *t >= end_s - window)
                .map(|(_, k)| *k)
                .collect(),
        );
        report.push_str(&format!(
            "| {service} | {first} | {last} | {:+} |\n",
            last as i64 - first as i64
        ));
    }
    if !not_survived.is_empty() {
        report.push_str(&format!("\nNot survived: {not_survived:?}\n"));
    }
    println!("{report}");
    if let Some(path) = &args.report {
        std::fs::write(path, &report)?;
    }
    anyhow::ensure!(
        not_survived.is_empty() && panics == 0 && failed_events == 0 && missed_deadlines == 0,
        "the stack did not survive every fault, or missed a safety deadline"
    );
    Ok(())
}
