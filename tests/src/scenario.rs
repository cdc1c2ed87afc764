//! Fault-injection scenarios: a file per case (`tests/scenarios/*.toml`) says how to start the
//! stack, what to drive, which faults to inject when, and what must hold; [`run`] executes one
//! against the real binaries on the simulator and returns its result row.
//!
//! A scenario file, all keys but `fault` and `expect` optional:
//!
//! ```toml
//! fault = "SIGKILL of the estimator while driving"      # the table's FAULT column
//! expect = "robot stops or estimator back in time; pose continues within 1 cm; log complete"
//! small_fs_kib = 192                                   # a tmpfs at {scenario_dir}/small-fs
//! [config.services.logger]                             # merged over config/sim.toml
//! args = ["--dir", "{scenario_dir}/small-fs"]
//! [drive]                                              # a heading held while driving
//! heading_deg = 0.0
//! speed_mm_s = 200.0
//! seconds = 6.0
//! [[inject]]                                           # at a time from the drive's start:
//! at_s = 2.0
//! kill = "odometry"                                    # a signal through `reckon fault kill`
//! signal = "KILL"                                      # (default KILL; STOP freezes it)
//! # or: reckon = ["fault", "serial", "garbage", "--rate", "0.01", "--for", "2000"]
//! # or: kill_daemon = true  (then: no orphan, and a new daemon starts the stack again)
//! # repeat = 5, every_ms = 300 (the same injection again)
//! [check]
//! restarted = ["odometry"]             # back with a new pid; restart latency recorded
//! robot_stops_within_ms = 400          # whenever the control chain is gone longer than that
//! pose_continuous_m = 0.01             # fused pose across the estimator's restart
//! failed = ["heading-controller"]      # marked failed, escalated, the robot stopped
//! log_loss = "none"                    # none | recorded (loss the logger recorded) | any
//! counters = ["bad_frames"]            # counters that must grow (see `Counter`)
//! output_contains = ["No space left"]  # in the services' output (through reckond)
//! truth_error_max_m = 0.05             # fused pose vs the simulator's truth at the end
//! link_lost = true                     # the serial link went down and came back
//! kept = ["serial-driver"]             # not restarted (same pid)
//! log_min_samples = 1000               # the log holds at least this many samples
//! ```
//!
//! Every scenario also checks that no process panicked and, unless `failed` is given, that
//! every service runs at the end.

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

/// One scenario file.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// The fault, for a person.
    pub fault: String,
    /// What must hold, for a person.
    pub expect: String,
    /// Merged over the shipped `config/sim.toml`.
    #[serde(default)]
    pub config: toml::Table,
    /// The mission while the faults happen.
    #[serde(default)]
    pub drive: Drive,
    /// The faults.
    #[serde(default)]
    pub inject: Vec<Inject>,
    /// What must hold.
    #[serde(default)]
    pub check: Check,
    /// Files written into the scenario's dir before it starts (name → text), for bad input.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
    /// Commands given bad input while the stack runs; each must fail cleanly.
    #[serde(default)]
    pub bad_input: Vec<BadInput>,
    /// A small filesystem (tmpfs, mounted by the runner, which needs root) at
    /// `{scenario_dir}/small-fs`, e.g. for the logger's disk to fill.
    pub small_fs_kib: Option<u64>,
}

/// A command given bad input: it must say what is wrong (and fail, unless it is a service
/// that keeps retrying), and never panic.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BadInput {
    /// Program (a reckon binary) and arguments; `{dir}` is the scenario's dir.
    pub run: Vec<String>,
    /// Text the output (stdout + stderr) must contain.
    pub says: Vec<String>,
    /// A service that keeps retrying: stopped (SIGTERM) after this long, then checked [ms].
    pub keeps_running_ms: Option<u64>,
    /// At most this many lines of output (a clear error, not a flood).
    #[serde(default = "default_lines")]
    pub max_lines: usize,
}

fn default_lines() -> usize {
    3
}

/// A heading held while driving.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Drive {
    /// ENU heading [deg].
    pub heading_deg: f64,
    /// Forward speed [mm/s].
    pub speed_mm_s: f64,
    /// How long [s].
    pub seconds: f64,
}

impl Default for Drive {
    fn default() -> Self {
        Self {
            heading_deg: 0.0,
            speed_mm_s: 200.0,
            seconds: 6.0,
        }
    }
}

/// One injection.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Inject {
    /// Time from the start of the drive [s].
    pub at_s: f64,
    /// A service to signal (through `reckon fault kill`).
    pub kill: Option<String>,
    /// The signal for `kill` (KILL, STOP, TERM…).
    #[serde(default = "default_signal")]
    pub signal: String,
    /// Any `reckon` command line.
    pub reckon: Option<Vec<String>>,
    /// SIGKILL the daemon itself.
    #[serde(default)]
    pub kill_daemon: bool,
    /// Do it this many times.
    #[serde(default = "one")]
    pub repeat: u32,
    /// Apart by this much [ms].
    #[serde(default)]
    pub every_ms: u64,
}

fn default_signal() -> String {
    "KILL".into()
}
fn one() -> u32 {
    1
}

/// What must hold.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Check {
    /// Back with a new pid after the faults.
    pub restarted: Vec<String>,
    /// Marked failed (restart intensity exceeded), escalated, robot stopped.
    pub failed: Vec<String>,
    /// Whenever the controller or the estimator is gone longer than this, the robot must
    /// stop within it [ms].
    pub robot_stops_within_ms: Option<f64>,
    /// The fused pose across an estimator restart continues within this [m].
    pub pose_continuous_m: Option<f64>,
    /// What the log may miss.
    pub log_loss: LogLoss,
    /// Counters that must grow during the run.
    pub counters: Vec<Counter>,
    /// Text the services' output must contain.
    pub output_contains: Vec<String>,
    /// At the end the fused pose is within this of the simulator's truth [m].
    pub truth_error_max_m: Option<f64>,
    /// The serial link went down during the run and was up again at the end.
    pub link_lost: bool,
    /// Services that must keep their process through the faults (not restarted).
    pub kept: Vec<String>,
    /// The log holds at least this many samples.
    pub log_min_samples: u64,
}

/// What the union of the log files may miss.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LogLoss {
    /// No sequence gap at all.
    #[default]
    None,
    /// Only gaps the logger recorded as lost.
    Recorded,
    /// Not checked (the fault makes loss expected, e.g. the simulator's own restart).
    Any,
}

/// A counter of the stack's samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Counter {
    /// `create2/sensors.bad_frames`: frames the serial driver rejected.
    BadFrames,
    /// `odometry/fused.glitches_rejected`: encoder glitches the estimator rejected.
    GlitchesRejected,
    /// `odometry/fused.compass_rejected`: compass samples the estimator did not fuse.
    CompassRejected,
}

impl Scenario {
    /// Reads a scenario file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        let scenario: Scenario =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        for inject in &scenario.inject {
            let actions = usize::from(inject.kill.is_some())
                + usize::from(inject.reckon.is_some())
                + usize::from(inject.kill_daemon);
            anyhow::ensure!(
                actions == 1,
                "{}: each [[inject]] needs exactly one of kill, reckon, kill_daemon",
                path.display()
            );
        }
        Ok(scenario)
    }
}

/// The scenario files of `tests/scenarios/`, sorted by name.
pub fn files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("tests/scenarios")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

/// The result row of one scenario.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    /// File stem.
    pub name: String,
    /// From the file.
    pub fault: String,
    /// From the file.
    pub expect: String,
    /// What failed; empty = passed.
    pub failures: Vec<String>,
    /// Figures measured, for the table.
    pub figures: Vec<String>,
    /// Restart latencies seen [ms].
    pub restart_latencies_ms: Vec<f64>,
    /// Why it could not run here (e.g. no permission to mount), if so.
    pub skipped: Option<String>,
}

impl Outcome {
    /// Passed?
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }

    /// The RESULT column.
    pub fn result(&self) -> &'static str {
        match (&self.skipped, self.passed()) {
            (_, false) => "FAIL",
            (Some(_), true) => "skip",
            (None, true) => "pass",
        }
    }
}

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
const CONTROL_CHAIN: [&str; 2] = ["odometry", "heading-controller"];

/// Wheels stopped [mm/s]: below 1 cm/s. The simulated motors follow a command with a 50 ms
/// lag, so from 200 mm/s they take about 150 ms to get there once stopped.
const AT_REST_MM_S: f64 = 10.0;

#[derive(Default)]
struct Timeline {
    truth: Vec<SimTruth>,
    fused: Vec<Pose>,
    events: Vec<(u64, DaemonEvent)>,
    sensors: Option<Create2Sensors>,
    link_went_down: bool,
    first_fused: Option<Pose>,
    first_sensors: Option<Create2Sensors>,
}

impl Timeline {
    /// The truth sample acquired nearest to `ns`.
    fn truth_at(&self, ns: u64) -> Option<SimTruth> {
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

/// Runs one scenario file end to end.
pub fn run(path: &Path) -> Outcome {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let mut outcome = Outcome {
        name: name.clone(),
        ..Outcome::default()
    };
    let scenario = match Scenario::load(path) {
        Ok(s) => s,
        Err(error) => {
            outcome.failures.push(format!("{error:#}"));
            return outcome;
        }
    };
    outcome.fault = scenario.fault.clone();
    outcome.expect = scenario.expect.clone();
    let watchdog = Duration::from_secs_f64(90.0 + scenario.drive.seconds * 2.0);
    let harness = Harness::new(&format!("sc_{name}"), watchdog);
    if let Err(error) = execute(&harness, &scenario, &mut outcome) {
        outcome.failures.push(format!("{error:#}"));
    }
    outcome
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

/// A scheduled action: when [ns], what.
struct Due {
    at_ns: u64,
    inject: Inject,
}

fn execute(harness: &Harness, scenario: &Scenario, outcome: &mut Outcome) -> anyhow::Result<()> {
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
    let mut commands: Vec<(String, std::thread::JoinHandle<std::process::Output>)> = Vec::new();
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
            if let Some(service) = &inject.kill {
                taken.push((service.clone(), now));
                let mut command = harness.command("reckon");
                command.args(["fault", "kill", service, "--signal", &inject.signal]);
                commands.push((
                    format!("reckon fault kill {service} --signal {}", inject.signal),
                    std::thread::spawn(move || command.output().expect("run reckon")),
                ));
            } else if let Some(args) = &inject.reckon {
                let mut command = harness.command("reckon");
                command.args(args);
                commands.push((
                    format!("reckon {}", args.join(" ")),
                    std::thread::spawn(move || command.output().expect("run reckon")),
                ));
            } else if inject.kill_daemon {
                let before = service_pids(harness);
                for service in before.keys() {
                    taken.push((service.clone(), now));
                }
                harness.signal(daemon, nix::sys::signal::Signal::SIGKILL);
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
                daemon = start_daemon(harness, &config_path, &output)?;
                outcome.figures.push(format!(
                    "new daemon's stack up in {:.1} s",
                    restart.elapsed().as_secs_f64()
                ));
            }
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
    judge_restarts(
        scenario,
        &timeline,
        &pids_before,
        &pids_after,
        &status,
        outcome,
    );
    judge_stops(scenario, &timeline, &taken, outcome);
    judge_pose(scenario, &timeline, &taken, outcome);
    judge_counters(scenario, &timeline, outcome);

    // Stop the stack, then read what it wrote.
    let (ok, _, stderr) = harness.reckon(&["down"]);
    if !ok {
        outcome
            .failures
            .push(format!("reckon down: {}", stderr.trim()));
    }
    harness.wait_exit(daemon, Duration::from_secs(20));
    judge_log(harness, scenario, outcome);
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

fn ready_after<'a>(
    timeline: &'a Timeline,
    service: &str,
    after_ns: u64,
) -> Option<(u64, &'a DaemonEvent)> {
    timeline
        .events
        .iter()
        .find(|(seen, e)| {
            e.kind == event_kind::READY && e.service.as_str() == service && *seen >= after_ns
        })
        .map(|(seen, e)| (*seen, e))
}

fn judge_restarts(
    scenario: &Scenario,
    timeline: &Timeline,
    before: &BTreeMap<String, u64>,
    after: &BTreeMap<String, u64>,
    status: &Option<serde_json::Value>,
    outcome: &mut Outcome,
) {
    let state = |service: &str| {
        status
            .as_ref()
            .and_then(|s| s["services"].as_array().cloned())
            .unwrap_or_default()
            .iter()
            .find(|r| r["name"] == service)
            .map(|r| r["state"].as_str().unwrap_or("").to_string())
            .unwrap_or_else(|| "absent".into())
    };
    for service in &scenario.check.restarted {
        let latencies: Vec<f64> = timeline
            .events
            .iter()
            .filter(|(_, e)| {
                e.kind == event_kind::READY && e.service.as_str() == service && e.value > 0
            })
            .map(|(_, e)| e.value as f64 / 1000.0)
            .collect();
        if before.get(service) == after.get(service) {
            outcome
                .failures
                .push(format!("{service} was not restarted (same pid)"));
        }
        if state(service) != "running" {
            outcome
                .failures
                .push(format!("{service} is {} at the end", state(service)));
        }
        if let Some(worst) = latencies.iter().copied().reduce(f64::max) {
            outcome
                .figures
                .push(format!("{service} restart {worst:.0} ms"));
        }
        outcome.restart_latencies_ms.extend(latencies);
    }
    for service in &scenario.check.failed {
        if state(service) != "failed" {
            outcome.failures.push(format!(
                "{service} is {} at the end, not failed",
                state(service)
            ));
        }
        let escalated = timeline
            .events
            .iter()
            .any(|(_, e)| e.kind == event_kind::ESCALATED);
        if !escalated {
            outcome.failures.push("no escalation event".into());
        }
        let last = timeline.truth.last().copied().unwrap_or_default();
        let moving = last.left_speed_mm_s.abs().max(last.right_speed_mm_s.abs());
        if moving > AT_REST_MM_S {
            outcome.failures.push(format!(
                "the robot still moves at {moving:.0} mm/s after the failure"
            ));
        }
        outcome
            .figures
            .push(format!("{service} failed, escalated, robot at rest"));
    }
    if scenario.check.failed.is_empty() {
        let down: Vec<String> = after
            .keys()
            .filter(|s| state(s) != "running")
            .cloned()
            .collect();
        if !down.is_empty() || after.is_empty() {
            outcome
                .failures
                .push(format!("not running at the end: {down:?}"));
        }
    }
}

fn judge_stops(
    scenario: &Scenario,
    timeline: &Timeline,
    taken: &[(String, u64)],
    outcome: &mut Outcome,
) {
    let Some(limit_ms) = scenario.check.robot_stops_within_ms else {
        return;
    };
    for (service, gone_ns) in taken {
        if !CONTROL_CHAIN.contains(&service.as_str()) {
            continue;
        }
        let back_ns = ready_after(timeline, service, *gone_ns).map(|(t, _)| t);
        let absent_ms = back_ns.map_or(f64::INFINITY, |b| (b - gone_ns) as f64 / 1e6);
        let stopped = timeline.truth.iter().find(|t| {
            t.header.published_ns >= *gone_ns
                && t.left_speed_mm_s.abs().max(t.right_speed_mm_s.abs()) < AT_REST_MM_S
        });
        let stop_ms = stopped.map(|t| (t.header.published_ns - gone_ns) as f64 / 1e6);
        match stop_ms {
            Some(ms) if ms <= absent_ms => {
                outcome.figures.push(format!("robot stopped {ms:.0} ms after {service} went"));
                if ms > limit_ms {
                    outcome.failures.push(format!(
                        "the robot stopped {ms:.0} ms after {service} went (limit {limit_ms} ms)"
                    ));
                }
            }
            _ if absent_ms <= limit_ms => outcome.figures.push(format!(
                "{service} back in {absent_ms:.0} ms, before a stop was due"
            )),
            _ => outcome.failures.push(format!(
                "{service} was gone {absent_ms:.0} ms and the robot did not stop within {limit_ms} ms"
            )),
        }
    }
}

fn judge_pose(
    scenario: &Scenario,
    timeline: &Timeline,
    taken: &[(String, u64)],
    outcome: &mut Outcome,
) {
    let Some(limit_m) = scenario.check.pose_continuous_m else {
        return;
    };
    let mut worst: Option<f64> = None;
    for (_, gone_ns) in taken.iter().filter(|(s, _)| s == "odometry") {
        let before = timeline
            .fused
            .iter()
            .rev()
            .find(|p| p.header.acquired_ns < *gone_ns && p.valid == 1);
        let after = timeline
            .fused
            .iter()
            .find(|p| p.header.acquired_ns > *gone_ns + 1_000_000 && p.valid == 1);
        let (Some(a), Some(b)) = (before, after) else {
            outcome
                .failures
                .push("no fused pose on both sides of the estimator's restart".into());
            continue;
        };
        let (Some(ta), Some(tb)) = (
            timeline.truth_at(a.header.acquired_ns),
            timeline.truth_at(b.header.acquired_ns),
        ) else {
            outcome.failures.push("no simulator truth".into());
            continue;
        };
        // The truth's displacement in the estimator's frame.
        let rotation = a.yaw_rad - ta.yaw_rad;
        let (dx, dy) = (tb.x_m - ta.x_m, tb.y_m - ta.y_m);
        let (ex, ey) = (
            dx * rotation.cos() - dy * rotation.sin(),
            dx * rotation.sin() + dy * rotation.cos(),
        );
        let error = ((b.x_m - a.x_m - ex).powi(2) + (b.y_m - a.y_m - ey).powi(2)).sqrt();
        worst = Some(worst.map_or(error, |w: f64| w.max(error)));
    }
    if let Some(error) = worst {
        outcome
            .figures
            .push(format!("pose continues within {:.1} mm", error * 1000.0));
        if error > limit_m {
            outcome.failures.push(format!(
                "the fused pose jumped {:.1} mm across the restart (limit {:.0} mm)",
                error * 1000.0,
                limit_m * 1000.0
            ));
        }
    } else if taken.iter().any(|(s, _)| s == "odometry") {
        outcome.failures.push("pose continuity not measured".into());
    }
}

fn judge_counters(scenario: &Scenario, timeline: &Timeline, outcome: &mut Outcome) {
    if scenario.check.link_lost {
        let up_again = timeline
            .sensors
            .is_some_and(|s| s.link_state == reckon_ipc_types::link_state::UP);
        if timeline.link_went_down && up_again {
            outcome.figures.push("link lost and up again".into());
        } else {
            outcome.failures.push(format!(
                "link went down: {}, up at the end: {up_again}",
                timeline.link_went_down
            ));
        }
    }
    if let Some(limit_m) = scenario.check.truth_error_max_m {
        let last = timeline.fused.iter().rev().find(|p| p.valid == 1);
        let truth = last.and_then(|p| timeline.truth_at(p.header.acquired_ns));
        match (last, truth) {
            (Some(p), Some(t)) => {
                let error = ((p.x_m - t.x_m).powi(2) + (p.y_m - t.y_m).powi(2)).sqrt();
                outcome.figures.push(format!(
                    "{:.1} mm from the truth after {:.2} m",
                    error * 1000.0,
                    p.odometer_m
                ));
                if error > limit_m {
                    outcome.failures.push(format!(
                        "the estimate is {:.1} mm from the truth (limit {:.0} mm)",
                        error * 1000.0,
                        limit_m * 1000.0
                    ));
                }
            }
            _ => outcome
                .failures
                .push("no fused pose or truth to compare".into()),
        }
    }
    for counter in &scenario.check.counters {
        let (first, last) = match counter {
            Counter::BadFrames => (
                timeline.first_sensors.map(|s| s.bad_frames),
                timeline.sensors.map(|s| s.bad_frames),
            ),
            Counter::GlitchesRejected => (
                timeline.first_fused.map(|p| u64::from(p.glitches_rejected)),
                timeline
                    .fused
                    .iter()
                    .map(|p| u64::from(p.glitches_rejected))
                    .max(),
            ),
            Counter::CompassRejected => (
                timeline.first_fused.map(|p| u64::from(p.compass_rejected)),
                timeline
                    .fused
                    .iter()
                    .map(|p| u64::from(p.compass_rejected))
                    .max(),
            ),
        };
        let grew = first.zip(last).map(|(a, b)| b.saturating_sub(a));
        match grew {
            Some(n) if n > 0 => outcome.figures.push(format!("{counter:?} +{n}")),
            _ => outcome
                .failures
                .push(format!("{counter:?} did not grow ({first:?} → {last:?})")),
        }
    }
}

fn judge_log(harness: &Harness, scenario: &Scenario, outcome: &mut Outcome) {
    let dir = match scenario.small_fs_kib {
        Some(_) => harness.dir.join("small-fs"),
        None => harness.mcap_dir(),
    };
    let files = crate::mcap_files(&dir, true);
    if files.is_empty() {
        outcome
            .failures
            .push(format!("no log file in {}", dir.display()));
        return;
    }
    let log = match harness.log_check(&files) {
        Ok(log) => log,
        Err(error) => {
            outcome.failures.push(error);
            return;
        }
    };
    outcome.figures.push(format!(
        "log {} samples, {} missing ({} recorded)",
        log.samples, log.missing, log.recorded
    ));
    if log.samples < scenario.check.log_min_samples {
        outcome.failures.push(format!(
            "the log holds {} samples, fewer than {}",
            log.samples, scenario.check.log_min_samples
        ));
    }
    match scenario.check.log_loss {
        LogLoss::None if log.missing > 0 => outcome.failures.push(format!(
            "log has sequence gaps: {} missing, unrecorded: {:?}",
            log.missing, log.unexplained
        )),
        LogLoss::Recorded if !log.unexplained.is_empty() => outcome.failures.push(format!(
            "log gaps the logger did not record: {:?}",
            log.unexplained
        )),
        _ => {}
    }
}

/// Prints the result table.
pub fn table(outcomes: &[Outcome]) -> String {
    let mut text = String::new();
    let width = |f: fn(&Outcome) -> usize, title: &str| {
        outcomes.iter().map(f).max().unwrap_or(0).max(title.len())
    };
    let name_w = width(|o| o.name.len(), "SCENARIO");
    let fault_w = width(|o| o.fault.chars().count(), "FAULT");
    text.push_str(&format!(
        "{:<name_w$}  {:<fault_w$}  {:<6}  EXPECTATION / MEASURED\n",
        "SCENARIO", "FAULT", "RESULT"
    ));
    for o in outcomes {
        text.push_str(&format!(
            "{:<name_w$}  {:<fault_w$}  {:<6}  {}\n",
            o.name,
            o.fault,
            o.result(),
            o.expect
        ));
        let pad = " ".repeat(name_w + fault_w + 12);
        if !o.figures.is_empty() {
            text.push_str(&format!("{pad}measured: {}\n", o.figures.join("; ")));
        }
        for failure in &o.failures {
            text.push_str(&format!("{pad}FAILED: {failure}\n"));
        }
    }
    text
}
