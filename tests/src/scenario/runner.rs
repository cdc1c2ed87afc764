//! Runs one scenario: the stack from the shipped configuration with the scenario's changes,
//! the drive, the injections on time, the settling, then the judges.

use super::Outcome;
use super::file::{Action, BadInput, Inject, Scenario};
use super::judges;
use crate::{Harness, wait_until};
use reckon_ipc_types::{
    Create2Sensors, DaemonEvent, HeadingSetpoint, Pose, SimTruth, event_kind, registry,
    setpoint_mode,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{TopicPublisher, TopicSubscriber};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// A tmpfs mounted for one scenario, unmounted on drop.
struct SmallFs(PathBuf);

impl SmallFs {
    fn mount(path: PathBuf, kib: u64) -> Result<Self, String> {
        std::fs::create_dir_all(&path).map_err(|e| e.to_string())?;
        let output = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k")])
            .arg("tmpfs")
            .arg(&path)
            .output()
            .map_err(|e| format!("mount: {e}"))?;
        if !output.status.success() {
            return Err(format!(
                "cannot mount a {kib} KiB tmpfs (needs root): {}",
                String::from_utf8_lossy(&output.stderr).trim()
            ));
        }
        Ok(Self(path))
    }
}

impl Drop for SmallFs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount")
            .arg("-l")
            .arg(&self.0)
            .output();
    }
}

/// The services whose absence must stop the robot.
pub(super) const CONTROL_CHAIN: [&str; 2] = ["odometry", "heading-controller"];

/// Wheels stopped [mm/s]: below 1 cm/s. The simulated motors follow a command with a 50 ms
/// lag, so from 200 mm/s they take about 150 ms to get there once stopped.
pub(super) const AT_REST_MM_S: f64 = 10.0;

#[derive(Default)]
pub(super) struct Timeline {
    pub(super) truth: Vec<SimTruth>,
    pub(super) fused: Vec<Pose>,
    pub(super) events: Vec<(u64, DaemonEvent)>,
    pub(super) sensors: Option<Create2Sensors>,
    pub(super) link_went_down: bool,
    pub(super) first_fused: Option<Pose>,
    pub(super) first_sensors: Option<Create2Sensors>,
}

impl Timeline {
    /// The truth sample acquired nearest to `ns`.
    pub(super) fn truth_at(&self, ns: u64) -> Option<SimTruth> {
        self.truth
            .iter()
            .min_by_key(|t| t.header.acquired_ns.abs_diff(ns))
            .copied()
    }
}

struct Streams {
    truth: TopicSubscriber<SimTruth>,
    fused: TopicSubscriber<Pose>,
    events: TopicSubscriber<DaemonEvent>,
    sensors: TopicSubscriber<Create2Sensors>,
}

impl Streams {
    fn drain(&self, timeline: &mut Timeline) {
        let _ = self.truth.drain(|t| timeline.truth.push(*t));
        let _ = self.fused.drain(|p| {
            timeline.first_fused.get_or_insert(*p);
            timeline.fused.push(*p)
        });
        let _ = self
            .events
            .drain(|e| timeline.events.push((e.header.published_ns, *e)));
        if let Ok(Some(s)) = self.sensors.latest() {
            timeline.link_went_down |= s.link_state != reckon_ipc_types::link_state::UP;
            timeline.first_sensors.get_or_insert(s);
            timeline.sensors = Some(s);
        }
    }
}

fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (key, value) in over {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

/// Starts `reckond` on `config` with its output (and the services') appended to `output`, and
/// waits until the heading controller runs; returns its pid.
pub fn start_daemon(harness: &Harness, config: &Path, output: &Path) -> anyhow::Result<u32> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(output)?;
    let mut daemon = harness.command("reckond");
    daemon
        .arg(config)
        .env("RUST_LOG", "info")
        .stdout(log.try_clone()?)
        .stderr(log);
    let pid = harness.spawn(daemon);
    anyhow::ensure!(
        wait_until(Duration::from_secs(20), || harness
            .service_status("heading-controller")
            .is_some_and(|r| r["state"] == "running")),
        "the stack did not come up"
    );
    Ok(pid)
}

/// Service name → pid, from `reckon status`.
pub fn service_pids(harness: &Harness) -> BTreeMap<String, u64> {
    harness
        .status()
        .and_then(|s| s["services"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter(|r| crate::started(r))
        .filter_map(|r| Some((r["name"].as_str()?.to_string(), r["pid"].as_u64()?)))
        .collect()
}

fn pid_alive(pid: u64) -> bool {
    nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid as i32), None).is_ok()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| s.contains(") Z "))
}

/// The running stack an injection acts on.
struct Stack<'a> {
    harness: &'a Harness,
    config: &'a Path,
    output: &'a Path,
    daemon: u32,
}

/// Commands an injection started, with their command lines, joined after the drive.
type Running = Vec<(String, std::thread::JoinHandle<std::process::Output>)>;

/// Does one injection at `now_ns`: the services it takes away go into `taken`, the commands
/// it starts into `commands`.
fn fire(
    stack: &mut Stack<'_>,
    action: &Action,
    now_ns: u64,
    taken: &mut Vec<(String, u64)>,
    commands: &mut Running,
    outcome: &mut Outcome,
) -> anyhow::Result<()> {
    let harness = stack.harness;
    let mut reckon = |line: Vec<String>| {
        let mut command = harness.command("reckon");
        command.args(&line);
        commands.push((
            format!("reckon {}", line.join(" ")),
            std::thread::spawn(move || command.output().expect("run reckon")),
        ));
    };
    match action {
        Action::Kill { service, signal } => {
            taken.push((service.clone(), now_ns));
            reckon(
                ["fault", "kill", service, "--signal", signal]
                    .map(String::from)
                    .to_vec(),
            );
        }
        Action::Reckon(args) => reckon(args.clone()),
        Action::KillDaemon => {
            let before = service_pids(harness);
            for service in before.keys() {
                taken.push((service.clone(), now_ns));
            }
            harness.signal(stack.daemon, nix::sys::signal::Signal::SIGKILL);
            let orphans_gone = wait_until(Duration::from_secs(5), || {
                before.values().all(|pid| !pid_alive(*pid))
            });
            let left: Vec<&String> = before
                .iter()
                .filter(|(_, pid)| pid_alive(**pid))
                .map(|(name, _)| name)
                .collect();
            if !orphans_gone {
                outcome
                    .failures
                    .push(format!("services outlived the daemon: {left:?}"));
            }
            outcome.figures.push(format!(
                "orphans {}",
                if orphans_gone { 0 } else { left.len() }
            ));
            let restart = Instant::now();
            stack.daemon = start_daemon(harness, stack.config, stack.output)?;
            outcome.figures.push(format!(
                "new daemon's stack up in {:.1} s",
                restart.elapsed().as_secs_f64()
            ));
        }
    }
    Ok(())
}

/// A scheduled action: when [ns], what.
struct Due {
    at_ns: u64,
    inject: Inject,
}

pub(super) fn execute(
    harness: &Harness,
    scenario: &Scenario,
    outcome: &mut Outcome,
) -> anyhow::Result<()> {
    // The shipped configuration with the scenario's changes.
    for (name, text) in &scenario.files {
        harness.write_file(name, text);
    }
    let _small_fs = match scenario.small_fs_kib {
        Some(kib) => match SmallFs::mount(harness.dir.join("small-fs"), kib) {
            Ok(fs) => Some(fs),
            Err(reason) => {
                outcome.skipped = Some(reason.clone());
                outcome.figures.push(format!("not run: {reason}"));
                return Ok(());
            }
        },
        None => None,
    };
    let shipped = std::fs::read_to_string(harness.shipped_config(true))?;
    let mut config: toml::Table = toml::from_str(&shipped)?;
    merge(&mut config, &scenario.config);
    let text =
        toml::to_string(&config)?.replace("{scenario_dir}", &harness.dir.display().to_string());
    let config_path = harness.write_file("scenario.toml", &text);
    let output = harness.dir.join("reckond.out");
    let mut daemon = start_daemon(harness, &config_path, &output)?;

    let node = harness.node("scenario");
    let streams = Streams {
        truth: TopicSubscriber::new(
            &node,
            registry::SIM_TRUTH,
            SubscriberOptions::everything(registry::SIM_TRUTH),
        )?,
        fused: TopicSubscriber::new(
            &node,
            registry::FUSED_POSE,
            SubscriberOptions::everything(registry::FUSED_POSE),
        )?,
        events: TopicSubscriber::new(
            &node,
            registry::DAEMON_EVENTS,
            SubscriberOptions::everything(registry::DAEMON_EVENTS),
        )?,
        sensors: TopicSubscriber::new(&node, registry::CREATE2_SENSORS, SubscriberOptions::LATEST)?,
    };
    let mut setpoints = TopicPublisher::<HeadingSetpoint>::new(&node, registry::SETPOINT)?;
    let mut timeline = Timeline::default();
    anyhow::ensure!(
        wait_until(Duration::from_secs(10), || {
            streams.drain(&mut timeline);
            timeline.fused.last().is_some_and(|p| p.valid == 1)
        }),
        "no valid fused pose before the drive"
    );
    let pids_before = service_pids(harness);

    // The faults, in time order.
    let start_ns = reckon_kit::monotonic_ns();
    let mut due: Vec<Due> = Vec::new();
    for inject in &scenario.inject {
        for i in 0..inject.repeat {
            due.push(Due {
                at_ns: start_ns
                    + (inject.at_s * 1e9) as u64
                    + u64::from(i) * inject.every_ms * 1_000_000,
                inject: inject.clone(),
            });
        }
    }
    due.sort_by_key(|d| d.at_ns);
    let mut due = std::collections::VecDeque::from(due);
    // (service, time it was taken away [ns])
    let mut taken: Vec<(String, u64)> = Vec::new();
    let mut commands: Running = Vec::new();
    let drive_ns = (scenario.drive.seconds * 1e9) as u64;
    let mut next_setpoint_ns = 0;
    loop {
        let now = reckon_kit::monotonic_ns();
        if now >= start_ns + drive_ns && due.is_empty() {
            break;
        }
        if now >= next_setpoint_ns {
            let moving = now < start_ns + drive_ns;
            let setpoint = HeadingSetpoint {
                yaw_rad: scenario.drive.heading_deg.to_radians(),
                speed_mm_s: if moving {
                    scenario.drive.speed_mm_s
                } else {
                    0.0
                },
                deadline_ns: now + 500_000_000,
                mode: if moving {
                    setpoint_mode::HOLD_HEADING
                } else {
                    setpoint_mode::STOP
                },
                ..HeadingSetpoint::default()
            };
            setpoints.publish(setpoint, now)?;
            next_setpoint_ns = now + 100_000_000;
        }
        while due.front().is_some_and(|d| d.at_ns <= now) {
            let Due { inject, .. } = due.pop_front().expect("front");
            let mut stack = Stack {
                harness,
                config: &config_path,
                output: &output,
                daemon,
            };
            fire(
                &mut stack,
                &inject.action,
                now,
                &mut taken,
                &mut commands,
                outcome,
            )?;
            daemon = stack.daemon;
        }
        streams.drain(&mut timeline);
        std::thread::sleep(Duration::from_millis(5));
    }
    for (line, handle) in commands {
        let result = handle.join().expect("reckon thread");
        if !result.status.success() {
            outcome.failures.push(format!(
                "`{line}` failed: {}",
                String::from_utf8_lossy(&result.stderr).trim()
            ));
        }
    }
    // Let restarts and the robot settle, stopped.
    let settle = Instant::now();
    let everyone_back =
        |harness: &Harness| harness.status().is_some_and(|s| crate::all_running(&s));
    while settle.elapsed() < Duration::from_secs(12) {
        let now = reckon_kit::monotonic_ns();
        if now >= next_setpoint_ns {
            let stop = HeadingSetpoint {
                deadline_ns: now + 500_000_000,
                mode: setpoint_mode::STOP,
                ..HeadingSetpoint::default()
            };
            setpoints.publish(stop, now)?;
            next_setpoint_ns = now + 100_000_000;
        }
        streams.drain(&mut timeline);
        if settle.elapsed() > Duration::from_millis(1500)
            && (!scenario.check.failed.is_empty() || everyone_back(harness))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for bad in &scenario.bad_input {
        bad_input(harness, bad, outcome);
    }
    if !scenario.bad_input.is_empty() {
        outcome.figures.push(format!(
            "{} bad inputs refused clearly",
            scenario.bad_input.len()
        ));
    }
    let status = harness.status();
    let pids_after = service_pids(harness);
    // A signal sent through the daemon took effect when its event says so (the CLI's own
    // start-up is not part of the fault).
    let mut used = Vec::new();
    for (service, requested_ns) in &mut taken {
        if let Some((index, (seen, _))) =
            timeline.events.iter().enumerate().find(|(i, (seen, e))| {
                e.kind == event_kind::FAULT_INJECTED
                    && e.service.as_str() == service.as_str()
                    && *seen >= *requested_ns
                    && !used.contains(i)
            })
        {
            used.push(index);
            *requested_ns = *seen;
        }
    }

    for service in &scenario.check.kept {
        if pids_before.get(service) != pids_after.get(service) {
            outcome.failures.push(format!(
                "{service} was restarted (pid {:?} → {:?})",
                pids_before.get(service),
                pids_after.get(service)
            ));
        }
    }
    judges::restarts(
        scenario,
        &timeline,
        &pids_before,
        &pids_after,
        &status,
        outcome,
    );
    judges::stops(scenario, &timeline, &taken, outcome);
    judges::pose(scenario, &timeline, &taken, outcome);
    judges::counters(scenario, &timeline, outcome);

    // Stop the stack, then read what it wrote.
    let (ok, _, stderr) = harness.reckon(&["down"]);
    if !ok {
        outcome
            .failures
            .push(format!("reckon down: {}", stderr.trim()));
    }
    harness.wait_exit(daemon, Duration::from_secs(20));
    judges::log(harness, scenario, outcome);
    let text = std::fs::read_to_string(&output).unwrap_or_default();
    for wanted in &scenario.check.output_contains {
        if !text.contains(wanted.as_str()) {
            outcome
                .failures
                .push(format!("the services never said {wanted:?}"));
        }
    }
    let panics: Vec<&str> = text.lines().filter(|l| l.contains("panicked")).collect();
    let code_101 = timeline
        .events
        .iter()
        .any(|(_, e)| e.kind == event_kind::EXITED && e.code == 101);
    if !panics.is_empty() || code_101 {
        outcome
            .failures
            .push(format!("a process panicked: {panics:?}"));
    }
    Ok(())
}

fn bad_input(harness: &Harness, bad: &BadInput, outcome: &mut Outcome) {
    let dir = harness.dir.display().to_string();
    let args: Vec<String> = bad.run.iter().map(|a| a.replace("{dir}", &dir)).collect();
    let Some((program, rest)) = args.split_first() else {
        outcome.failures.push("bad_input.run is empty".into());
        return;
    };
    let out_path = harness.dir.join("bad-input.out");
    let Ok(out) = std::fs::File::create(&out_path) else {
        outcome.failures.push("cannot create bad-input.out".into());
        return;
    };
    let mut command = harness.command(program);
    command.args(rest).env("RUST_LOG", "warn");
    if program != "reckon" {
        // A service given bad input runs beside the stack, not in it.
        command.env("RECKON_PREFIX", format!("{}bad_", harness.prefix));
    }
    if let Ok(copy) = out.try_clone() {
        command.stdout(copy);
    }
    command.stderr(out);
    let line = args.join(" ");
    let mut child = match command.spawn() {
        Ok(child) => child,
        Err(error) => {
            outcome.failures.push(format!("`{line}`: {error}"));
            return;
        }
    };
    if let Some(ms) = bad.keeps_running_ms {
        std::thread::sleep(Duration::from_millis(ms));
        harness.signal(child.id(), nix::sys::signal::Signal::SIGTERM);
    }
    let started = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) if started.elapsed() < Duration::from_secs(20) => {
                std::thread::sleep(Duration::from_millis(20))
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                outcome.failures.push(format!("`{line}` hung on bad input"));
                return;
            }
        }
    };
    let text = std::fs::read_to_string(&out_path).unwrap_or_default();
    if bad.keeps_running_ms.is_none() && status.success() {
        outcome
            .failures
            .push(format!("`{line}` succeeded on bad input: {}", text.trim()));
    }
    for wanted in &bad.says {
        if !text.contains(wanted.as_str()) {
            outcome
                .failures
                .push(format!("`{line}` did not say {wanted:?}: {}", text.trim()));
        }
    }
    let lines = text.trim().lines().count();
    if lines > bad.max_lines {
        outcome.failures.push(format!(
            "`{line}` printed {lines} lines (at most {}): {}",
            bad.max_lines,
            text.trim()
        ));
    }
    if text.contains("panicked") {
        outcome
            .failures
            .push(format!("`{line}` panicked: {}", text.trim()));
    }
}
