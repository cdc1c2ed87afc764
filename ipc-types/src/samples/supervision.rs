//! The daemon and its services: heartbeats, status, events, the safe-stop latch, control.

use super::{MessageText, SampleHeader, ServiceNameText};
use crate::layout::wire_struct;
use crate::wire_enum::wire_enum;
use iceoryx2::prelude::ZeroCopySend;

wire_enum! {
    /// Values of [`Heartbeat::state`].
    pub mod heartbeat_state as HeartbeatState {
        /// Started, inputs not seen yet.
        STARTING(Starting) = 0, "starting";
        /// Working.
        RUNNING(Running) = 1, "running";
        /// Working, but an input or the hardware is missing (e.g. the serial link is lost).
        DEGRADED(Degraded) = 2, "degraded";
        /// Shutting down.
        STOPPING(Stopping) = 3, "stopping";
        /// A warm standby: started, its ports open, waiting to be promoted (`RECKON_STANDBY`).
        STANDBY(Standby) = 4, "standby";
    }
}

wire_struct! {
    /// A service's sign of life, published at 10 Hz on one topic shared by all services.
    #[type_name("reckon.Heartbeat")]
    #[schema("reckon_msgs/msg/Heartbeat")]
    pub struct Heartbeat {
        /// Common header.
        pub header: SampleHeader,
        /// Process id of the service.
        pub pid: u32,
        /// The spawn generation the daemon gave this process (`RECKON_GENERATION`; 0 when
        /// started by hand): the daemon takes a beat only from the process it spawned last, so
        /// a beat from another process with a reused or forged pid keeps no hung service alive.
        pub generation: u32,
        /// See [`heartbeat_state`].
        pub state: u8,
        /// Zero.
        pub reserved: [u8; 7],
        /// Name of the service.
        pub service: ServiceNameText,
    }
}

wire_enum! {
    /// Values of [`ServiceStatusRow::state`].
    pub mod service_state as ServiceState {
        /// Not started (yet, or by request).
        STOPPED(Stopped) = 0, "stopped";
        /// Spawned, waiting for its first heartbeat or sample.
        STARTING(Starting) = 1, "starting";
        /// Ready and alive.
        RUNNING(Running) = 2, "running";
        /// Dead, waiting out its backoff before the restart.
        BACKOFF(Backoff) = 3, "backoff";
        /// Being stopped.
        STOPPING(Stopping) = 4, "stopping";
        /// Gave up after too many restarts.
        FAILED(Failed) = 5, "failed";
        /// Ended and not restarted (policy `never`, or `on-failure` after a clean exit).
        EXITED(Exited) = 6, "exited";
    }
}

wire_struct! {
    /// One service's row in [`DaemonStatus`].
    #[type_name("reckon.ServiceStatusRow")]
    #[schema("reckon_msgs/msg/ServiceStatusRow")]
    pub struct ServiceStatusRow {
        /// Name of the service.
        pub name: ServiceNameText,
        /// Time since the current process started [ms]; 0 when not running.
        pub uptime_ms: u64,
        /// Crash detected → first heartbeat or sample of the replacement, last restart [µs].
        pub last_restart_latency_us: u64,
        /// Process id; 0 when not running.
        pub pid: u32,
        /// Restarts since the daemon started.
        pub restarts: u32,
        /// Exit code of the last exit; −1 when it was a signal or none yet.
        pub last_exit_code: i32,
        /// Signal that ended the last process; 0 when none.
        pub last_exit_signal: i32,
        /// See [`service_state`].
        pub state: u8,
        /// The scheduling policy the process runs with, read back after the spawn (see
        /// [`sched_policy`]).
        pub sched_policy: u8,
        /// Its realtime priority (0 for the time-sharing policies).
        pub sched_priority: u8,
        /// Its nice value.
        pub nice: i8,
        /// Process id of its warm standby once that is ready; 0 when it has none.
        pub standby_pid: u32,
    }
}

wire_enum! {
    /// Values of [`ServiceStatusRow::sched_policy`].
    pub mod sched_policy as SchedPolicy {
        /// `SCHED_OTHER`, time-sharing (also: not running).
        OTHER(Other) = 0, "other";
        /// `SCHED_BATCH`.
        BATCH(Batch) = 1, "batch";
        /// `SCHED_IDLE`.
        IDLE(Idle) = 2, "idle";
        /// `SCHED_FIFO`, realtime.
        FIFO(Fifo) = 3, "fifo";
        /// `SCHED_RR`, realtime.
        RR(Rr) = 4, "rr";
    }
}

/// Most services one daemon supervises.
pub const MAX_SERVICES: usize = 16;

wire_struct! {
    /// The daemon's view of every service, at 2 Hz.
    #[type_name("reckon.DaemonStatus")]
    #[schema("reckon_msgs/msg/DaemonStatus")]
    pub struct DaemonStatus {
        /// Common header.
        pub header: SampleHeader,
        /// Rows in use at the front of `rows`.
        pub row_count: u32,
        /// Process id of the daemon.
        pub daemon_pid: u32,
        /// One row per service.
        pub rows: [ServiceStatusRow; MAX_SERVICES],
    }
}

impl DaemonStatus {
    /// The rows in use.
    pub fn rows(&self) -> &[ServiceStatusRow] {
        &self.rows[..(self.row_count as usize).min(MAX_SERVICES)]
    }
}

wire_enum! {
    /// Values of [`DaemonEvent::kind`].
    pub mod event_kind as EventKind {
        /// A service was spawned.
        SPAWNED(Spawned) = 0, "spawned";
        /// A service became ready.
        READY(Ready) = 1, "ready";
        /// A service's process ended.
        EXITED(Exited) = 2, "exited";
        /// A service stopped sending heartbeats and was killed.
        HUNG(Hung) = 3, "hung";
        /// A service is being restarted after its backoff.
        RESTARTING(Restarting) = 4, "restarting";
        /// A service exceeded its restart intensity.
        FAILED(Failed) = 5, "failed";
        /// The escalation of a failed service ran (e.g. safe stop).
        ESCALATED(Escalated) = 6, "escalated";
        /// A fault was injected by a tool.
        FAULT_INJECTED(FaultInjected) = 7, "fault-injected";
        /// An operator command (start, stop, restart, shutdown).
        COMMAND(Command) = 8, "command";
        /// Anything else worth a line in the log.
        INFO(Info) = 9, "info";
        /// Data was lost (e.g. a sequence gap the logger could not fill).
        DATA_LOSS(DataLoss) = 10, "data-loss";
    }
}

wire_enum! {
    /// Values of [`DaemonEvent::level`], as in foxglove_msgs/Log.
    pub mod log_level as LogLevel {
        /// Debug.
        DEBUG(Debug) = 1, "debug";
        /// Info.
        INFO(Info) = 2, "info";
        /// Warning.
        WARNING(Warning) = 3, "warning";
        /// Error.
        ERROR(Error) = 4, "error";
        /// Fatal.
        FATAL(Fatal) = 5, "fatal";
    }
}

wire_struct! {
    /// A transition or a notable event in the stack.
    #[type_name("reckon.DaemonEvent")]
    #[schema("reckon_msgs/msg/DaemonEvent")]
    pub struct DaemonEvent {
        /// Common header.
        pub header: SampleHeader,
        /// A figure that goes with the event (e.g. restart latency [µs], a duration [ms]).
        pub value: u64,
        /// Process id concerned; 0 when none.
        pub pid: u32,
        /// Exit code, signal number or similar; 0 when none.
        pub code: i32,
        /// See [`event_kind`].
        pub kind: u8,
        /// See [`log_level`].
        pub level: u8,
        /// Zero.
        pub reserved: [u8; 6],
        /// Service concerned; empty when none.
        pub service: ServiceNameText,
        /// What happened, for a person.
        pub message: MessageText,
    }
}

wire_struct! {
    /// The safe-stop latch at the motors (`daemon/safe_stop`): published by the daemon alone
    /// (the topic admits one publisher), latched when it escalates a failure to a safe stop,
    /// cleared when the failed service is started again. While latched the serial driver
    /// drives 0/0 and ignores every wheel command. The driver also latches by itself when its
    /// dead-man fires with no wheel-command publisher left (the controller is gone); that latch
    /// holds until `cleared_at_ns` passes the moment it was taken.
    #[type_name("reckon.SafeStop")]
    #[schema("reckon_msgs/msg/SafeStop")]
    pub struct SafeStop {
        /// Common header.
        pub header: SampleHeader,
        /// 1 while latched.
        pub latched: u8,
        /// Zero.
        pub reserved: [u8; 7],
        /// The service whose failure latched it; empty when not latched.
        pub cause: ServiceNameText,
        /// The daemon's latest clear (monotonic ns): when a service it started became ready
        /// or an operator asked to start one. Releases a dead-man latch taken before it.
        pub cleared_at_ns: u64,
    }
}

wire_enum! {
    /// Values of [`ControlRequest::operation`].
    pub mod control_operation as ControlOperation {
        /// Reply with the status only.
        STATUS(Status) = 0, "status";
        /// Start a stopped or failed service.
        START(Start) = 1, "start";
        /// Stop a service (it stays stopped).
        STOP(Stop) = 2, "stop";
        /// Stop and start a service.
        RESTART(Restart) = 3, "restart";
        /// Send a signal to a service's process (`signal`).
        KILL(Kill) = 4, "kill";
        /// SIGSTOP a service for `duration_ms`, then SIGCONT (unless the daemon restarted it).
        HANG(Hang) = 5, "hang";
        /// Stop every service and end the daemon.
        SHUTDOWN(Shutdown) = 6, "shutdown";
    }
}

wire_struct! {
    /// A request to the daemon's control API (request-response service `daemon/control`).
    #[type_name("reckon.ControlRequest")]
    #[schema("reckon_msgs/msg/ControlRequest")]
    pub struct ControlRequest {
        /// Common header.
        pub header: SampleHeader,
        /// Signal number for KILL.
        pub signal: i32,
        /// Duration for HANG [ms].
        pub duration_ms: u32,
        /// See [`control_operation`].
        pub operation: u8,
        /// Zero.
        pub reserved: [u8; 7],
        /// Service concerned; empty for STATUS and SHUTDOWN.
        pub service: ServiceNameText,
    }
}

wire_struct! {
    /// The daemon's answer to a [`ControlRequest`].
    #[type_name("reckon.ControlResponse")]
    #[schema("reckon_msgs/msg/ControlResponse")]
    pub struct ControlResponse {
        /// Common header.
        pub header: SampleHeader,
        /// 1 when the request was carried out.
        pub ok: u8,
        /// Zero.
        pub reserved: [u8; 7],
        /// What was done, or why not.
        pub message: MessageText,
    }
}
