//! The supervisor loop: the shell around [`crate::lifecycle`]. It waits on a WaitSet (SIGCHLD,
//! heartbeats, control requests, the cleanup thread's answers) until the core's next deadline,
//! turns what woke it into [`Input`]s, and performs the core's [`Action`]s: spawning through
//! [`crate::process`], signals, and the status, event, latch and wheel publications. It makes no
//! lifecycle decision of its own.

use crate::cleaner::{CleanupAnswers, CleanupRequests};
use crate::config::Validated;
use crate::control::{ControlRefusal, ControlServer};
use crate::lifecycle::{Action, Input, Lifecycle, Target};
use crate::logsink::LogSink;
use crate::process::{ChildSignals, Launcher};
use iceoryx2::prelude::*;
use nix::sys::signal::Signal;
use nix::unistd::Pid;
use reckon_ipc_types::{
    ControlRequest, ControlResponse, DaemonEvent, DaemonStatus, FixedText, Heartbeat,
    WheelSpeedCommand, event_kind, heartbeat_state, log_level, registry,
};
use reckon_kit::topic::SubscriberOptions;
use reckon_kit::{IpcNode, Prefix, TopicPublisher, TopicSubscriber, monotonic_ns};
use std::collections::{HashMap, VecDeque};
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::Child;
use std::time::Duration;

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
}

/// The supervisor's state: the core, the children, the ports.
pub struct Supervisor {
    core: Lifecycle,
    names: Vec<String>,
    config: Validated,
    robot_id: String,
    launcher: Launcher,
    children: HashMap<u32, Child>,
    node: IpcNode,
    status: TopicPublisher<DaemonStatus>,
    events: TopicPublisher<DaemonEvent>,
    /// Zero wheel commands, only during a safe stop (see [`Action::WheelsPublisher`]).
    wheels: Option<TopicPublisher<WheelSpeedCommand>>,
    /// The latch at the motors (`daemon/safe_stop`); the topic admits this one publisher.
    latch: TopicPublisher<reckon_ipc_types::SafeStop>,
    /// What each running process was granted (policy byte, priority, nice), for the status.
    granted: HashMap<u32, (u8, u8, i8)>,
    /// Services already warned that their scheduling was not granted.
    sched_warned: std::collections::HashSet<String>,
    cleaner: CleanupRequests,
    /// Taken by [`Supervisor::run`] for its WaitSet.
    cleanup_answers: Option<CleanupAnswers>,
    log: LogSink,
    exit: bool,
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
        let (cleaner, cleanup_answers) = crate::cleaner::start(node.config.clone())?;
        let services: Vec<_> = options
            .config
            .config
            .services
            .iter()
            .map(|(name, config)| {
                let want = config.enabled || options.enable.contains(name);
                (name.clone(), config.clone(), want)
            })
            .collect();
        let names: Vec<String> = services.iter().map(|(name, ..)| name.clone()).collect();
        let order = options
            .config
            .start_order
            .iter()
            .filter_map(|name| names.iter().position(|n| n == name))
            .collect();
        let core = Lifecycle::new(
            services,
            order,
            crate::lifecycle::Options {
                watchdog_period_ns: sd_notify::watchdog_enabled().map(|d| d.as_nanos() as u64),
                notify_ready: std::env::var_os("NOTIFY_SOCKET").is_some(),
                seed: monotonic_ns(),
            },
        );
        let launcher = Launcher {
            bin_dir: options.bin_dir,
            prefix: options.prefix,
            run_dir: options.run_dir,
            state_dir: options.state_dir,
            logs_dir: options.logs_dir,
            config_source: options.config_source,
            robot_id: options.robot_id.clone(),
            log: options.log.clone(),
        };
        Ok(Self {
            core,
            names,
            config: options.config,
            robot_id: options.robot_id,
            launcher,
            children: HashMap::new(),
            node,
            status,
            events,
            wheels: None,
            latch,
            granted: HashMap::new(),
            sched_warned: std::collections::HashSet::new(),
            cleaner,
            cleanup_answers: Some(cleanup_answers),
            log: options.log,
            exit: false,
        })
    }

    /// Publishes and logs an event; `figures` are (pid, code, value) as in `DaemonEvent`.
    fn event(
        &mut self,
        kind: u8,
        level: u8,
        service: Option<usize>,
        (pid, code, value): (u32, i32, u64),
        message: &str,
    ) {
        let name = service.map_or("", |i| self.names[i].as_str());
        self.log.line(
            if name.is_empty() { "reckond" } else { name },
            &format!("[{}] {message}", event_kind::name(kind)),
        );
        let sample = DaemonEvent {
            kind,
            level,
            pid,
            code,
            value,
            service: FixedText::new(name),
            message: FixedText::new(message),
            ..DaemonEvent::default()
        };
        if let Err(error) = self.events.publish(sample, monotonic_ns()) {
            tracing::warn!("event lost: {error:#}");
        }
    }

    /// Feeds `input` to the core and performs what it says (and what that leads to); returns
    /// the reply to a control request.
    fn feed(&mut self, input: Input) -> Option<(bool, String)> {
        let mut pending = VecDeque::from([input]);
        let mut reply = None;
        while let Some(input) = pending.pop_front() {
            let now = monotonic_ns();
            for action in self.core.on(input, now) {
                match action {
                    Action::Spawn {
                        service,
                        generation,
                        restarts,
                        standby,
                    } => pending.push_back(self.spawn(service, generation, restarts, standby)),
                    Action::Reply { ok, message } => reply = Some((ok, message)),
                    action => self.perform(action, now),
                }
            }
        }
        reply
    }

    fn spawn(&mut self, service: usize, generation: u32, restarts: u32, standby: bool) -> Input {
        let config = &self.config.config.services[&self.names[service]];
        match self
            .launcher
            .spawn(&self.names[service], config, generation, restarts, standby)
        {
            Ok((child, command_line)) => {
                let pid = child.id();
                self.children.insert(pid, child);
                self.event(
                    event_kind::SPAWNED,
                    log_level::INFO,
                    Some(service),
                    (pid, 0, 0),
                    &format!(
                        "started {}{command_line}",
                        if standby { "a standby: " } else { "" }
                    ),
                );
                self.check_scheduling(service, pid);
                Input::Spawned {
                    service,
                    generation,
                    pid,
                }
            }
            Err(message) => Input::SpawnFailed {
                service,
                generation,
                message,
            },
        }
    }

    /// Reads back what the child was granted; warns once per service when it is not what its
    /// table asks for (a realtime policy without the privilege for it falls back to `other`).
    fn check_scheduling(&mut self, service: usize, pid: u32) {
        let wanted = self.config.config.services[&self.names[service]].scheduling();
        let Some((policy, priority, nice)) = crate::scheduling::effective(pid) else {
            return;
        };
        self.granted.insert(pid, (policy.wire(), priority, nice));
        let granted = (policy, priority, nice) == (wanted.policy, wanted.priority, wanted.nice);
        if !granted && self.sched_warned.insert(self.names[service].clone()) {
            let got = crate::scheduling::Scheduling {
                policy,
                priority,
                nice,
                cpus: Vec::new(),
            };
            let message = format!(
                "asked for {}, runs at {}: {}",
                wanted.describe(),
                got.describe(),
                crate::scheduling::realtime_limit_hint()
            );
            self.event(
                event_kind::INFO,
                log_level::WARNING,
                Some(service),
                (pid, 0, 0),
                &message,
            );
        }
    }

    fn perform(&mut self, action: Action, now: u64) {
        match action {
            Action::Signal { target, signal } => {
                let _ = match target {
                    Target::Process(pid) => {
                        nix::sys::signal::kill(Pid::from_raw(pid as i32), signal)
                    }
                    Target::Group(pid) => {
                        nix::sys::signal::killpg(Pid::from_raw(pid as i32), signal)
                    }
                };
            }
            Action::Event {
                kind,
                level,
                service,
                figures,
                message,
            } => self.event(kind, level, service, figures, &message),
            Action::Latch {
                latched,
                cause,
                cleared_at_ns,
            } => {
                let sample = reckon_ipc_types::SafeStop {
                    latched: u8::from(latched),
                    cause: FixedText::new(&cause),
                    cleared_at_ns,
                    ..Default::default()
                };
                let _ = self.latch.publish(sample, now);
            }
            Action::WheelsPublisher(open) => {
                self.wheels = None;
                if open {
                    match TopicPublisher::new(&self.node, registry::WHEEL_SPEEDS) {
                        Ok(wheels) => self.wheels = Some(wheels),
                        Err(error) => tracing::warn!(
                            "safe stop: no zero wheel commands ({error:#}); the latch stops the wheels"
                        ),
                    }
                }
            }
            Action::ZeroWheels { valid_until_ns } => {
                if let Some(wheels) = self.wheels.as_mut() {
                    let command = WheelSpeedCommand {
                        valid_until_ns,
                        ..WheelSpeedCommand::default()
                    };
                    let _ = wheels.publish(command, now);
                }
            }
            Action::Status => self.publish_status(now),
            Action::Cleanup { ticket } => self.cleaner.request(ticket),
            Action::NotifyReady => notify(&[
                sd_notify::NotifyState::Ready,
                sd_notify::NotifyState::Status("all services running"),
            ]),
            Action::NotifyWatchdog => notify(&[sd_notify::NotifyState::Watchdog]),
            Action::Exit => self.exit = true,
            // Handled by `feed`.
            Action::Spawn { .. } | Action::Reply { .. } => {}
        }
    }

    fn publish_status(&mut self, now: u64) {
        let mut status = DaemonStatus {
            daemon_pid: std::process::id(),
            ..DaemonStatus::default()
        };
        for (slot, row) in status.rows.iter_mut().zip(self.core.rows(now)) {
            *slot = row;
            if let Some(&(policy, priority, nice)) = self.granted.get(&row.pid) {
                slot.sched_policy = policy;
                slot.sched_priority = priority;
                slot.nice = nice;
            }
        }
        status.row_count = self.names.len().min(reckon_ipc_types::MAX_SERVICES) as u32;
        let _ = self.status.publish(status, now);
        // Late subscribers (a restarted logger) get the event history without waiting for
        // the next event.
        self.events.update_connections();
    }

    /// Collects every child that ended and tells the core.
    fn reap(&mut self) {
        let ended: Vec<(u32, std::process::ExitStatus)> = self
            .children
            .iter_mut()
            .filter_map(|(pid, child)| match child.try_wait() {
                Ok(Some(status)) => Some((*pid, status)),
                _ => None,
            })
            .collect();
        for (pid, status) in ended {
            self.children.remove(&pid);
            self.granted.remove(&pid);
            self.feed(Input::Exited {
                pid,
                code: status.code(),
                signal: status.signal(),
            });
        }
    }

    fn control(&mut self, request: &ControlRequest) -> ControlResponse {
        let reply = |ok: bool, message: &str| ControlResponse {
            ok: u8::from(ok),
            message: FixedText::new(message),
            ..ControlResponse::default()
        };
        let names: Vec<&str> = self.names.iter().map(String::as_str).collect();
        match crate::control::decode_request(
            request,
            &names,
            self.config.config.allow_fault_injection,
        ) {
            Ok(command) => {
                let (ok, message) = self
                    .feed(Input::Control(command))
                    .unwrap_or((false, "no answer".to_string()));
                reply(ok, &message)
            }
            Err(refusal) => {
                if let ControlRefusal::FaultInjectionOff { service } = refusal {
                    let pid = self.core.services()[service]
                        .phase
                        .process()
                        .map_or(0, |p| p.pid);
                    self.event(
                        event_kind::COMMAND,
                        log_level::WARNING,
                        Some(service),
                        (pid, request.signal, 0),
                        "fault injection refused (allow_fault_injection is off)",
                    );
                }
                reply(false, &refusal.message(&self.config.path))
            }
        }
    }

    /// Runs until SIGTERM/SIGINT, `reckon down` or a shutdown escalation has stopped every
    /// service (in reverse dependency order).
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
        let attach_error = |e| anyhow::anyhow!("attaching to the supervisor's WaitSet: {e:?}");
        let child_guard = waitset
            .attach_notification(&child_signals)
            .map_err(attach_error)?;
        // A state change wakes the daemon; the heartbeats are drained on every wake (below).
        let _heartbeat_guard = waitset
            .attach_notification(heartbeats.listener())
            .map_err(attach_error)?;
        let control_guard = waitset
            .attach_notification(control.listener())
            .map_err(attach_error)?;
        let cleanup_answers = self
            .cleanup_answers
            .take()
            .ok_or_else(|| anyhow::anyhow!("the supervisor runs once"))?;
        let cleaner_guard = waitset
            .attach_notification(&cleanup_answers)
            .map_err(attach_error)?;
        self.announce();
        self.feed(Input::Timer);
        let mut beats = Vec::with_capacity(64);
        while !self.exit {
            let timeout_ns = self.core.next_deadline_ns().saturating_sub(monotonic_ns());
            // Rounded up a little, so that the wake finds the deadline passed.
            let timeout = Duration::from_nanos(timeout_ns + 100_000);
            let result = waitset.wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&child_guard) {
                        child_signals.drain();
                        self.reap();
                    }
                    if id.has_event_from(&control_guard)
                        && let Err(error) = control.serve(|request| self.control(request))
                    {
                        tracing::warn!("control: {error:#}");
                    }
                    if id.has_event_from(&cleaner_guard)
                        && let Some(ticket) = cleanup_answers.done()
                    {
                        self.feed(Input::CleanupDone { ticket });
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            // Every wake: a beat that says nothing new is sent without a notification
            // (`reckon_kit::heartbeat`), and the deadline that woke the daemon may be the
            // one that beat moves.
            beats.clear();
            if let Err(error) = heartbeats.drain(|beat| {
                beats.push(Input::Heartbeat {
                    pid: beat.pid,
                    generation: beat.generation,
                    sent_ns: beat.header.published_ns,
                    standby: beat.state == heartbeat_state::STANDBY,
                });
            }) {
                tracing::error!("heartbeats: {error:#}");
            }
            for beat in beats.drain(..) {
                self.feed(beat);
            }
            // Exits can race the signalfd; reaping on every wake costs little.
            self.reap();
            self.feed(Input::Timer);
            // A tool that just connected (`reckon status`) gets the latest status and latch
            // now, not at their next publication.
            self.status.update_connections();
            self.latch.update_connections();
            match reckon_kit::node::keep_running(result) {
                Ok(true) => {}
                Ok(false) => {
                    self.feed(Input::Terminate);
                }
                Err(error) => {
                    self.stop_without_waitset();
                    return Err(error);
                }
            }
        }
        // Everything is stopped: the last cleanup may block here, nothing is supervised now.
        crate::cleaner::cleanup_dead_nodes(&self.node.config);
        Ok(())
    }

    fn announce(&mut self) {
        let idle: Vec<&str> = self
            .core
            .services()
            .iter()
            .filter(|s| !s.want)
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
        let message = format!(
            "reckond up as robot {}: {} services from {}{idle}",
            self.robot_id,
            self.names.len(),
            self.config.path.display()
        );
        self.event(
            event_kind::INFO,
            log_level::INFO,
            None,
            (std::process::id(), 0, 0),
            &message,
        );
    }

    /// The WaitSet failed: the same shutdown, driven by a plain sleep.
    fn stop_without_waitset(&mut self) {
        self.feed(Input::Terminate);
        let give_up = monotonic_ns() + 30_000_000_000;
        while !self.exit && monotonic_ns() < give_up {
            std::thread::sleep(Duration::from_millis(5));
            self.reap();
            self.feed(Input::Timer);
        }
        for (pid, child) in &mut self.children {
            let _ = nix::sys::signal::killpg(Pid::from_raw(*pid as i32), Signal::SIGKILL);
            let _ = child.wait();
        }
    }
}

fn notify(state: &[sd_notify::NotifyState]) {
    if let Err(error) = sd_notify::notify(state) {
        tracing::warn!("sd_notify: {error}");
    }
}
