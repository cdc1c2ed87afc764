//! The daemon's decisions, pure: every service's [`Phase`] and what to do about it. The
//! supervisor feeds [`Input`]s (a child exited, a heartbeat, a control command, a timer, the
//! end of a dead-node cleanup) with the time, and performs the [`Action`]s that come back
//! (spawn, signal, publish). Nothing here does I/O or reads a clock, so each rule is tested
//! below with made-up times.
//!
//! Rules, in short:
//! - a service starts when it is wanted, the stack is not shutting down, its dependencies
//!   run, and the dead-node cleanup of the last exit is done (or took longer than
//!   [`CLEANUP_WAIT_NS`]: iceoryx2 must never hold up a restart for long);
//! - starting → running on its first heartbeat of the spawn generation it was given (a beat
//!   from another pid or generation is ignored); no beat within `ready_timeout_ms` or
//!   `heartbeat_timeout_ms` → SIGKILL, and its exit counts as a hang;
//! - an exit that was not asked for goes to the restart policy: backoff, or failed (give up)
//!   and the service's escalation (safe stop, shutdown, none), or exited (policy says stay);
//! - a safe stop latches the motors until a service with that escalation is started again;
//! - a wake much later than the core's own next deadline is a stall of the supervisor: every
//!   heartbeat deadline starts again, nobody is blamed;
//! - shutdown stops the running services one at a time in reverse dependency order (SIGTERM,
//!   SIGKILL after `stop_timeout_ms`), then the daemon exits;
//! - a service with `standby = true` gets a warm standby once it runs (and the cleanup is
//!   done): a second process that beats `STANDBY` and waits. A restart promotes a ready
//!   standby ([`reckon_kit::standby::PROMOTE_SIGNAL`]) instead of spawning, without waiting
//!   for the cleanup (its ports are open); the first restart after a stable run does so at
//!   once, later ones in a row after their backoff. A standby is retired (SIGTERM) when its
//!   service stops, is restarted by an operator, fails or the daemon shuts down; one that
//!   exits or goes silent on its own is replaced after [`STANDBY_RETRY_NS`], doubling. A
//!   standby beats every [`reckon_kit::standby::STANDBY_BEAT_PERIOD`] and is silent when it
//!   has not beaten for [`standby_silence_ms`] (at least three of its beats).

use crate::config::{Escalation, ServiceConfig};
use crate::control::ControlCommand;
use crate::policy::{Decision, ExitKind, RestartTracker};
use nix::sys::signal::Signal;
use reckon_ipc_types::{FixedText, ServiceStatusRow, event_kind, log_level, service_state};
use reckon_kit::standby::standby_silence_ms;

/// Nanoseconds in `ms` milliseconds (saturating).
pub use reckon_ipc_types::time::ms_to_ns as ms;

/// How often the status is published [ns].
pub const STATUS_PERIOD_NS: u64 = ms(500);
/// How often zero wheel commands are published during a safe stop [ns].
pub const SAFE_STOP_PERIOD_NS: u64 = ms(50);
/// How often the latch state is published even when it does not change [ns].
pub const LATCH_PERIOD_NS: u64 = ms(500);
/// A wake this much later than the core's own next deadline is a stall of the supervisor [ns].
pub const STALL_NS: u64 = ms(250);
/// Longest a start waits for the dead-node cleanup of an earlier exit [ns].
pub const CLEANUP_WAIT_NS: u64 = ms(200);
/// During a shutdown, the pause after one service is gone before the next is stopped [ns]:
/// two of the logger's 50 ms batches, so that it has read every sample the gone service used
/// before their publishers go too (iceoryx2 drops a gone publisher's unread samples).
pub const SHUTDOWN_SETTLE_NS: u64 = ms(100);
/// After a standby failed, the next one starts this long later, doubled for each failure in
/// a row up to 32 times [ns].
pub const STANDBY_RETRY_NS: u64 = ms(1000);

/// A spawned process of a service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Process {
    /// Its pid (0 until the spawn is confirmed).
    pub pid: u32,
    /// The spawn generation handed to it (`RECKON_GENERATION`): only its beats count.
    pub generation: u32,
    /// When it was spawned [ns].
    pub started_ns: u64,
    /// Killed as hung when this passes with no heartbeat (ready timeout while starting).
    pub alive_until_ns: u64,
    /// A fault-injected SIGSTOP ends (SIGCONT) at this time.
    pub resume_at_ns: Option<u64>,
}

/// A service's warm standby.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Standby {
    /// Its process (its `alive_until_ns` is its heartbeat deadline).
    pub process: Process,
    /// It beat `STANDBY`: its ports are open, it can be promoted.
    pub ready: bool,
    /// Asked to go (SIGTERM) or killed: never promoted, its exit is expected.
    pub retiring: bool,
}

/// Where a service is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Not running: not wanted, or waiting for its dependencies.
    Stopped,
    /// Spawned, waiting for its first heartbeat.
    Starting(Process),
    /// Ready and sending heartbeats.
    Running(Process),
    /// Asked to stop (SIGTERM) at `since_ns`; SIGKILLed after the stop timeout (`killed`);
    /// started again once it is gone when `restart`.
    Stopping {
        process: Process,
        since_ns: u64,
        restart: bool,
        killed: bool,
    },
    /// SIGKILLed for a missed heartbeat or ready timeout; waiting for its exit.
    Killed(Process),
    /// Crashed; restarted at `due_ns`.
    Backoff { due_ns: u64 },
    /// Gave up after too many restarts.
    Failed,
    /// Ended and not restarted (policy `never`, or `on-failure` after a clean exit).
    Exited,
}

impl Phase {
    /// The state byte on the wire (`reckon_ipc_types::service_state`).
    pub fn wire(&self) -> u8 {
        match self {
            Phase::Stopped => service_state::STOPPED,
            Phase::Starting(_) => service_state::STARTING,
            Phase::Running(_) => service_state::RUNNING,
            Phase::Stopping { .. } | Phase::Killed(_) => service_state::STOPPING,
            Phase::Backoff { .. } => service_state::BACKOFF,
            Phase::Failed => service_state::FAILED,
            Phase::Exited => service_state::EXITED,
        }
    }

    /// The process, when one exists.
    pub fn process(&self) -> Option<&Process> {
        match self {
            Phase::Starting(p) | Phase::Running(p) | Phase::Killed(p) => Some(p),
            Phase::Stopping { process, .. } => Some(process),
            _ => None,
        }
    }

    /// Asked to stop at `now` (SIGTERM just sent); started again once gone when `restart`.
    fn stopping(process: Process, now: u64, restart: bool) -> Self {
        Phase::Stopping {
            process,
            since_ns: now,
            restart,
            killed: false,
        }
    }

    fn process_mut(&mut self) -> Option<&mut Process> {
        match self {
            Phase::Starting(p) | Phase::Running(p) | Phase::Killed(p) => Some(p),
            Phase::Stopping { process, .. } => Some(process),
            _ => None,
        }
    }
}

/// What happened.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// Time passed (the wait reached [`Lifecycle::next_deadline_ns`], or anything woke it).
    Timer,
    /// The [`Action::Spawn`] of `service` with `generation` made process `pid`.
    Spawned {
        service: usize,
        generation: u32,
        pid: u32,
    },
    /// The [`Action::Spawn`] of `service` with `generation` failed.
    SpawnFailed {
        service: usize,
        generation: u32,
        message: String,
    },
    /// Child `pid` ended: its exit code or the signal that ended it.
    Exited {
        pid: u32,
        code: Option<i32>,
        signal: Option<i32>,
    },
    /// A heartbeat from `pid` carrying spawn generation `generation`, sent at `sent_ns` (its
    /// `published_ns`: a beat that says nothing new wakes nobody and is read at the daemon's
    /// next wake, so liveness counts from when it was sent, never later than now); `standby`
    /// when its state is `STANDBY`.
    Heartbeat {
        pid: u32,
        generation: u32,
        sent_ns: u64,
        standby: bool,
    },
    /// A control request, decoded and allowed by policy.
    Control(ControlCommand),
    /// The dead-node cleanup [`Action::Cleanup`] `ticket` (and every earlier one) is done.
    CleanupDone { ticket: u64 },
    /// SIGTERM/SIGINT to the daemon.
    Terminate,
}

/// Whom a signal goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// The process alone.
    Process(u32),
    /// Its whole process group (the service's helpers too).
    Group(u32),
}

/// What the supervisor does.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Spawn `service` with `generation` (its `restarts` so far, for `RECKON_RESTART`), as a
    /// warm standby when `standby`; answer with [`Input::Spawned`] or [`Input::SpawnFailed`].
    Spawn {
        service: usize,
        generation: u32,
        restarts: u32,
        standby: bool,
    },
    /// Send `signal`.
    Signal { target: Target, signal: Signal },
    /// Publish (and log) an event; (pid, code, value) as in `DaemonEvent`.
    Event {
        kind: u8,
        level: u8,
        service: Option<usize>,
        figures: (u32, i32, u64),
        message: String,
    },
    /// The answer to the [`Input::Control`] being handled.
    Reply { ok: bool, message: String },
    /// Publish the safe-stop latch.
    Latch {
        latched: bool,
        cause: String,
        cleared_at_ns: u64,
    },
    /// Open (true) or close (false) the daemon's wheel-command publisher: only during a safe
    /// stop, so that otherwise no publisher looks like a controller.
    WheelsPublisher(bool),
    /// Publish a zero wheel command valid until `valid_until_ns`.
    ZeroWheels { valid_until_ns: u64 },
    /// Publish the status ([`Lifecycle::rows`]).
    Status,
    /// Remove the iceoryx2 resources of dead nodes, off the loop; answer with
    /// [`Input::CleanupDone`].
    Cleanup { ticket: u64 },
    /// Tell systemd everything runs (once).
    NotifyReady,
    /// Ping systemd's watchdog.
    NotifyWatchdog,
    /// Every service is stopped after a shutdown: the daemon ends.
    Exit,
}

/// One supervised service.
#[derive(Debug, Clone)]
pub struct Service {
    /// Its name.
    pub name: String,
    /// Its table of the configuration.
    pub config: ServiceConfig,
    escalation: Escalation,
    /// Where it is.
    pub phase: Phase,
    /// Should it run.
    pub want: bool,
    /// Restarts after crashes so far.
    pub restarts: u32,
    /// Its warm standby, if it has one now.
    pub standby: Option<Standby>,
    /// No new standby before this [ns] (after one failed).
    standby_not_before_ns: u64,
    /// Standbys that failed in a row.
    standby_failures: u32,
    last_exit_code: i32,
    last_exit_signal: i32,
    last_latency_us: u64,
    crash_detected_ns: Option<u64>,
    tracker: RestartTracker,
}

/// What the core runs with besides the services.
#[derive(Debug, Clone, Copy, Default)]
pub struct Options {
    /// systemd's watchdog period [ns], when it watches.
    pub watchdog_period_ns: Option<u64>,
    /// Send [`Action::NotifyReady`] once everything wanted runs (started by systemd).
    pub notify_ready: bool,
    /// Seeds the backoff jitter and the spawn generations (the daemon passes the clock).
    pub seed: u64,
}

/// Every service's phase and the daemon-wide state: the safe stop, shutdown, timers.
#[derive(Debug)]
pub struct Lifecycle {
    services: Vec<Service>,
    order: Vec<usize>,
    options: Options,
    rng_state: u64,
    next_generation: u32,
    /// The service whose failure latched the safe stop.
    safe_stop: Option<usize>,
    cleared_at_ns: u64,
    next_latch_ns: u64,
    next_zero_ns: u64,
    next_status_ns: u64,
    next_watchdog_ns: u64,
    ready_sent: bool,
    shutdown: bool,
    /// During a shutdown, when the last service stopped went (see [`SHUTDOWN_SETTLE_NS`]).
    last_gone_ns: Option<u64>,
    exit_sent: bool,
    cleanup_ticket: u64,
    /// The cleanup a start waits for: (ticket, requested at).
    cleanup_outstanding: Option<(u64, u64)>,
    /// The next deadline when the last input was handled (for the stall rule).
    expected_wake_ns: Option<u64>,
    out: Vec<Action>,
}

impl Lifecycle {
    /// The services (name, table, wanted at start) in the daemon's list order; `order` is the
    /// start order (indices into it, dependencies first).
    pub fn new(
        services: Vec<(String, ServiceConfig, bool)>,
        order: Vec<usize>,
        options: Options,
    ) -> Self {
        let services = services
            .into_iter()
            .map(|(name, config, want)| Service {
                escalation: config.effective_escalation(&name),
                name,
                config,
                phase: Phase::Stopped,
                want,
                restarts: 0,
                standby: None,
                standby_not_before_ns: 0,
                standby_failures: 0,
                last_exit_code: -1,
                last_exit_signal: 0,
                last_latency_us: 0,
                crash_detected_ns: None,
                tracker: RestartTracker::default(),
            })
            .collect();
        Self {
            services,
            order,
            options,
            rng_state: options.seed | 1,
            // Not 0 (a process started by hand), and not the same after a daemon restart.
            next_generation: (options.seed as u32) | 1,
            safe_stop: None,
            cleared_at_ns: 0,
            next_latch_ns: 0,
            next_zero_ns: 0,
            next_status_ns: 0,
            next_watchdog_ns: 0,
            ready_sent: false,
            shutdown: false,
            last_gone_ns: None,
            exit_sent: false,
            cleanup_ticket: 0,
            cleanup_outstanding: None,
            expected_wake_ns: None,
            out: Vec::new(),
        }
    }

    /// The services.
    pub fn services(&self) -> &[Service] {
        &self.services
    }

    /// True once a shutdown began.
    pub fn shutting_down(&self) -> bool {
        self.shutdown
    }

    /// The service whose failure holds the safe stop, if one does.
    pub fn safe_stop(&self) -> Option<&str> {
        self.safe_stop.map(|i| self.services[i].name.as_str())
    }

    /// Handles `input` at `now_ns`; returns what to do, in order.
    pub fn on(&mut self, input: Input, now_ns: u64) -> Vec<Action> {
        self.check_stall(now_ns);
        match input {
            Input::Timer => self.timers(now_ns),
            Input::Spawned {
                service,
                generation,
                pid,
            } => self.on_spawned(service, generation, pid),
            Input::SpawnFailed {
                service,
                generation,
                message,
            } if self.services[service]
                .standby
                .is_some_and(|s| s.process.generation == generation) =>
            {
                self.services[service].standby = None;
                self.standby_failed(service, now_ns, &format!("standby not started: {message}"));
            }
            Input::SpawnFailed {
                service, message, ..
            } => {
                self.event(
                    event_kind::EXITED,
                    log_level::ERROR,
                    Some(service),
                    (0, 127, 0),
                    message,
                );
                self.after_exit(service, ExitKind::Code(127), now_ns, 0);
            }
            Input::Exited { pid, code, signal } => self.on_exit(pid, code, signal, now_ns),
            Input::Heartbeat {
                pid,
                generation,
                sent_ns,
                standby,
            } => self.on_heartbeat(pid, generation, standby, sent_ns.min(now_ns), now_ns),
            Input::Control(command) => self.control(command, now_ns),
            Input::CleanupDone { ticket } => {
                if self
                    .cleanup_outstanding
                    .is_some_and(|(waiting, _)| ticket >= waiting)
                {
                    self.cleanup_outstanding = None;
                }
            }
            Input::Terminate => self.begin_shutdown("termination requested"),
        }
        self.start_due(now_ns);
        self.retire_unwanted_standbys(now_ns);
        if self.shutdown {
            self.advance_shutdown(now_ns);
        }
        self.expected_wake_ns = Some(self.next_deadline_ns());
        std::mem::take(&mut self.out)
    }

    /// When the core next has something to do [ns]; the supervisor waits until then (or an
    /// event).
    pub fn next_deadline_ns(&self) -> u64 {
        let mut next = self.next_status_ns.min(self.next_latch_ns);
        if self.safe_stop.is_some() {
            next = next.min(self.next_zero_ns);
        }
        if self.options.watchdog_period_ns.is_some() {
            next = next.min(self.next_watchdog_ns);
        }
        if let Some((_, since)) = self.cleanup_outstanding {
            next = next.min(since + CLEANUP_WAIT_NS);
        }
        if let Some(gone) = self.last_gone_ns.filter(|_| self.shutdown) {
            next = next.min(gone + SHUTDOWN_SETTLE_NS);
        }
        for service in &self.services {
            let due = match &service.phase {
                Phase::Starting(p) | Phase::Running(p) => Some(
                    p.resume_at_ns
                        .map_or(p.alive_until_ns, |r| r.min(p.alive_until_ns)),
                ),
                Phase::Stopping {
                    since_ns,
                    killed: false,
                    ..
                } => Some(since_ns + ms(service.config.stop_timeout_ms)),
                Phase::Backoff { due_ns } if !self.shutdown => Some(*due_ns),
                _ => None,
            };
            if let Some(due) = due {
                next = next.min(due);
            }
            match &service.standby {
                Some(standby) if standby.process.pid != 0 => {
                    next = next.min(standby.process.alive_until_ns);
                }
                // (While a cleanup is outstanding, its own deadline wakes the spawn.)
                None if service.config.standby
                    && !self.shutdown
                    && self.cleanup_outstanding.is_none()
                    && matches!(service.phase, Phase::Running(_)) =>
                {
                    next = next.min(service.standby_not_before_ns);
                }
                _ => {}
            }
        }
        next
    }

    /// The status rows at `now_ns`, one per service.
    pub fn rows(&self, now_ns: u64) -> impl Iterator<Item = ServiceStatusRow> + '_ {
        self.services.iter().map(move |service| {
            let process = service.phase.process();
            ServiceStatusRow {
                name: FixedText::new(&service.name),
                uptime_ms: process.map_or(0, |p| now_ns.saturating_sub(p.started_ns) / ms(1)),
                last_restart_latency_us: service.last_latency_us,
                pid: process.map_or(0, |p| p.pid),
                restarts: service.restarts,
                last_exit_code: service.last_exit_code,
                last_exit_signal: service.last_exit_signal,
                state: service.phase.wire(),
                standby_pid: service
                    .standby
                    .filter(|s| s.ready && !s.retiring)
                    .map_or(0, |s| s.process.pid),
                ..ServiceStatusRow::default()
            }
        })
    }

    fn jitter(&mut self) -> f64 {
        self.rng_state ^= self.rng_state << 13;
        self.rng_state ^= self.rng_state >> 7;
        self.rng_state ^= self.rng_state << 17;
        (self.rng_state >> 11) as f64 / (1u64 << 53) as f64
    }

    fn event(
        &mut self,
        kind: u8,
        level: u8,
        service: Option<usize>,
        figures: (u32, i32, u64),
        message: impl Into<String>,
    ) {
        self.out.push(Action::Event {
            kind,
            level,
            service,
            figures,
            message: message.into(),
        });
    }

    fn signal(&mut self, target: Target, signal: Signal) {
        self.out.push(Action::Signal { target, signal });
    }

    /// SIGCONT (a fault-injected SIGSTOP would hold the SIGTERM) and SIGTERM to the group.
    fn terminate(&mut self, pid: u32) {
        self.signal(Target::Group(pid), Signal::SIGCONT);
        self.signal(Target::Group(pid), Signal::SIGTERM);
    }

    fn reply(&mut self, ok: bool, message: impl Into<String>) {
        self.out.push(Action::Reply {
            ok,
            message: message.into(),
        });
    }

    /// A wake later than the deadline the core asked for by more than [`STALL_NS`] means the
    /// supervisor itself did not run: heartbeats that went unread are not the services' fault.
    fn check_stall(&mut self, now: u64) {
        let Some(expected) = self.expected_wake_ns else {
            return;
        };
        if now <= expected.saturating_add(STALL_NS) {
            return;
        }
        let stalled_ms = (now - expected) / ms(1);
        let mut forgiven = 0;
        for service in &mut self.services {
            let timeout = match service.phase {
                Phase::Starting(_) => service.config.ready_timeout_ms,
                Phase::Running(_) => service.config.heartbeat_timeout_ms,
                _ => continue,
            };
            if let Some(process) = service.phase.process_mut() {
                process.alive_until_ns = process.alive_until_ns.max(now + ms(timeout));
                forgiven += 1;
            }
            if let Some(standby) = service.standby.as_mut() {
                let timeout = ms(standby_silence_ms(service.config.heartbeat_timeout_ms));
                standby.process.alive_until_ns = standby.process.alive_until_ns.max(now + timeout);
            }
        }
        self.event(
            event_kind::INFO,
            log_level::WARNING,
            None,
            (0, 0, stalled_ms),
            format!(
                "the supervisor itself stalled for {stalled_ms} ms: the heartbeat deadlines of {forgiven} services start again (nobody is blamed)"
            ),
        );
    }

    fn dependencies_running(&self, index: usize) -> bool {
        self.services[index]
            .config
            .depends_on
            .iter()
            .all(|dependency| {
                self.services
                    .iter()
                    .any(|s| &s.name == dependency && matches!(s.phase, Phase::Running(_)))
            })
    }

    fn start_due(&mut self, now: u64) {
        if self.shutdown {
            return;
        }
        // Promotions first: a standby's ports are open, it waits for no cleanup.
        for position in 0..self.order.len() {
            let index = self.order[position];
            let due =
                matches!(self.services[index].phase, Phase::Backoff { due_ns } if due_ns <= now);
            if due && self.dependencies_running(index) {
                self.promote(index, now);
            }
        }
        let cleanup_pending = self
            .cleanup_outstanding
            .is_some_and(|(_, since)| now < since + CLEANUP_WAIT_NS);
        if cleanup_pending {
            return;
        }
        for position in 0..self.order.len() {
            let index = self.order[position];
            let service = &self.services[index];
            let due = match service.phase {
                Phase::Stopped => service.want,
                Phase::Backoff { due_ns } => due_ns <= now,
                _ => false,
            };
            if due && self.dependencies_running(index) {
                self.spawn(index, now);
            }
        }
        for position in 0..self.order.len() {
            let index = self.order[position];
            let service = &self.services[index];
            if service.config.standby
                && service.standby.is_none()
                && matches!(service.phase, Phase::Running(_))
                && now >= service.standby_not_before_ns
            {
                self.spawn_standby(index, now);
            }
        }
    }

    fn next_generation(&mut self) -> u32 {
        let generation = self.next_generation;
        self.next_generation = self.next_generation.wrapping_add(1).max(1);
        generation
    }

    /// A new process of `index` (pid 0 until the spawn is confirmed), asked of the supervisor.
    fn new_process(&mut self, index: usize, now: u64, standby: bool) -> Process {
        let generation = self.next_generation();
        let service = &self.services[index];
        let process = Process {
            pid: 0,
            generation,
            started_ns: now,
            alive_until_ns: now + ms(service.config.ready_timeout_ms),
            resume_at_ns: None,
        };
        self.out.push(Action::Spawn {
            service: index,
            generation,
            restarts: service.restarts,
            standby,
        });
        process
    }

    fn spawn_standby(&mut self, index: usize, now: u64) {
        let process = self.new_process(index, now, true);
        self.services[index].standby = Some(Standby {
            process,
            ready: false,
            retiring: false,
        });
    }

    /// Promotes the ready standby of `index`, if it has one: it becomes the starting process.
    fn promote(&mut self, index: usize, now: u64) -> bool {
        let service = &mut self.services[index];
        let Some(standby) = service
            .standby
            .filter(|s| s.ready && !s.retiring && s.process.pid != 0)
        else {
            return false;
        };
        service.standby = None;
        let pid = standby.process.pid;
        service.phase = Phase::Starting(Process {
            started_ns: now,
            alive_until_ns: now + ms(service.config.ready_timeout_ms),
            resume_at_ns: None,
            ..standby.process
        });
        self.signal(Target::Process(pid), reckon_kit::standby::PROMOTE_SIGNAL);
        self.event(
            event_kind::INFO,
            log_level::INFO,
            Some(index),
            (pid, 0, 0),
            format!("promoting the standby (pid {pid})"),
        );
        true
    }

    fn on_spawned(&mut self, index: usize, generation: u32, pid: u32) {
        let service = &mut self.services[index];
        if let Some(standby) = service
            .standby
            .as_mut()
            .filter(|s| s.process.generation == generation && s.process.pid == 0)
        {
            standby.process.pid = pid;
            if standby.retiring {
                self.terminate(pid);
            }
        } else if let Phase::Starting(process) = &mut service.phase
            && process.pid == 0
            && process.generation == generation
        {
            process.pid = pid;
        }
    }

    /// A standby failed (exited, silent, not started): the next one comes later.
    fn standby_failed(&mut self, index: usize, now: u64, why: &str) {
        let service = &mut self.services[index];
        let delay = STANDBY_RETRY_NS << service.standby_failures.min(5);
        service.standby_failures += 1;
        service.standby_not_before_ns = now + delay;
        self.event(
            event_kind::INFO,
            log_level::WARNING,
            Some(index),
            (0, 0, delay / ms(1)),
            format!("{why}; another standby in {} s", delay / ms(1000)),
        );
    }

    /// SIGTERM to every standby whose service no longer wants one: stopped, stopping
    /// (an operator's restart starts afresh), failed, or the daemon shutting down.
    fn retire_unwanted_standbys(&mut self, now: u64) {
        for index in 0..self.services.len() {
            let service = &mut self.services[index];
            let keep = !self.shutdown
                && service.want
                && matches!(
                    service.phase,
                    Phase::Starting(_)
                        | Phase::Running(_)
                        | Phase::Killed(_)
                        | Phase::Backoff { .. }
                );
            let Some(standby) = service.standby.as_mut().filter(|s| !s.retiring) else {
                continue;
            };
            if keep {
                continue;
            }
            standby.retiring = true;
            // SIGKILL if it is still there after the stop timeout.
            standby.process.alive_until_ns = now + ms(service.config.stop_timeout_ms);
            let pid = standby.process.pid;
            if pid != 0 {
                self.terminate(pid);
            }
        }
    }

    fn on_standby_exit(
        &mut self,
        index: usize,
        pid: u32,
        code: Option<i32>,
        signal: Option<i32>,
        now: u64,
    ) {
        let Some(standby) = self.services[index].standby.take() else {
            return;
        };
        self.signal(Target::Group(pid), Signal::SIGKILL);
        self.cleanup_ticket += 1;
        self.cleanup_outstanding = Some((self.cleanup_ticket, now));
        self.out.push(Action::Cleanup {
            ticket: self.cleanup_ticket,
        });
        if standby.retiring {
            return;
        }
        let how = match (code, signal) {
            (_, Some(signal)) => format!("killed by signal {signal} ({})", signal_name(signal)),
            (Some(code), None) => format!("exited with code {code}"),
            (None, None) => "ended".to_string(),
        };
        self.standby_failed(index, now, &format!("the standby (pid {pid}) {how}"));
    }

    fn spawn(&mut self, index: usize, now: u64) {
        let process = self.new_process(index, now, false);
        self.services[index].phase = Phase::Starting(process);
    }

    fn on_exit(&mut self, pid: u32, code: Option<i32>, signal: Option<i32>, now: u64) {
        if pid == 0 {
            return;
        }
        if let Some(index) = self
            .services
            .iter()
            .position(|s| s.standby.is_some_and(|sb| sb.process.pid == pid))
        {
            return self.on_standby_exit(index, pid, code, signal, now);
        }
        let Some(index) = self
            .services
            .iter()
            .position(|s| s.phase.process().is_some_and(|p| p.pid == pid))
        else {
            return;
        };
        let hung = matches!(self.services[index].phase, Phase::Killed(_));
        let started_ns = self.services[index]
            .phase
            .process()
            .map_or(now, |p| p.started_ns);
        let exit = if hung {
            ExitKind::Hung
        } else if let Some(signal) = signal {
            ExitKind::Signal(signal)
        } else {
            match code {
                Some(0) => ExitKind::Clean,
                Some(code) => ExitKind::Code(code),
                None => ExitKind::Code(-1),
            }
        };
        let service = &mut self.services[index];
        service.last_exit_code = code.unwrap_or(-1);
        service.last_exit_signal = signal.unwrap_or(0);
        // The service's group may hold helpers: nothing of it survives.
        self.signal(Target::Group(pid), Signal::SIGKILL);
        let message = match exit {
            ExitKind::Clean => "exited cleanly".to_string(),
            ExitKind::Code(code) => format!("exited with code {code}"),
            ExitKind::Signal(signal) => {
                format!("killed by signal {signal} ({})", signal_name(signal))
            }
            ExitKind::Hung => "killed after it stopped sending heartbeats".to_string(),
        };
        let level = if exit.is_failure() && !self.shutdown {
            log_level::ERROR
        } else {
            log_level::INFO
        };
        self.event(
            event_kind::EXITED,
            level,
            Some(index),
            (pid, code.or(signal).unwrap_or(0), 0),
            message,
        );
        // The dead process's iceoryx2 resources go before anything starts again.
        self.cleanup_ticket += 1;
        self.cleanup_outstanding = Some((self.cleanup_ticket, now));
        self.out.push(Action::Cleanup {
            ticket: self.cleanup_ticket,
        });
        if self.shutdown {
            self.last_gone_ns = Some(now);
        }
        self.after_exit(index, exit, now, now.saturating_sub(started_ns));
    }

    fn after_exit(&mut self, index: usize, exit: ExitKind, now: u64, ran_for_ns: u64) {
        let service = &mut self.services[index];
        if let Phase::Stopping { restart, .. } = service.phase {
            service.phase = Phase::Stopped;
            service.want = restart && !self.shutdown;
            return;
        }
        if self.shutdown || !service.want {
            service.phase = Phase::Stopped;
            return;
        }
        let jitter = self.jitter();
        let service = &mut self.services[index];
        service.crash_detected_ns = Some(now);
        match service
            .tracker
            .on_exit(&service.config, exit, now, ran_for_ns, jitter)
        {
            Decision::RestartAfterNs(delay) => {
                // The first restart after a stable run takes a ready standby at once.
                let at_once = service.tracker.in_a_row() == 1
                    && service.standby.is_some_and(|s| s.ready && !s.retiring);
                let delay = if at_once { 0 } else { delay };
                service.phase = Phase::Backoff {
                    due_ns: now + delay,
                };
                service.restarts += 1;
                let restarts = service.restarts;
                let message = if at_once {
                    format!("restart {restarts}: the standby takes over at once")
                } else {
                    format!("restart {restarts} in {} ms", delay / ms(1))
                };
                self.event(
                    event_kind::RESTARTING,
                    log_level::WARNING,
                    Some(index),
                    (0, restarts as i32, delay / ms(1)),
                    message,
                );
            }
            Decision::GiveUp => {
                service.phase = Phase::Failed;
                service.want = false;
                let message = format!(
                    "gave up: more than {} restarts within {} s",
                    service.config.max_restarts, service.config.period_s
                );
                self.event(
                    event_kind::FAILED,
                    log_level::FATAL,
                    Some(index),
                    (0, 0, 0),
                    message,
                );
                self.escalate(index, now);
            }
            Decision::StayDown => {
                service.phase = Phase::Exited;
                service.want = false;
            }
        }
    }

    fn escalate(&mut self, index: usize, now: u64) {
        match self.services[index].escalation {
            Escalation::SafeStop => {
                if self.safe_stop.is_none() {
                    self.out.push(Action::WheelsPublisher(true));
                }
                self.safe_stop = Some(index);
                self.event(
                    event_kind::ESCALATED,
                    log_level::FATAL,
                    Some(index),
                    (0, 0, 0),
                    "safe stop: the robot is commanded to zero speed until an operator restarts the service",
                );
                self.publish_latch(now);
                self.zero_wheels(now);
            }
            Escalation::Shutdown => {
                self.event(
                    event_kind::ESCALATED,
                    log_level::FATAL,
                    Some(index),
                    (0, 0, 0),
                    "shutting the stack down",
                );
                self.begin_shutdown("escalation");
            }
            Escalation::None => {}
        }
    }

    fn publish_latch(&mut self, now: u64) {
        self.out.push(Action::Latch {
            latched: self.safe_stop.is_some(),
            cause: self.safe_stop().unwrap_or_default().to_string(),
            cleared_at_ns: self.cleared_at_ns,
        });
        self.next_latch_ns = now + LATCH_PERIOD_NS;
    }

    fn zero_wheels(&mut self, now: u64) {
        self.out.push(Action::ZeroWheels {
            valid_until_ns: now + 2 * SAFE_STOP_PERIOD_NS,
        });
        self.next_zero_ns = now + SAFE_STOP_PERIOD_NS;
    }

    /// A clear releases the serial driver's own dead-man latch: a controller may be back.
    fn clear(&mut self, now: u64) {
        self.cleared_at_ns = now;
        self.next_latch_ns = now;
    }

    fn on_heartbeat(&mut self, pid: u32, generation: u32, standby: bool, sent: u64, now: u64) {
        if let Some(index) = self.services.iter().position(|s| {
            s.standby
                .is_some_and(|sb| sb.process.pid == pid && sb.process.generation == generation)
        }) {
            let service = &mut self.services[index];
            let timeout_ns = ms(standby_silence_ms(service.config.heartbeat_timeout_ms));
            let Some(sb) = service.standby.as_mut().filter(|sb| !sb.retiring) else {
                return;
            };
            if !standby {
                // It acts as the active process, but the daemon did not promote it: a second
                // driver or estimator must never run. Killed, and replaced later.
                sb.retiring = true;
                sb.process.alive_until_ns = u64::MAX;
                self.signal(Target::Group(pid), Signal::SIGKILL);
                self.standby_failed(
                    index,
                    now,
                    &format!("the standby (pid {pid}) acted as active without a promotion: killed"),
                );
                return;
            }
            sb.process.alive_until_ns = sb.process.alive_until_ns.max(sent + timeout_ns);
            if !sb.ready {
                sb.ready = true;
                service.standby_failures = 0;
                self.event(
                    event_kind::INFO,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    format!("standby ready (pid {pid}): a crash promotes it"),
                );
            }
            return;
        }
        let Some(index) = self.services.iter().position(|s| {
            s.phase
                .process()
                .is_some_and(|p| p.pid == pid && p.generation == generation)
        }) else {
            return;
        };
        let service = &mut self.services[index];
        let timeout_ns = ms(service.config.heartbeat_timeout_ms);
        match &mut service.phase {
            Phase::Running(process) => {
                process.alive_until_ns = process.alive_until_ns.max(sent + timeout_ns)
            }
            // A promoted standby's last STANDBY beat, sent before the promotion reached it.
            Phase::Starting(_) if standby => {}
            Phase::Starting(process) => {
                let mut process = *process;
                process.alive_until_ns = sent + timeout_ns;
                service.phase = Phase::Running(process);
                let message = match service.crash_detected_ns.take() {
                    Some(crashed_ns) => {
                        let us = now.saturating_sub(crashed_ns) / 1000;
                        service.last_latency_us = us;
                        (
                            us,
                            format!("ready again; restart latency {:.1} ms", us as f64 / 1000.0),
                        )
                    }
                    None => (0, "ready".to_string()),
                };
                self.event(
                    event_kind::READY,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, message.0),
                    message.1,
                );
                self.clear(now);
            }
            _ => {}
        }
    }

    fn timers(&mut self, now: u64) {
        for index in 0..self.services.len() {
            let service = &mut self.services[index];
            let stop_timeout_ns = ms(service.config.stop_timeout_ms);
            let ready_timeout_ms = service.config.ready_timeout_ms;
            match &mut service.phase {
                Phase::Starting(process) | Phase::Running(process) => {
                    let pid = process.pid;
                    if process.resume_at_ns.is_some_and(|t| t <= now) {
                        process.resume_at_ns = None;
                        self.signal(Target::Group(pid), Signal::SIGCONT);
                        continue;
                    }
                    if now <= process.alive_until_ns || pid == 0 {
                        continue;
                    }
                    let process = *process;
                    let starting = matches!(service.phase, Phase::Starting(_));
                    let last_sign_ns = if starting {
                        process.started_ns
                    } else {
                        process
                            .alive_until_ns
                            .saturating_sub(ms(service.config.heartbeat_timeout_ms))
                    };
                    let silent_ms = now.saturating_sub(last_sign_ns) / ms(1);
                    service.phase = Phase::Killed(process);
                    self.signal(Target::Group(pid), Signal::SIGKILL);
                    let message = if starting {
                        format!("not ready within {ready_timeout_ms} ms: killing it")
                    } else {
                        format!("no heartbeat for {silent_ms} ms: killing it")
                    };
                    self.event(
                        event_kind::HUNG,
                        log_level::ERROR,
                        Some(index),
                        (pid, 0, silent_ms),
                        message,
                    );
                }
                Phase::Stopping {
                    process,
                    since_ns,
                    killed,
                    ..
                } if !*killed && *since_ns + stop_timeout_ns < now => {
                    *killed = true;
                    let pid = process.pid;
                    let waited_ms = stop_timeout_ns / ms(1);
                    self.signal(Target::Group(pid), Signal::SIGKILL);
                    self.event(
                        event_kind::COMMAND,
                        log_level::WARNING,
                        Some(index),
                        (pid, 9, waited_ms),
                        format!("did not stop within {waited_ms} ms: killed"),
                    );
                }
                _ => {}
            }
        }
        for index in 0..self.services.len() {
            let Some(standby) = self.services[index]
                .standby
                .as_mut()
                .filter(|s| s.process.pid != 0 && now > s.process.alive_until_ns)
            else {
                continue;
            };
            let pid = standby.process.pid;
            let retired = std::mem::replace(&mut standby.retiring, true);
            standby.process.alive_until_ns = u64::MAX;
            let what = if standby.ready {
                "went silent"
            } else {
                "never became ready"
            };
            self.signal(Target::Group(pid), Signal::SIGKILL);
            if retired {
                continue;
            }
            self.standby_failed(
                index,
                now,
                &format!("the standby (pid {pid}) {what}: killed"),
            );
        }
        if self.safe_stop.is_some() && now >= self.next_zero_ns {
            self.zero_wheels(now);
        }
        if now >= self.next_latch_ns {
            self.publish_latch(now);
        }
        if now >= self.next_status_ns {
            self.out.push(Action::Status);
            self.next_status_ns = now + STATUS_PERIOD_NS;
        }
        if self.options.notify_ready && !self.ready_sent {
            let all_ready = self
                .services
                .iter()
                .all(|s| !s.want || matches!(s.phase, Phase::Running(_)));
            if all_ready {
                self.out.push(Action::NotifyReady);
                self.ready_sent = true;
            }
        }
        if let Some(period) = self.options.watchdog_period_ns
            && now >= self.next_watchdog_ns
        {
            self.out.push(Action::NotifyWatchdog);
            self.next_watchdog_ns = now + period / 2;
        }
    }

    fn control(&mut self, command: ControlCommand, now: u64) {
        let index = match command {
            ControlCommand::Status => {
                let count = self.services.len();
                return self.reply(true, format!("{count} services"));
            }
            ControlCommand::Shutdown => {
                self.event(
                    event_kind::COMMAND,
                    log_level::INFO,
                    None,
                    (0, 0, 0),
                    "shutdown requested",
                );
                self.begin_shutdown("shutdown requested");
                return self.reply(true, "shutting down");
            }
            ControlCommand::Start { service, .. }
            | ControlCommand::Stop { service }
            | ControlCommand::Kill { service, .. }
            | ControlCommand::Hang { service, .. } => service,
        };
        let name = self.services[index].name.clone();
        let pid = self.services[index].phase.process().map_or(0, |p| p.pid);
        match command {
            ControlCommand::Start { restart, .. } => self.start(index, restart, now),
            ControlCommand::Stop { .. } => {
                let service = &mut self.services[index];
                service.want = false;
                match &mut service.phase {
                    Phase::Starting(process) | Phase::Running(process) => {
                        let process = *process;
                        service.phase = Phase::stopping(process, now, false);
                        self.terminate(process.pid);
                    }
                    Phase::Stopping { restart, .. } => *restart = false,
                    Phase::Killed(_) => {}
                    phase => {
                        *phase = Phase::Stopped;
                        return self.reply(true, format!("{name} is not running"));
                    }
                }
                self.event(
                    event_kind::COMMAND,
                    log_level::INFO,
                    Some(index),
                    (pid, 0, 0),
                    "stop requested",
                );
                self.reply(true, format!("{name}: stopping"));
            }
            ControlCommand::Kill { signal, .. } => {
                if pid == 0 {
                    return self.reply(false, format!("{name} is not running"));
                }
                self.signal(Target::Process(pid), signal);
                self.event(
                    event_kind::FAULT_INJECTED,
                    log_level::WARNING,
                    Some(index),
                    (pid, signal as i32, 0),
                    format!("fault: {signal} sent"),
                );
                self.reply(true, format!("{name}: {signal} sent to pid {pid}"));
            }
            ControlCommand::Hang { duration_ms, .. } => {
                let Some(process) = self.services[index].phase.process_mut() else {
                    return self.reply(false, format!("{name} is not running"));
                };
                process.resume_at_ns = Some(now + ms(u64::from(duration_ms)));
                self.signal(Target::Group(pid), Signal::SIGSTOP);
                self.event(
                    event_kind::FAULT_INJECTED,
                    log_level::WARNING,
                    Some(index),
                    (pid, Signal::SIGSTOP as i32, u64::from(duration_ms)),
                    format!("fault: SIGSTOP for {duration_ms} ms"),
                );
                self.reply(
                    true,
                    format!("{name}: stopped (SIGSTOP) for {duration_ms} ms"),
                );
            }
            ControlCommand::Status | ControlCommand::Shutdown => {}
        }
    }

    fn start(&mut self, index: usize, restart: bool, now: u64) {
        let name = self.services[index].name.clone();
        if self.shutdown {
            return self.reply(false, format!("{name}: the daemon is shutting down"));
        }
        self.services[index].tracker.reset();
        if self.safe_stop.is_some() && self.services[index].escalation == Escalation::SafeStop {
            self.safe_stop = None;
            self.out.push(Action::WheelsPublisher(false));
        }
        // An operator start clears the serial driver's own latch too.
        self.clear(now);
        let service = &mut self.services[index];
        service.want = true;
        match &mut service.phase {
            Phase::Starting(process) | Phase::Running(process) => {
                let process = *process;
                if !restart {
                    let verb = if matches!(service.phase, Phase::Starting(_)) {
                        "starting"
                    } else {
                        "already running"
                    };
                    return self.reply(true, format!("{name} is {verb} (pid {})", process.pid));
                }
                service.phase = Phase::stopping(process, now, true);
                self.terminate(process.pid);
            }
            Phase::Stopping { restart: again, .. } => *again = true,
            // Dying already: its exit restarts it (it is wanted).
            Phase::Killed(_) => {}
            phase => *phase = Phase::Stopped,
        }
        let pid = self.services[index].phase.process().map_or(0, |p| p.pid);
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
        let verb = if restart { "restarting" } else { "starting" };
        self.reply(true, format!("{name}: {verb}"));
    }

    fn begin_shutdown(&mut self, why: &str) {
        if self.shutdown {
            return;
        }
        self.shutdown = true;
        self.event(
            event_kind::COMMAND,
            log_level::INFO,
            None,
            (0, 0, 0),
            format!("stopping every service ({why})"),
        );
        for service in &mut self.services {
            if matches!(service.phase, Phase::Backoff { .. }) {
                service.phase = Phase::Stopped;
            }
        }
    }

    /// One service at a time, the last started first, each [`SHUTDOWN_SETTLE_NS`] after the
    /// one before it went; the daemon exits when none is left.
    fn advance_shutdown(&mut self, now: u64) {
        let next = self
            .order
            .iter()
            .rev()
            .copied()
            .find(|&i| self.services[i].phase.process().is_some());
        let Some(index) = next else {
            if self.services.iter().any(|s| s.standby.is_some()) {
                // Only standbys are left: no settle to wait for, only their exits.
                self.last_gone_ns = None;
                return;
            }
            if !self.exit_sent {
                self.exit_sent = true;
                self.out.push(Action::Status);
                self.out.push(Action::Exit);
            }
            return;
        };
        if self
            .last_gone_ns
            .is_some_and(|gone| now < gone + SHUTDOWN_SETTLE_NS)
        {
            return;
        }
        let service = &mut self.services[index];
        if let Phase::Starting(process) | Phase::Running(process) = service.phase {
            service.phase = Phase::stopping(process, now, false);
            self.terminate(process.pid);
        }
    }
}

fn signal_name(signal: i32) -> &'static str {
    Signal::try_from(signal)
        .map(|s| s.as_str())
        .unwrap_or("unknown")
}

#[cfg(test)]
mod tests {
    //! Each rule of the lifecycle with made-up times. `Rig` answers spawns with pids and (unless
    //! told not to) cleanups at once, and moves time from deadline to deadline as the
    //! supervisor's wait would.
    use super::*;

    fn config(extra: &str) -> ServiceConfig {
        let mut table: toml::Table = toml::from_str(
            "command = \"x\"\nbackoff_initial_ms = 100\nbackoff_jitter = 0.0\nready_timeout_ms = 2000\nheartbeat_timeout_ms = 1000\nstop_timeout_ms = 500",
        )
        .expect("base table");
        table.extend(toml::from_str::<toml::Table>(extra).expect("extra lines"));
        table.try_into().expect("service table")
    }

    struct Rig {
        core: Lifecycle,
        now: u64,
        next_pid: u32,
        answer_cleanups: bool,
        /// Every action so far.
        log: Vec<Action>,
    }

    impl Rig {
        /// Services (name, extra table lines) in start order, all wanted.
        fn new(services: &[(&str, &str)]) -> Self {
            let list = services
                .iter()
                .map(|(name, extra)| (name.to_string(), config(extra), true))
                .collect();
            let order = (0..services.len()).collect();
            Self {
                core: Lifecycle::new(list, order, Options::default()),
                now: ms(1000),
                next_pid: 100,
                answer_cleanups: true,
                log: Vec::new(),
            }
        }

        fn index(&self, name: &str) -> usize {
            self.core
                .services()
                .iter()
                .position(|s| s.name == name)
                .expect("service")
        }

        fn phase(&self, name: &str) -> Phase {
            self.core.services()[self.index(name)].phase
        }

        fn process(&self, name: &str) -> Process {
            *self.phase(name).process().expect("a process")
        }

        /// Feeds `input` now; answers spawns and cleanups; returns every action that came.
        fn on(&mut self, input: Input) -> Vec<Action> {
            let mut pending = vec![input];
            let mut all = Vec::new();
            while let Some(input) = pending.pop() {
                for action in self.core.on(input, self.now) {
                    match &action {
                        Action::Spawn {
                            service,
                            generation,
                            ..
                        } => {
                            self.next_pid += 1;
                            pending.push(Input::Spawned {
                                service: *service,
                                generation: *generation,
                                pid: self.next_pid,
                            });
                        }
                        Action::Cleanup { ticket } if self.answer_cleanups => {
                            pending.push(Input::CleanupDone { ticket: *ticket })
                        }
                        _ => {}
                    }
                    all.push(action);
                }
            }
            self.log.extend(all.iter().cloned());
            all
        }

        /// Moves time forward by `ms_` ms, waking at every deadline on the way.
        fn advance(&mut self, ms_: u64) -> Vec<Action> {
            let target = self.now + ms(ms_);
            let mut all = Vec::new();
            loop {
                let next = self.core.next_deadline_ns().max(self.now + 1).min(target);
                self.now = next;
                all.extend(self.on(Input::Timer));
                if self.now >= target {
                    return all;
                }
            }
        }

        /// Moves time forward by `ms_` ms with the named services beating every 100 ms.
        fn advance_beating(&mut self, ms_: u64, names: &[&str]) -> Vec<Action> {
            let mut all = Vec::new();
            for _ in 0..ms_ / 100 {
                all.extend(self.advance(100));
                for name in names {
                    all.extend(self.beat(name));
                }
            }
            all
        }

        fn beat(&mut self, name: &str) -> Vec<Action> {
            let Some(process) = self.phase(name).process().copied() else {
                return Vec::new();
            };
            self.on(Input::Heartbeat {
                pid: process.pid,
                generation: process.generation,
                sent_ns: self.now,
                standby: false,
            })
        }

        fn standby(&self, name: &str) -> Option<Standby> {
            self.core.services()[self.index(name)].standby
        }

        /// The standby of `name` beats `STANDBY` (or, `standby` false, as an active process).
        fn beat_standby(&mut self, name: &str, standby: bool) -> Vec<Action> {
            let process = self.standby(name).expect("a standby").process;
            self.on(Input::Heartbeat {
                pid: process.pid,
                generation: process.generation,
                sent_ns: self.now,
                standby,
            })
        }

        fn exit(&mut self, name: &str, code: Option<i32>, signal: Option<i32>) -> Vec<Action> {
            let pid = self.process(name).pid;
            self.on(Input::Exited { pid, code, signal })
        }

        fn control(&mut self, command: ControlCommand) -> (bool, String, Vec<Action>) {
            let actions = self.on(Input::Control(command));
            let (ok, message) = actions
                .iter()
                .find_map(|a| match a {
                    Action::Reply { ok, message } => Some((*ok, message.clone())),
                    _ => None,
                })
                .expect("a reply");
            (ok, message, actions)
        }

        /// Brings every service up (spawned and beating once).
        fn up(&mut self) {
            for _ in 0..self.core.services().len() {
                self.on(Input::Timer);
                let names: Vec<String> = self
                    .core
                    .services()
                    .iter()
                    .map(|s| s.name.clone())
                    .collect();
                for name in names {
                    if matches!(self.phase(&name), Phase::Starting(_)) {
                        self.beat(&name);
                    }
                }
            }
            for service in self.core.services() {
                assert!(matches!(service.phase, Phase::Running(_)), "{service:?}");
            }
        }
    }

    fn spawns(actions: &[Action]) -> usize {
        actions
            .iter()
            .filter(|a| matches!(a, Action::Spawn { .. }))
            .count()
    }

    fn events(actions: &[Action], wanted: u8) -> Vec<&str> {
        actions
            .iter()
            .filter_map(|a| match a {
                Action::Event { kind, message, .. } if *kind == wanted => Some(message.as_str()),
                _ => None,
            })
            .collect()
    }

    fn signals(actions: &[Action]) -> Vec<(Target, Signal)> {
        actions
            .iter()
            .filter_map(|a| match a {
                Action::Signal { target, signal } => Some((*target, *signal)),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_crash_backs_off_then_restarts_and_reports_the_latency() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        let actions = rig.exit("a", None, Some(9));
        assert_eq!(
            rig.phase("a"),
            Phase::Backoff {
                due_ns: rig.now + ms(100)
            }
        );
        assert_eq!(
            events(&actions, event_kind::RESTARTING),
            ["restart 1 in 100 ms"]
        );
        assert!(events(&actions, event_kind::EXITED)[0].contains("killed by signal 9 (SIGKILL)"));
        assert_eq!(spawns(&rig.advance(99)), 0);
        assert_eq!(spawns(&rig.advance(2)), 1);
        rig.advance(5);
        let ready = rig.beat("a");
        assert_eq!(
            events(&ready, event_kind::READY),
            ["ready again; restart latency 106.0 ms"]
        );
        assert_eq!(rig.core.services()[0].restarts, 1);
    }

    #[test]
    fn a_crash_loop_fails_escalates_to_a_safe_stop_and_a_start_clears_it() {
        let mut rig = Rig::new(&[("a", "max_restarts = 2\nescalation = \"safe-stop\"")]);
        rig.up();
        let mut last = Vec::new();
        for _ in 0..3 {
            last = rig.exit("a", Some(3), None);
            rig.advance(1000);
        }
        assert_eq!(rig.phase("a"), Phase::Failed);
        assert_eq!(
            events(&last, event_kind::FAILED),
            ["gave up: more than 2 restarts within 30 s"]
        );
        assert!(last.contains(&Action::WheelsPublisher(true)));
        assert!(
            last.iter()
                .any(|a| matches!(a, Action::Latch { latched: true, cause, .. } if cause == "a"))
        );
        assert_eq!(rig.core.safe_stop(), Some("a"));
        // Zero wheel commands every 50 ms while it holds.
        let zeros = rig
            .advance(500)
            .iter()
            .filter(|a| matches!(a, Action::ZeroWheels { .. }))
            .count();
        assert!((9..=11).contains(&zeros), "{zeros} zero commands in 500 ms");
        // Nothing restarts it by itself.
        assert_eq!(spawns(&rig.advance(5000)), 0);
        let (ok, _, actions) = rig.control(ControlCommand::Start {
            service: 0,
            restart: false,
        });
        assert!(ok);
        assert!(actions.contains(&Action::WheelsPublisher(false)));
        assert_eq!(spawns(&actions), 1);
        assert_eq!(rig.core.safe_stop(), None);
        let later = rig.advance(1);
        assert!(
            later
                .iter()
                .any(|a| matches!(a, Action::Latch { latched: false, .. }))
        );
    }

    #[test]
    fn a_hung_service_is_killed_and_its_exit_counts_as_a_hang() {
        let mut rig = Rig::new(&[("a", ""), ("b", "")]);
        rig.up();
        let pid = rig.process("a").pid;
        // b keeps beating, a goes silent.
        let actions = rig.advance_beating(1200, &["b"]);
        assert_eq!(signals(&actions), [(Target::Group(pid), Signal::SIGKILL)]);
        let hung = events(&actions, event_kind::HUNG);
        assert!(
            hung.len() == 1 && hung[0].starts_with("no heartbeat for 10"),
            "{hung:?}"
        );
        assert!(matches!(rig.phase("a"), Phase::Killed(_)));
        assert!(matches!(rig.phase("b"), Phase::Running(_)));
        let exit = rig.exit("a", None, Some(9));
        assert_eq!(
            events(&exit, event_kind::EXITED),
            ["killed after it stopped sending heartbeats"]
        );
        assert!(matches!(rig.phase("a"), Phase::Backoff { .. }));
        assert_eq!(spawns(&rig.advance(200)), 1);
    }

    #[test]
    fn a_service_never_ready_is_killed_after_its_ready_timeout() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.on(Input::Timer);
        assert_eq!(signals(&rig.advance(1999)), []);
        let actions = rig.advance(2);
        assert_eq!(
            events(&actions, event_kind::HUNG),
            ["not ready within 2000 ms: killing it"]
        );
    }

    #[test]
    fn a_beat_read_late_counts_from_when_it_was_sent() {
        // Beats that say nothing new are sent quietly and read at the daemon's next wake.
        for (stamp, alive_ms) in [(Some(100u64), 1000u64), (None, 1800)] {
            let mut rig = Rig::new(&[("a", "")]);
            rig.up();
            let process = rig.process("a");
            let start = rig.now;
            rig.advance(100);
            // Read 800 ms after it was sent (or stamped in the future: counts as the read).
            rig.advance(800);
            rig.on(Input::Heartbeat {
                pid: process.pid,
                generation: process.generation,
                sent_ns: stamp.map_or(u64::MAX, |ms_| start + ms(ms_)),
                standby: false,
            });
            rig.advance(alive_ms + 100 - 900 - 50);
            assert!(matches!(rig.phase("a"), Phase::Running(_)), "{stamp:?}");
            rig.advance(100);
            assert!(
                matches!(rig.phase("a"), Phase::Killed(_)),
                "{stamp:?}: alive {} ms after the sending: {:?}",
                (rig.now - start) / 1_000_000 - 100,
                rig.phase("a")
            );
        }
    }

    #[test]
    fn heartbeats_from_another_pid_or_generation_do_not_keep_a_hung_service_alive() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        let process = rig.process("a");
        let mut killed = false;
        for _ in 0..15 {
            rig.advance(100);
            for (pid, generation) in [
                (process.pid + 1, process.generation),
                (process.pid, process.generation.wrapping_add(1)),
                (process.pid, 0),
            ] {
                rig.on(Input::Heartbeat {
                    pid,
                    generation,
                    sent_ns: rig.now,
                    standby: false,
                });
            }
            killed |= matches!(rig.phase("a"), Phase::Killed(_));
        }
        assert!(
            killed,
            "forged heartbeats kept it alive: {:?}",
            rig.phase("a")
        );
    }

    #[test]
    fn a_stall_of_the_supervisor_is_not_blamed_on_the_services() {
        let mut rig = Rig::new(&[("a", ""), ("b", "")]);
        rig.up();
        rig.advance_beating(500, &["a", "b"]);
        // The loop does not run for 3 s (iceoryx2 blocked it, the machine was frozen…).
        rig.now += ms(3000);
        let actions = rig.on(Input::Timer);
        assert_eq!(signals(&actions), [], "a stall killed services");
        let stall = events(&actions, event_kind::INFO);
        assert!(
            stall.len() == 1 && stall[0].contains("stalled for"),
            "{stall:?}"
        );
        // Beats resume: nothing happens; a service that stays silent is killed a timeout later.
        let actions = rig.advance_beating(900, &["b"]);
        assert_eq!(signals(&actions), []);
        let actions = rig.advance_beating(300, &["b"]);
        assert_eq!(signals(&actions).len(), 1);
        assert!(matches!(rig.phase("a"), Phase::Killed(_)));
    }

    #[test]
    fn a_stop_during_backoff_cancels_the_restart() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        rig.exit("a", Some(1), None);
        let (ok, message, _) = rig.control(ControlCommand::Stop { service: 0 });
        assert!(ok && message == "a is not running", "{message}");
        assert_eq!(rig.phase("a"), Phase::Stopped);
        assert_eq!(spawns(&rig.advance(5000)), 0);
    }

    #[test]
    fn a_start_while_starting_or_running_spawns_nothing_more() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.on(Input::Timer);
        let (ok, message, actions) = rig.control(ControlCommand::Start {
            service: 0,
            restart: false,
        });
        assert!(ok && message.contains("is starting"), "{message}");
        assert_eq!(spawns(&actions), 0);
        rig.beat("a");
        let (_, message, actions) = rig.control(ControlCommand::Start {
            service: 0,
            restart: false,
        });
        assert!(message.contains("already running"), "{message}");
        assert_eq!(spawns(&actions), 0);
    }

    #[test]
    fn a_restart_of_a_stopping_service_starts_it_once_it_is_gone() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        let pid = rig.process("a").pid;
        let (_, _, actions) = rig.control(ControlCommand::Stop { service: 0 });
        assert_eq!(
            signals(&actions),
            [
                (Target::Group(pid), Signal::SIGCONT),
                (Target::Group(pid), Signal::SIGTERM)
            ]
        );
        let (ok, _, actions) = rig.control(ControlCommand::Start {
            service: 0,
            restart: true,
        });
        assert!(ok);
        assert_eq!(signals(&actions), [], "a second SIGTERM");
        let actions = rig.exit("a", Some(0), None);
        assert_eq!(spawns(&actions), 1, "not started again once stopped");
        assert_eq!(
            events(&actions, event_kind::RESTARTING),
            Vec::<&str>::new(),
            "counted as a crash"
        );
        assert_eq!(rig.core.services()[0].restarts, 0);
    }

    #[test]
    fn a_stop_that_is_not_obeyed_ends_in_sigkill() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        let pid = rig.process("a").pid;
        rig.control(ControlCommand::Stop { service: 0 });
        assert_eq!(signals(&rig.advance(499)), []);
        let actions = rig.advance(2);
        assert_eq!(signals(&actions), [(Target::Group(pid), Signal::SIGKILL)]);
        assert_eq!(
            events(&actions, event_kind::COMMAND),
            ["did not stop within 500 ms: killed"]
        );
        rig.exit("a", None, Some(9));
        assert_eq!(rig.phase("a"), Phase::Stopped);
        assert_eq!(spawns(&rig.advance(1000)), 0);
    }

    #[test]
    fn each_escalation_policy_does_what_it_says() {
        for (escalation, latched, shutting_down) in [
            ("safe-stop", true, false),
            ("shutdown", false, true),
            ("none", false, false),
        ] {
            let mut rig = Rig::new(&[
                ("other", ""),
                (
                    "a",
                    &format!("max_restarts = 0\nescalation = \"{escalation}\""),
                ),
            ]);
            rig.up();
            let actions = rig.exit("a", Some(1), None);
            assert_eq!(rig.phase("a"), Phase::Failed, "{escalation}");
            assert_eq!(rig.core.safe_stop().is_some(), latched, "{escalation}");
            assert_eq!(rig.core.shutting_down(), shutting_down, "{escalation}");
            assert_eq!(
                events(&actions, event_kind::ESCALATED).len(),
                usize::from(escalation != "none"),
                "{escalation}"
            );
            let other = rig.process("other").pid;
            let term = (Target::Group(other), Signal::SIGTERM);
            assert_eq!(
                signals(&actions).contains(&term),
                shutting_down,
                "{escalation}"
            );
        }
    }

    #[test]
    fn the_restart_policies_never_and_on_failure_leave_it_down() {
        for (policy, code, restarted) in [
            ("never", 1, false),
            ("on-failure", 0, false),
            ("on-failure", 1, true),
            ("always", 0, true),
        ] {
            let mut rig = Rig::new(&[("a", &format!("restart = \"{policy}\""))]);
            rig.up();
            rig.exit("a", Some(code), None);
            let phase = rig.phase("a");
            assert_eq!(
                matches!(phase, Phase::Backoff { .. }),
                restarted,
                "{policy} {code}: {phase:?}"
            );
            if !restarted {
                assert_eq!(phase, Phase::Exited);
            }
        }
    }

    #[test]
    fn shutdown_stops_in_reverse_dependency_order_one_at_a_time_then_exits() {
        let mut rig = Rig::new(&[
            ("a", ""),
            ("b", "depends_on = [\"a\"]"),
            ("c", "depends_on = [\"b\"]"),
        ]);
        rig.up();
        let pids: Vec<u32> = ["a", "b", "c"].iter().map(|n| rig.process(n).pid).collect();
        let mut actions = rig.on(Input::Terminate);
        for (position, name) in [(2, "c"), (1, "b"), (0, "a")] {
            let terms: Vec<Target> = signals(&actions)
                .into_iter()
                .filter(|(_, s)| *s == Signal::SIGTERM)
                .map(|(t, _)| t)
                .collect();
            assert_eq!(terms, [Target::Group(pids[position])], "stopping {name}");
            assert!(!actions.contains(&Action::Exit));
            let gone = rig.exit(name, Some(0), None);
            if name == "a" {
                actions = gone;
                break;
            }
            // The next one waits for the logger to read what the gone one used.
            assert!(
                signals(&gone).iter().all(|(_, s)| *s != Signal::SIGTERM),
                "{gone:?}"
            );
            assert!(
                signals(&rig.advance(99))
                    .iter()
                    .all(|(_, s)| *s != Signal::SIGTERM)
            );
            actions = rig.advance(2);
        }
        assert!(actions.contains(&Action::Exit));
        assert_eq!(
            spawns(&rig.log),
            3,
            "something was restarted during the shutdown"
        );
    }

    #[test]
    fn dependencies_start_first_and_a_start_waits_for_the_dead_node_cleanup() {
        let mut rig = Rig::new(&[("a", ""), ("b", "depends_on = [\"a\"]")]);
        let first = rig.on(Input::Timer);
        assert_eq!(spawns(&first), 1, "b started before a was ready");
        assert!(matches!(rig.phase("b"), Phase::Stopped));
        rig.beat("a");
        assert!(matches!(rig.phase("b"), Phase::Starting(_)));
        rig.beat("b");
        // A crash: the restart waits for the cleanup, or for CLEANUP_WAIT_NS at most.
        rig.answer_cleanups = false;
        let exit = rig.exit("b", Some(1), None);
        let ticket = exit
            .iter()
            .find_map(|a| match a {
                Action::Cleanup { ticket } => Some(*ticket),
                _ => None,
            })
            .expect("a cleanup");
        assert_eq!(
            spawns(&rig.advance(150)),
            0,
            "started before the cleanup was done"
        );
        assert_eq!(spawns(&rig.on(Input::CleanupDone { ticket })), 1);
        // A cleanup that never ends holds a start back CLEANUP_WAIT_NS at most.
        rig.beat("b");
        rig.exit("b", Some(1), None);
        assert_eq!(spawns(&rig.advance(199)), 0);
        assert_eq!(spawns(&rig.advance(2)), 1);
    }

    #[test]
    fn a_failed_spawn_counts_as_an_exit_and_is_retried() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.core.on(Input::Timer, rig.now);
        let generation = rig.process("a").generation;
        let actions = rig.on(Input::SpawnFailed {
            service: 0,
            generation,
            message: "cannot start x: No such file".into(),
        });
        assert_eq!(
            events(&actions, event_kind::EXITED),
            ["cannot start x: No such file"]
        );
        assert!(matches!(rig.phase("a"), Phase::Backoff { .. }));
    }

    #[test]
    fn a_hang_fault_sends_sigstop_then_sigcont_at_its_end() {
        let mut rig = Rig::new(&[("a", "heartbeat_timeout_ms = 5000")]);
        rig.up();
        let pid = rig.process("a").pid;
        let (ok, _, actions) = rig.control(ControlCommand::Hang {
            service: 0,
            duration_ms: 300,
        });
        assert!(ok);
        assert_eq!(signals(&actions), [(Target::Group(pid), Signal::SIGSTOP)]);
        assert_eq!(signals(&rig.advance(299)), []);
        assert_eq!(
            signals(&rig.advance(2)),
            [(Target::Group(pid), Signal::SIGCONT)]
        );
    }

    #[test]
    fn readiness_clears_the_drivers_dead_man_latch_and_is_announced_in_the_latch() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.on(Input::Timer);
        rig.advance(10);
        let ready_at = rig.now;
        rig.beat("a");
        let latch = rig.advance(1);
        assert!(
            latch.iter().any(|a| matches!(a, Action::Latch { latched: false, cleared_at_ns, .. } if *cleared_at_ns == ready_at)),
            "{latch:?}"
        );
    }

    #[test]
    fn the_next_deadline_is_the_earliest_due_time() {
        let mut rig = Rig::new(&[("a", "")]);
        rig.up();
        rig.advance(600);
        rig.beat("a");
        // Heartbeat due in 1000 ms, status in at most 500 ms.
        let next = rig.core.next_deadline_ns();
        assert!(
            next > rig.now && next <= rig.now + STATUS_PERIOD_NS,
            "{next} {}",
            rig.now
        );
        rig.exit("a", Some(1), None);
        assert_eq!(
            rig.core.next_deadline_ns(),
            rig.now + ms(100),
            "the backoff"
        );
    }

    fn standby_spawns(actions: &[Action]) -> usize {
        actions
            .iter()
            .filter(|a| matches!(a, Action::Spawn { standby: true, .. }))
            .count()
    }

    /// One service with a standby, up, its standby ready; returns the standby's pid.
    fn with_ready_standby() -> (Rig, u32) {
        let mut rig = Rig::new(&[("a", "standby = true")]);
        rig.up();
        let standby = rig.standby("a").expect("a standby once the service runs");
        assert!(!standby.ready);
        let actions = rig.beat_standby("a", true);
        assert!(rig.standby("a").expect("standby").ready);
        assert_eq!(
            events(&actions, event_kind::INFO),
            [format!(
                "standby ready (pid {}): a crash promotes it",
                standby.process.pid
            )]
        );
        (rig, standby.process.pid)
    }

    #[test]
    fn a_crash_promotes_the_ready_standby_at_once_and_a_new_standby_follows() {
        let (mut rig, standby) = with_ready_standby();
        let generation = rig.standby("a").expect("standby").process.generation;
        // Not even the cleanup of the dead process is waited for.
        rig.answer_cleanups = false;
        let actions = rig.exit("a", None, Some(9));
        assert_eq!(spawns(&actions), 0, "{actions:?}");
        assert!(signals(&actions).contains(&(
            Target::Process(standby),
            reckon_kit::standby::PROMOTE_SIGNAL
        )));
        assert_eq!(
            events(&actions, event_kind::RESTARTING),
            ["restart 1: the standby takes over at once"]
        );
        assert!(matches!(rig.phase("a"), Phase::Starting(p) if p.pid == standby));
        assert_eq!(rig.standby("a"), None);
        // Its last STANDBY beat, sent before the signal reached it, is not readiness.
        rig.advance(1);
        rig.on(Input::Heartbeat {
            pid: standby,
            generation,
            sent_ns: rig.now,
            standby: true,
        });
        assert!(matches!(rig.phase("a"), Phase::Starting(_)));
        rig.advance(2);
        let actions = rig.beat("a");
        assert_eq!(
            events(&actions, event_kind::READY),
            ["ready again; restart latency 3.0 ms"]
        );
        // The next standby waits for the cleanup, then comes.
        assert_eq!(standby_spawns(&actions), 0);
        rig.answer_cleanups = true;
        let actions = rig.advance(CLEANUP_WAIT_NS / ms(1) + 1);
        assert_eq!(standby_spawns(&actions), 1, "{actions:?}");
        assert_ne!(
            rig.standby("a").expect("a new standby").process.pid,
            standby
        );
    }

    #[test]
    fn a_crash_loop_still_backs_off_before_the_standby_takes_over() {
        let (mut rig, _) = with_ready_standby();
        rig.exit("a", None, Some(9));
        rig.advance(1);
        rig.beat("a");
        rig.advance(1);
        rig.beat_standby("a", true);
        let second = rig.standby("a").expect("a second standby").process.pid;
        // The second crash in a row, long before a stable run: the backoff doubled.
        let actions = rig.exit("a", Some(1), None);
        assert_eq!(
            events(&actions, event_kind::RESTARTING),
            ["restart 2 in 200 ms"]
        );
        let promoted = |actions: &[Action]| {
            signals(actions)
                .contains(&(Target::Process(second), reckon_kit::standby::PROMOTE_SIGNAL))
        };
        assert!(!promoted(&rig.advance(199)));
        let actions = rig.advance(2);
        assert!(promoted(&actions), "{actions:?}");
        assert_eq!(spawns(&actions), 0);
    }

    #[test]
    fn a_standby_that_dies_or_never_beats_is_replaced_later_and_never_promoted() {
        let (mut rig, standby) = with_ready_standby();
        let actions = rig.on(Input::Exited {
            pid: standby,
            code: Some(1),
            signal: None,
        });
        assert_eq!(
            events(&actions, event_kind::INFO),
            [format!(
                "the standby (pid {standby}) exited with code 1; another standby in 1 s"
            )]
        );
        assert!(matches!(rig.phase("a"), Phase::Running(_)));
        assert_eq!(standby_spawns(&rig.advance_beating(900, &["a"])), 0);
        assert_eq!(standby_spawns(&rig.advance_beating(200, &["a"])), 1);
        // This one never beats: killed at its ready timeout, the next one 2 s later.
        let silent = rig.standby("a").expect("standby").process.pid;
        let actions = rig.advance_beating(2000, &["a"]);
        assert!(signals(&actions).contains(&(Target::Group(silent), Signal::SIGKILL)));
        assert_eq!(
            events(&actions, event_kind::INFO),
            [format!(
                "the standby (pid {silent}) never became ready: killed; another standby in 2 s"
            )]
        );
        // A crash meanwhile restarts the service the usual way.
        let actions = rig.exit("a", None, Some(9));
        assert!(
            !signals(&actions)
                .iter()
                .any(|(_, s)| *s == reckon_kit::standby::PROMOTE_SIGNAL)
        );
        assert!(matches!(rig.phase("a"), Phase::Backoff { .. }));
        assert_eq!(spawns(&rig.advance(101)), 1);
        // The killed standby's exit is expected: no new complaint.
        let actions = rig.on(Input::Exited {
            pid: silent,
            code: None,
            signal: Some(9),
        });
        assert!(events(&actions, event_kind::INFO).is_empty(), "{actions:?}");
    }

    #[test]
    fn a_standby_beats_at_its_own_slower_period_and_is_killed_after_three_missed_beats() {
        let (mut rig, standby) = with_ready_standby();
        let killed = |actions: &[Action]| {
            signals(actions).contains(&(Target::Group(standby), Signal::SIGKILL))
        };
        let beat_ms = reckon_kit::standby::STANDBY_BEAT_PERIOD.as_millis() as u64;
        let silence_ms = standby_silence_ms(1000);
        assert!(silence_ms >= 3 * beat_ms && silence_ms >= 1000);
        // Beating at its own period for 5 s, the active one at 10 Hz: the standby stays.
        for _ in 0..5000 / beat_ms {
            assert!(!killed(&rig.advance_beating(beat_ms, &["a"])));
            rig.beat_standby("a", true);
        }
        // Silent: it is still there just before its silence allowance runs out (longer than
        // the service's heartbeat timeout of 1 s), and killed just after.
        assert!(!killed(&rig.advance_beating(silence_ms - 100, &["a"])));
        let actions = rig.advance_beating(200, &["a"]);
        assert!(killed(&actions), "{actions:?}");
        assert_eq!(
            events(&actions, event_kind::INFO),
            [format!(
                "the standby (pid {standby}) went silent: killed; another standby in 1 s"
            )]
        );
        assert!(matches!(rig.phase("a"), Phase::Running(_)));
    }

    #[test]
    fn a_standby_that_acts_as_active_without_a_promotion_is_killed_and_never_promoted() {
        let (mut rig, standby) = with_ready_standby();
        let active = rig.process("a").pid;
        let actions = rig.beat_standby("a", false);
        assert!(signals(&actions).contains(&(Target::Group(standby), Signal::SIGKILL)));
        assert_eq!(
            events(&actions, event_kind::INFO),
            [format!(
                "the standby (pid {standby}) acted as active without a promotion: killed; another standby in 1 s"
            )]
        );
        // The active process is untouched; a crash now is a cold restart.
        assert_eq!(rig.process("a").pid, active);
        let actions = rig.exit("a", None, Some(9));
        assert!(
            !signals(&actions)
                .iter()
                .any(|(_, s)| *s == reckon_kit::standby::PROMOTE_SIGNAL)
        );
    }

    #[test]
    fn stop_restart_and_shutdown_retire_the_standby() {
        let (mut rig, standby) = with_ready_standby();
        let (ok, _, actions) = rig.control(ControlCommand::Stop { service: 0 });
        assert!(ok);
        assert!(signals(&actions).contains(&(Target::Group(standby), Signal::SIGTERM)));
        let actions = rig.on(Input::Exited {
            pid: standby,
            code: None,
            signal: Some(15),
        });
        assert!(events(&actions, event_kind::INFO).is_empty(), "{actions:?}");
        rig.exit("a", Some(0), None);
        assert_eq!(rig.standby("a"), None);

        // An operator's restart starts a new process, not the standby.
        let (mut rig, standby) = with_ready_standby();
        let (_, _, actions) = rig.control(ControlCommand::Start {
            service: 0,
            restart: true,
        });
        assert!(signals(&actions).contains(&(Target::Group(standby), Signal::SIGTERM)));
        let actions = rig.exit("a", Some(0), None);
        assert_eq!(spawns(&actions), 1, "{actions:?}");

        // A shutdown waits for the standby too; one that ignores SIGTERM is killed.
        let (mut rig, standby) = with_ready_standby();
        let actions = rig.on(Input::Terminate);
        assert!(signals(&actions).contains(&(Target::Group(standby), Signal::SIGTERM)));
        rig.exit("a", Some(0), None);
        let actions = rig.advance(600);
        assert!(!actions.contains(&Action::Exit));
        assert!(signals(&actions).contains(&(Target::Group(standby), Signal::SIGKILL)));
        let actions = rig.on(Input::Exited {
            pid: standby,
            code: None,
            signal: Some(9),
        });
        assert!(actions.contains(&Action::Exit), "{actions:?}");
    }
}
