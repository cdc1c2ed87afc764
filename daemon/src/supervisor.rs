//! The supervisor: spawns services in dependency order, watches them (SIGCHLD through a
//! signalfd, heartbeats), restarts them with backoff, escalates, serves the control API and
//! publishes status and events. Everything wakes on a WaitSet: no polling.

use crate::config::{Escalation, ServiceConfig, Validated};
use crate::control::{ControlCommand, ControlRefusal, ControlServer};
use crate::policy::{Decision, ExitKind, RestartTracker};
use iceoryx2::prelude::*;
use nix::sys::signal::{SigSet, Signal};
use nix::sys::signalfd::{SfdFlags, SignalFd};
use nix::unistd::Pid;
use reckon_ipc_types::{
    ControlRequest, ControlResponse, DaemonEvent, DaemonStatus, FixedText, Heartbeat,
    ServiceStatusRow, WheelSpeedCommand, event_kind, log_level, registry, service_state,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use std::io::{BufRead, BufReader, Write};
use std::os::fd::AsRawFd;
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const MS: u64 = 1_000_000;
/// Timer resolution of the supervisor: deadlines, backoff, status.
const TICK: Duration = Duration::from_millis(20);
const STATUS_PERIOD_NS: u64 = 500 * MS;
const SAFE_STOP_PERIOD_NS: u64 = 50 * MS;

/// Where the daemon's and its services' lines go: stderr and the log file.
#[derive(Clone)]
pub struct LogSink(Arc<Mutex<Option<std::fs::File>>>);

impl LogSink {
    /// Appends to `path` (created with its directory) and echoes to stderr.
    pub fn open(path: &std::path::Path) -> Self {
        let file = path
            .parent()
            .map(std::fs::create_dir_all)
            .transpose()
            .ok()
            .and_then(|_| reckon_kit::paths::open_append(path).ok());
        if file.is_none() {
            tracing::error!(
                "cannot write the log file {}; logging to stderr only",
                path.display()
            );
        }
        Self(Arc::new(Mutex::new(file)))
    }

    /// Writes one line `name | text`.
    pub fn line(&self, name: &str, text: &str) {
        let line = format!("{name:>18} | {text}\n");
        let _ = std::io::stderr().write_all(line.as_bytes());
        if let Ok(mut file) = self.0.lock()
            && let Some(file) = file.as_mut()
        {
            let _ = file.write_all(line.as_bytes());
        }
    }
}

/// SIGCHLD as a readable file descriptor, for the WaitSet.
#[derive(Debug)]
pub struct ChildSignals {
    signalfd: SignalFd,
    descriptor: FileDescriptor,
}

impl ChildSignals {
    /// Blocks SIGCHLD in this thread (call before any other thread starts) and opens a signalfd.
    pub fn new() -> anyhow::Result<Self> {
        let mut mask = SigSet::empty();
        mask.add(Signal::SIGCHLD);
        mask.thread_block()?;
        let signalfd = SignalFd::with_flags(&mask, SfdFlags::SFD_NONBLOCK | SfdFlags::SFD_CLOEXEC)?;
        let descriptor = non_owning_descriptor(signalfd.as_raw_fd())?;
        Ok(Self {
            signalfd,
            descriptor,
        })
    }

    fn drain(&self) {
        // signalfd_siginfo records are 128 bytes; read until EAGAIN.
        let mut buffer = [0u8; 128 * 8];
        while matches!(nix::unistd::read(&self.signalfd, &mut buffer), Ok(n) if n > 0) {}
    }
}

#[allow(unsafe_code)]
fn non_owning_descriptor(fd: i32) -> anyhow::Result<FileDescriptor> {
    anyhow::ensure!(fd >= 0, "invalid signalfd");
    // SAFETY: `fd` is the signalfd owned by `ChildSignals`, which outlives this descriptor
    // (both live in the same struct); the non-owning descriptor never closes it.
    Ok(unsafe { FileDescriptor::non_owning_new_unchecked(fd) })
}

impl FileDescriptorBased for ChildSignals {
    fn file_descriptor(&self) -> &FileDescriptor {
        &self.descriptor
    }
}
impl SynchronousMultiplexing for ChildSignals {}

struct Running {
    child: Child,
    pid: u32,
    /// The spawn generation handed to it (`RECKON_GENERATION`): only its beats count.
    generation: u32,
    started_ns: u64,
}

struct Service {
    name: String,
    config: ServiceConfig,
    escalation: Escalation,
    state: u8,
    want_running: bool,
    process: Option<Running>,
    last_heartbeat_ns: u64,
    crash_detected_ns: Option<u64>,
    restart_due_ns: Option<u64>,
    stopping_since_ns: Option<u64>,
    restart_after_stop: bool,
    restarts: u32,
    last_exit_code: i32,
    last_exit_signal: i32,
    last_latency_us: u64,
    tracker: RestartTracker,
    killed_for_hang: bool,
    resume_at_ns: Option<u64>,
}

/// Everything the daemon runs with.
pub struct Options {
    /// The validated configuration.
    pub config: Validated,
    /// The iceoryx2 prefix.
    pub prefix: Prefix,
    /// Where reckon binaries are looked up first.
    pub bin_dir: PathBuf,
    /// `{run_dir}` of the configuration (pty links, locks): private, see `reckon_kit::paths`.
    pub run_dir: PathBuf,
    /// `{state_dir}`: checkpoints and calibration overrides (`$STATE_DIRECTORY` or the run dir).
    pub state_dir: PathBuf,
    /// `{logs_dir}`: the recordings (`$LOGS_DIRECTORY` or the run dir).
    pub logs_dir: PathBuf,
    /// `{config}`: the configuration file (the embedded one is written into `run_dir`).
    pub config_source: crate::overlay::ConfigSource,
    /// `{robot_id}`: the robot's id on the network.
    pub robot_id: String,
    /// Services to start although the configuration has `enabled = false`.
    pub enable: Vec<String>,
    /// The log.
    pub log: LogSink,
    /// systemd notification socket, when started by systemd.
    pub notify: Option<crate::supervisor::SdNotify>,
}

/// The supervisor's state.
pub struct Supervisor {
    services: Vec<Service>,
    order: Vec<usize>,
    node: IpcNode,
    status: TopicPublisher<DaemonStatus>,
    events: TopicPublisher<DaemonEvent>,
    /// Zero wheel commands during a safe stop; only then (the serial driver's own dead-man
    /// latch counts the command publishers, and the daemon must not look like a controller).
    wheels: Option<TopicPublisher<WheelSpeedCommand>>,
    /// The latest clear (`SafeStop::cleared_at_ns`): a started service became ready or an
    /// operator asked for a start.
    cleared_at_ns: u64,
    /// The latch at the motors (`daemon/safe_stop`); the topic admits this one publisher.
    latch: TopicPublisher<reckon_ipc_types::SafeStop>,
    /// Why the latch is set (the failed service).
    latch_cause: String,
    next_latch_ns: u64,
    safe_stop: bool,
    next_status_ns: u64,
    next_safe_stop_ns: u64,
    rng_state: u64,
    next_generation: u32,
    options: Options,
    shutdown: bool,
    ready_notified: bool,
    next_watchdog_ns: u64,
}

impl Supervisor {
    /// Prepares the services of `options` (nothing is started yet).
    pub fn new(options: Options) -> anyhow::Result<Self> {
        let node = IpcNode::new(&options.prefix, "reckond")?;
        let status = TopicPublisher::new(&node, registry::DAEMON_STATUS)?;
        let events = TopicPublisher::new(&node, registry::DAEMON_EVENTS)?;
        let latch = TopicPublisher::new(&node, registry::SAFE_STOP).map_err(|error| {
            anyhow::anyhow!(
                "{error:#}: another process holds the safe-stop latch of prefix {:?} (only the daemon may publish it)",
                options.prefix.as_str()
            )
        })?;
        let mut services = Vec::new();
        for (name, config) in &options.config.config.services {
            services.push(Service {
                name: name.clone(),
                escalation: config.effective_escalation(name),
                config: config.clone(),
                state: service_state::STOPPED,
                want_running: config.enabled || options.enable.contains(name),
                process: None,
                last_heartbeat_ns: 0,
                crash_detected_ns: None,
                restart_due_ns: None,
                stopping_since_ns: None,
                restart_after_stop: false,
                restarts: 0,
                last_exit_code: -1,
                last_exit_signal: 0,
                last_latency_us: 0,
                tracker: RestartTracker::default(),
                killed_for_hang: false,
                resume_at_ns: None,
            });
        }
        let order = options
            .config
            .start_order
            .iter()
            .filter_map(|name| services.iter().position(|s| &s.name == name))
            .collect();
        Ok(Self {
            services,
            order,
            node,
            status,
            events,
            wheels: None,
            cleared_at_ns: 0,
            latch,
            latch_cause: String::new(),
            next_latch_ns: 0,
            safe_stop: false,
            next_status_ns: 0,
            next_safe_stop_ns: 0,
            rng_state: monotonic_ns() | 1,
            // Not 0 (a process started by hand), and not the same after a daemon restart.
            next_generation: (monotonic_ns() as u32) | 1,
            options,
            shutdown: false,
            ready_notified: false,
            next_watchdog_ns: 0,
        })
    }

    fn jitter(&mut self) -> f64 {
        self.rng_state ^= self.rng_state << 13;
        self.rng_state ^= self.rng_state >> 7;
        self.rng_state ^= self.rng_state << 17;
        (self.rng_state >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Publishes an event; `figures` are (pid, code, value) as in `DaemonEvent`.
    fn event(
        &mut self,
        kind: u8,
        level: u8,
        service: Option<usize>,
        (pid, code, value): (u32, i32, u64),
        message: &str,
    ) {
        let name = service
            .map(|i| self.services[i].name.clone())
            .unwrap_or_default();
        self.options.log.line(
            if name.is_empty() { "reckond" } else { &name },
            &format!("[{}] {message}", event_kind::name(kind)),
        );
        let sample = DaemonEvent {
            kind,
            level,
            pid,
            code,
            value,
            service: FixedText::new(&name),
            message: FixedText::new(message),
            ..DaemonEvent::default()
        };
        if let Err(error) = self.events.publish(sample, monotonic_ns()) {
            tracing::warn!("event lost: {error:#}");
        }
    }

    fn resolve_command(&self, command: &str) -> PathBuf {
        if command.contains('/') {
            return PathBuf::from(command);
        }
        let local = self.options.bin_dir.join(command);
        if local.exists() {
            local
        } else {
            PathBuf::from(command)
        }
    }

    fn expand(&self, text: &str) -> String {
        text.replace("{prefix}", self.options.prefix.as_str())
            .replace("{run_dir}", &self.options.run_dir.display().to_string())
            .replace("{state_dir}", &self.options.state_dir.display().to_string())
            .replace("{logs_dir}", &self.options.logs_dir.display().to_string())
            .replace(
                "{config}",
                &self.options.config_source.path().display().to_string(),
            )
            .replace("{robot_id}", &self.options.robot_id)
    }

    fn spawn(&mut self, index: usize) {
        if let Some(line) = self.options.config_source.refresh() {
            self.options.log.line("reckond", &line);
        }
        let now = monotonic_ns();
        let generation = self.next_generation;
        self.next_generation = self.next_generation.wrapping_add(1).max(1);
        let service = &self.services[index];
        let program = self.resolve_command(&service.config.command);
        let args: Vec<String> = service.config.args.iter().map(|a| self.expand(a)).collect();
        let mut command = Command::new(&program);
        command
            .args(&args)
            .envs(&service.config.env)
            .env("RECKON_PREFIX", self.options.prefix.as_str())
            // The services' defaults and iceoryx2 root folder are then the daemon's own.
            .env(reckon_kit::paths::RUN_DIR_ENV, &self.options.run_dir)
            .env("STATE_DIRECTORY", &self.options.state_dir)
            .env("LOGS_DIRECTORY", &self.options.logs_dir)
            .env("RECKON_ROBOT_ID", &self.options.robot_id)
            .env("RECKON_SERVICE", &service.name)
            .env("RECKON_RESTART", service.restarts.to_string())
            .env(
                reckon_kit::heartbeat::GENERATION_ENV,
                generation.to_string(),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        prepare_child(&mut command);
        match command.spawn() {
            Ok(mut child) => {
                let pid = child.id();
                for stream in [
                    child
                        .stdout
                        .take()
                        .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
                    child
                        .stderr
                        .take()
                        .map(|s| Box::new(s) as Box<dyn std::io::Read + Send>),
                ]
                .into_iter()
                .flatten()
                {
                    let log = self.options.log.clone();
                    let name = self.services[index].name.clone();
                    let _ = std::thread::Builder::new()
                        .name(format!("log-{name}"))
                        .spawn(move || {
                            for line in BufReader::new(stream).lines() {
                                let Ok(line) = line else { break };
                                log.line(&name, &line);
                            }
                        });
                }
                let service = &mut self.services[index];
                service.process = Some(Running {
                    child,
                    pid,
                    generation,
                    started_ns: now,
                });
                service.state = service_state::STARTING;
                service.last_heartbeat_ns = now;
                service.restart_due_ns = None;
                service.killed_for_hang = false;
                service.resume_at_ns = None;
                self.event(
                    event_kind::SPAWNED,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    &format!("started {} {}", program.display(), args.join(" ")),
                );
            }
            Err(error) => {
                let message = format!("cannot start {}: {error}", program.display());
                self.event(
                    event_kind::EXITED,
                    log_level::ERROR,
                    Some(index),
                    (0, 127, 0),
                    &message,
                );
                self.after_exit(index, ExitKind::Code(127), now, 0);
            }
        }
    }

    fn dependencies_running(&self, index: usize) -> bool {
        self.services[index]
            .config
            .depends_on
            .iter()
            .all(|dependency| {
                self.services
                    .iter()
                    .any(|s| &s.name == dependency && s.state == service_state::RUNNING)
            })
    }

    fn start_due(&mut self, now: u64) {
        for position in 0..self.order.len() {
            let index = self.order[position];
            let service = &self.services[index];
            let due = match service.state {
                service_state::STOPPED => service.want_running,
                service_state::BACKOFF => service.restart_due_ns.is_some_and(|t| t <= now),
                _ => false,
            };
            if due && !self.shutdown && self.dependencies_running(index) {
                self.spawn(index);
            }
        }
    }

    fn signal_group(&self, index: usize, signal: Signal) -> bool {
        match &self.services[index].process {
            Some(running) => {
                nix::sys::signal::killpg(Pid::from_raw(running.pid as i32), signal).is_ok()
            }
            None => false,
        }
    }

    fn reap(&mut self) {
        let now = monotonic_ns();
        for index in 0..self.services.len() {
            let status = match self.services[index].process.as_mut() {
                Some(running) => match running.child.try_wait() {
                    Ok(Some(status)) => Some((status, running.pid, running.started_ns)),
                    _ => None,
                },
                None => None,
            };
            let Some((status, pid, started_ns)) = status else {
                continue;
            };
            // The service's group may hold helpers: make sure nothing of it survives.
            let _ = nix::sys::signal::killpg(Pid::from_raw(pid as i32), Signal::SIGKILL);
            self.services[index].process = None;
            let service = &mut self.services[index];
            let exit = if service.killed_for_hang {
                ExitKind::Hung
            } else if let Some(signal) = status.signal() {
                ExitKind::Signal(signal)
            } else {
                match status.code() {
                    Some(0) => ExitKind::Clean,
                    Some(code) => ExitKind::Code(code),
                    None => ExitKind::Code(-1),
                }
            };
            service.last_exit_code = status.code().unwrap_or(-1);
            service.last_exit_signal = status.signal().unwrap_or(0);
            let message = match exit {
                ExitKind::Clean => "exited cleanly".to_string(),
                ExitKind::Code(code) => format!("exited with code {code}"),
                ExitKind::Signal(signal) => {
                    format!("killed by signal {signal} ({})", signal_name(signal))
                }
                ExitKind::Hung => "killed after it stopped sending heartbeats".to_string(),
            };
            let level = if exit.is_failure() {
                log_level::ERROR
            } else {
                log_level::INFO
            };
            self.event(
                event_kind::EXITED,
                level,
                Some(index),
                (
                    pid,
                    status.code().unwrap_or(status.signal().unwrap_or(0)),
                    0,
                ),
                &message,
            );
            // Clean the dead process's iceoryx2 resources before anything is restarted.
            let _ = self.node.node.try_cleanup_dead_nodes();
            self.after_exit(index, exit, now, now.saturating_sub(started_ns));
        }
        self.start_due(now);
    }

    fn after_exit(&mut self, index: usize, exit: ExitKind, now: u64, ran_for_ns: u64) {
        let stopping = self.services[index].stopping_since_ns.take().is_some();
        if stopping || self.shutdown || !self.services[index].want_running {
            let service = &mut self.services[index];
            service.state = service_state::STOPPED;
            if service.restart_after_stop {
                service.restart_after_stop = false;
                service.want_running = true;
            }
            return;
        }
        let jitter = self.jitter();
        let service = &mut self.services[index];
        service.crash_detected_ns = Some(now);
        let decision = service
            .tracker
            .on_exit(&service.config, exit, now, ran_for_ns, jitter);
        match decision {
            Decision::RestartAfterNs(delay) => {
                service.state = service_state::BACKOFF;
                service.restart_due_ns = Some(now + delay);
                service.restarts += 1;
                let restarts = service.restarts;
                self.event(
                    event_kind::RESTARTING,
                    log_level::WARNING,
                    Some(index),
                    (0, restarts as i32, delay / MS),
                    &format!("restart {restarts} in {} ms", delay / MS),
                );
            }
            Decision::GiveUp => {
                service.state = service_state::FAILED;
                service.want_running = false;
                let message = format!(
                    "gave up: more than {} restarts within {} s",
                    service.config.max_restarts, service.config.period_s
                );
                self.event(
                    event_kind::FAILED,
                    log_level::FATAL,
                    Some(index),
                    (0, 0, 0),
                    &message,
                );
                self.escalate(index);
            }
            Decision::StayDown => {
                service.state = service_state::EXITED;
                service.want_running = false;
            }
        }
    }

    fn escalate(&mut self, index: usize) {
        match self.services[index].escalation {
            Escalation::SafeStop => {
                self.safe_stop = true;
                if self.wheels.is_none() {
                    match TopicPublisher::new(&self.node, registry::WHEEL_SPEEDS) {
                        Ok(wheels) => self.wheels = Some(wheels),
                        Err(error) => tracing::warn!(
                            "safe stop: no zero wheel commands ({error:#}); the latch stops the wheels"
                        ),
                    }
                }
                self.latch_cause = self.services[index].name.clone();
                self.next_latch_ns = 0;
                self.next_safe_stop_ns = 0;
                self.event(event_kind::ESCALATED, log_level::FATAL, Some(index), (0, 0, 0), "safe stop: the robot is commanded to zero speed until an operator restarts the service");
                self.publish_safe_stop(monotonic_ns());
            }
            Escalation::Shutdown => {
                self.event(
                    event_kind::ESCALATED,
                    log_level::FATAL,
                    Some(index),
                    (0, 0, 0),
                    "shutting the stack down",
                );
                self.shutdown = true;
            }
            Escalation::None => {}
        }
    }

    /// The latch's state, at once when it changes and twice a second (a restarted serial driver
    /// reads it from the history).
    fn publish_latch(&mut self, now: u64) {
        let sample = reckon_ipc_types::SafeStop {
            latched: u8::from(self.safe_stop),
            cause: FixedText::new(if self.safe_stop {
                &self.latch_cause
            } else {
                ""
            }),
            cleared_at_ns: self.cleared_at_ns,
            ..Default::default()
        };
        let _ = self.latch.publish(sample, now);
        self.next_latch_ns = now + 500 * MS;
    }

    fn publish_safe_stop(&mut self, now: u64) {
        let command = WheelSpeedCommand {
            valid_until_ns: now + 2 * SAFE_STOP_PERIOD_NS,
            ..WheelSpeedCommand::default()
        };
        if let Some(wheels) = self.wheels.as_mut() {
            let _ = wheels.publish(command, now);
        }
        self.next_safe_stop_ns = now + SAFE_STOP_PERIOD_NS;
    }

    fn on_heartbeat(&mut self, heartbeat: &Heartbeat, now: u64) {
        let Some(index) = self.services.iter().position(|s| {
            s.process
                .as_ref()
                .is_some_and(|p| p.pid == heartbeat.pid && p.generation == heartbeat.generation)
        }) else {
            return;
        };
        self.services[index].last_heartbeat_ns = now;
        if self.services[index].state == service_state::STARTING {
            self.services[index].state = service_state::RUNNING;
            // Releases the serial driver's own dead-man latch (a controller is back).
            self.cleared_at_ns = now;
            self.next_latch_ns = 0;
            let latency = self.services[index]
                .crash_detected_ns
                .take()
                .map(|t| (now - t) / 1000);
            let pid = heartbeat.pid;
            match latency {
                Some(us) => {
                    self.services[index].last_latency_us = us;
                    self.event(
                        event_kind::READY,
                        log_level::INFO,
                        Some(index),
                        (pid, 0, us),
                        &format!("ready again; restart latency {:.1} ms", us as f64 / 1000.0),
                    );
                }
                None => self.event(
                    event_kind::READY,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    "ready",
                ),
            }
            self.start_due(now);
        }
    }

    fn timers(&mut self, now: u64) {
        self.start_due(now);
        for index in 0..self.services.len() {
            let service = &self.services[index];
            let Some(running) = &service.process else {
                continue;
            };
            let pid = running.pid;
            if let Some(resume) = service.resume_at_ns
                && resume <= now
            {
                self.services[index].resume_at_ns = None;
                self.signal_group(index, Signal::SIGCONT);
                continue;
            }
            let service = &self.services[index];
            let silent_ms = now.saturating_sub(service.last_heartbeat_ns) / MS;
            let hung = match service.state {
                service_state::STARTING => {
                    running.started_ns + service.config.ready_timeout_ms * MS < now
                }
                service_state::RUNNING => silent_ms > service.config.heartbeat_timeout_ms,
                _ => false,
            };
            if hung && !service.killed_for_hang {
                let message = if service.state == service_state::STARTING {
                    format!(
                        "not ready within {} ms: killing it",
                        service.config.ready_timeout_ms
                    )
                } else {
                    format!("no heartbeat for {silent_ms} ms: killing it")
                };
                self.services[index].killed_for_hang = true;
                self.signal_group(index, Signal::SIGKILL);
                self.event(
                    event_kind::HUNG,
                    log_level::ERROR,
                    Some(index),
                    (pid, 0, silent_ms),
                    &message,
                );
            }
            let service = &self.services[index];
            if let Some(since) = service.stopping_since_ns
                && since + service.config.stop_timeout_ms * MS < now
            {
                self.signal_group(index, Signal::SIGKILL);
            }
        }
        if self.safe_stop && now >= self.next_safe_stop_ns {
            self.publish_safe_stop(now);
        }
        if now >= self.next_latch_ns {
            self.publish_latch(now);
        }
        if now >= self.next_status_ns {
            self.publish_status(now);
        }
        if let Some(notify) = &self.options.notify {
            let all_ready = self
                .services
                .iter()
                .all(|s| !s.want_running || s.state == service_state::RUNNING);
            if all_ready && !self.ready_notified {
                notify.send("READY=1\nSTATUS=all services running");
                self.ready_notified = true;
            }
            if let Some(period) = notify.watchdog_period_ns
                && now >= self.next_watchdog_ns
            {
                notify.send("WATCHDOG=1");
                self.next_watchdog_ns = now + period / 2;
            }
        }
    }

    fn publish_status(&mut self, now: u64) {
        let mut status = DaemonStatus {
            daemon_pid: std::process::id(),
            ..DaemonStatus::default()
        };
        for (slot, service) in status.rows.iter_mut().zip(&self.services) {
            *slot = ServiceStatusRow {
                name: FixedText::new(&service.name),
                uptime_ms: service
                    .process
                    .as_ref()
                    .map(|p| (now - p.started_ns) / MS)
                    .unwrap_or(0),
                last_restart_latency_us: service.last_latency_us,
                pid: service.process.as_ref().map(|p| p.pid).unwrap_or(0),
                restarts: service.restarts,
                last_exit_code: service.last_exit_code,
                last_exit_signal: service.last_exit_signal,
                state: service.state,
                ..ServiceStatusRow::default()
            };
        }
        status.row_count = self.services.len().min(reckon_ipc_types::MAX_SERVICES) as u32;
        let _ = self.status.publish(status, now);
        // Late subscribers (a restarted logger) get the event history without waiting for
        // the next event.
        self.events.update_connections();
        self.next_status_ns = now + STATUS_PERIOD_NS;
    }

    fn control(&mut self, request: &ControlRequest) -> ControlResponse {
        let now = monotonic_ns();
        let reply = |ok: bool, message: String| ControlResponse {
            ok: u8::from(ok),
            message: FixedText::new(&message),
            ..ControlResponse::default()
        };
        let names: Vec<&str> = self.services.iter().map(|s| s.name.as_str()).collect();
        let command = match crate::control::decode_request(
            request,
            &names,
            self.options.config.config.allow_fault_injection,
        ) {
            Ok(command) => command,
            Err(refusal) => {
                if let ControlRefusal::FaultInjectionOff { service } = refusal {
                    let pid = self.services[service].process.as_ref().map_or(0, |p| p.pid);
                    self.event(
                        event_kind::COMMAND,
                        log_level::WARNING,
                        Some(service),
                        (pid, request.signal, 0),
                        "fault injection refused (allow_fault_injection is off)",
                    );
                }
                return reply(false, refusal.message(&self.options.config.path));
            }
        };
        let index = match command {
            ControlCommand::Status => {
                return reply(true, format!("{} services", self.services.len()));
            }
            ControlCommand::Shutdown => {
                self.event(
                    event_kind::COMMAND,
                    log_level::INFO,
                    None,
                    (0, 0, 0),
                    "shutdown requested",
                );
                self.shutdown = true;
                return reply(true, "shutting down".into());
            }
            ControlCommand::Start { service, .. }
            | ControlCommand::Stop { service }
            | ControlCommand::Kill { service, .. }
            | ControlCommand::Hang { service, .. } => service,
        };
        let name = self.services[index].name.clone();
        let pid = self.services[index]
            .process
            .as_ref()
            .map(|p| p.pid)
            .unwrap_or(0);
        match command {
            ControlCommand::Start { restart, .. } => {
                let service = &mut self.services[index];
                service.tracker.reset();
                if self.safe_stop && service.escalation == Escalation::SafeStop {
                    self.safe_stop = false;
                    self.wheels = None;
                }
                self.cleared_at_ns = now;
                self.next_latch_ns = 0;
                let service = &mut self.services[index];
                if service.process.is_some() {
                    if !restart {
                        return reply(true, format!("{name} is already running (pid {pid})"));
                    }
                    service.restart_after_stop = true;
                    service.want_running = false;
                    service.stopping_since_ns = Some(now);
                    service.state = service_state::STOPPING;
                    self.signal_group(index, Signal::SIGTERM);
                } else {
                    service.want_running = true;
                    service.state = service_state::STOPPED;
                }
                self.event(
                    event_kind::COMMAND,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    if restart {
                        "restart requested"
                    } else {
                        "start requested"
                    },
                );
                self.start_due(now);
                reply(
                    true,
                    format!(
                        "{name}: {}",
                        if restart { "restarting" } else { "starting" }
                    ),
                )
            }
            ControlCommand::Stop { .. } => {
                let service = &mut self.services[index];
                service.want_running = false;
                if service.process.is_none() {
                    service.state = service_state::STOPPED;
                    return reply(true, format!("{name} is not running"));
                }
                service.stopping_since_ns = Some(now);
                service.state = service_state::STOPPING;
                self.signal_group(index, Signal::SIGTERM);
                self.event(
                    event_kind::COMMAND,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    "stop requested",
                );
                reply(true, format!("{name}: stopping"))
            }
            ControlCommand::Kill { signal, .. } => {
                if pid == 0 {
                    return reply(false, format!("{name} is not running"));
                }
                let sent = nix::sys::signal::kill(Pid::from_raw(pid as i32), signal).is_ok();
                self.event(
                    event_kind::FAULT_INJECTED,
                    log_level::WARNING,
                    Some(index),
                    (pid, request.signal, 0),
                    &format!("fault: {signal} sent"),
                );
                reply(sent, format!("{name}: {signal} sent to pid {pid}"))
            }
            ControlCommand::Hang { duration_ms, .. } => {
                if pid == 0 {
                    return reply(false, format!("{name} is not running"));
                }
                self.signal_group(index, Signal::SIGSTOP);
                self.services[index].resume_at_ns = Some(now + u64::from(duration_ms) * MS);
                self.event(
                    event_kind::FAULT_INJECTED,
                    log_level::WARNING,
                    Some(index),
                    (pid, 19, u64::from(duration_ms)),
                    &format!("fault: SIGSTOP for {} ms", duration_ms),
                );
                reply(
                    true,
                    format!("{name}: stopped (SIGSTOP) for {} ms", duration_ms),
                )
            }
            ControlCommand::Status | ControlCommand::Shutdown => reply(true, String::new()),
        }
    }

    /// Runs until SIGTERM/SIGINT, `reckon down` or a shutdown escalation; then stops every
    /// service in reverse dependency order.
    pub fn run(mut self, child_signals: ChildSignals) -> anyhow::Result<()> {
        let heartbeats = TopicSubscriber::<Heartbeat>::new(
            &self.node,
            registry::HEARTBEAT,
            SubscriberOptions {
                buffer_size: 64,
                history: 0,
            },
        )?;
        let control = ControlServer::new(&self.node)?;
        let waitset = self.node.waitset()?;
        let child_guard = waitset
            .attach_notification(&child_signals)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let heartbeat_guard = waitset
            .attach_notification(heartbeats.listener())
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let control_guard = waitset
            .attach_notification(control.listener())
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let tick_guard = waitset
            .attach_interval(TICK)
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
        let idle: Vec<&str> = self
            .services
            .iter()
            .filter(|s| !s.want_running)
            .map(|s| s.name.as_str())
            .collect();
        let idle = if idle.is_empty() {
            String::new()
        } else {
            format!(
                " ({} not enabled: `reckon start NAME` or --enable)",
                idle.join(", ")
            )
        };
        self.event(
            event_kind::INFO,
            log_level::INFO,
            None,
            (std::process::id(), 0, 0),
            &format!(
                "reckond up as robot {}: {} services from {}{idle}",
                self.options.robot_id,
                self.services.len(),
                self.options.config.path.display()
            ),
        );
        self.start_due(monotonic_ns());
        let mut failure = None;
        while !self.shutdown {
            let result = waitset.wait_and_process_once(|id| {
                let now = monotonic_ns();
                if id.has_event_from(&child_guard) {
                    child_signals.drain();
                    self.reap();
                }
                if id.has_event_from(&heartbeat_guard)
                    && let Err(error) = heartbeats.drain(|beat| self.on_heartbeat(beat, now))
                {
                    failure = Some(error);
                }
                if id.has_event_from(&control_guard)
                    && let Err(error) = control.serve(|request| self.control(request))
                {
                    tracing::warn!("control: {error:#}");
                }
                if id.has_event_from(&tick_guard) {
                    // Exits can race the signalfd; reaping on the tick too costs nothing.
                    self.reap();
                    self.timers(now);
                }
                CallbackProgression::Continue
            });
            if let Some(error) = failure.take() {
                tracing::error!("{error:#}");
            }
            match reckon_kit::node::keep_running(result) {
                Ok(true) => {}
                Ok(false) => break,
                Err(error) => {
                    self.stop_all();
                    return Err(error);
                }
            }
        }
        self.stop_all();
        Ok(())
    }

    fn stop_all(&mut self) {
        self.shutdown = true;
        self.event(
            event_kind::COMMAND,
            log_level::INFO,
            None,
            (0, 0, 0),
            "stopping every service",
        );
        let order: Vec<usize> = self.order.iter().rev().copied().collect();
        for index in order {
            if self.services[index].process.is_none() {
                continue;
            }
            let timeout_ns = self.services[index].config.stop_timeout_ms * MS;
            self.services[index].state = service_state::STOPPING;
            self.signal_group(index, Signal::SIGCONT);
            self.signal_group(index, Signal::SIGTERM);
            let start = monotonic_ns();
            let mut exited = None;
            while monotonic_ns() - start < timeout_ns {
                if let Some(running) = self.services[index].process.as_mut()
                    && let Ok(Some(status)) = running.child.try_wait()
                {
                    exited = Some(status);
                    break;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let pid = self.services[index]
                .process
                .as_ref()
                .map(|p| p.pid)
                .unwrap_or(0);
            let message = match exited {
                Some(status) => format!("stopped ({status})"),
                None => {
                    self.signal_group(index, Signal::SIGKILL);
                    if let Some(running) = self.services[index].process.as_mut() {
                        let _ = running.child.wait();
                    }
                    format!("did not stop within {} ms: killed", timeout_ns / MS)
                }
            };
            let _ = nix::sys::signal::killpg(Pid::from_raw(pid as i32), Signal::SIGKILL);
            self.services[index].process = None;
            self.services[index].state = service_state::STOPPED;
            self.event(
                event_kind::EXITED,
                log_level::INFO,
                Some(index),
                (pid, 0, 0),
                &message,
            );
        }
        let _ = self.node.node.try_cleanup_dead_nodes();
        self.publish_status(monotonic_ns());
    }
}

/// Puts a child in its own process group and makes it die with the daemon.
#[allow(unsafe_code)]
fn prepare_child(command: &mut Command) {
    use std::os::unix::process::CommandExt;
    command.process_group(0);
    let daemon_pid = std::process::id() as i32;
    // SAFETY: the closure runs between fork and exec and calls only async-signal-safe
    // functions (prctl, getppid, sigprocmask, _exit); it allocates nothing.
    unsafe {
        command.pre_exec(move || {
            nix::sys::prctl::set_pdeathsig(Some(Signal::SIGKILL)).map_err(std::io::Error::from)?;
            if nix::unistd::getppid().as_raw() != daemon_pid {
                // The daemon died between fork and prctl.
                libc::_exit(1);
            }
            // The daemon blocks SIGCHLD for its signalfd; children start with nothing blocked.
            let _ = nix::sys::signal::sigprocmask(
                nix::sys::signal::SigmaskHow::SIG_SETMASK,
                Some(&SigSet::empty()),
                None,
            );
            Ok(())
        });
    }
}

fn signal_name(signal: i32) -> &'static str {
    Signal::try_from(signal)
        .map(|s| s.as_str())
        .unwrap_or("unknown")
}

/// The systemd notification socket (`NOTIFY_SOCKET`), for `Type=notify` and `WatchdogSec`.
pub struct SdNotify {
    socket: std::os::unix::net::UnixDatagram,
    address: std::os::unix::net::SocketAddr,
    /// `WATCHDOG_USEC` in ns, when the watchdog is on.
    pub watchdog_period_ns: Option<u64>,
}

impl SdNotify {
    /// Reads `NOTIFY_SOCKET` and `WATCHDOG_USEC`; `None` when not started by systemd.
    pub fn from_env() -> Option<Self> {
        use std::os::linux::net::SocketAddrExt;
        let path = std::env::var("NOTIFY_SOCKET").ok()?;
        let address = match path.strip_prefix('@') {
            Some(abstract_name) => {
                std::os::unix::net::SocketAddr::from_abstract_name(abstract_name.as_bytes()).ok()?
            }
            None => std::os::unix::net::SocketAddr::from_pathname(&path).ok()?,
        };
        let socket = std::os::unix::net::UnixDatagram::unbound().ok()?;
        let watchdog_period_ns = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.parse::<u64>().ok())
            .map(|us| us * 1000);
        Some(Self {
            socket,
            address,
            watchdog_period_ns,
        })
    }

    /// Sends one notification.
    pub fn send(&self, text: &str) {
        if let Err(error) = self.socket.send_to_addr(text.as_bytes(), &self.address) {
            tracing::warn!("sd_notify: {error}");
        }
    }
}
