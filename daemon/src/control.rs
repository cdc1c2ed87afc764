//! The daemon's control API: an iceoryx2 request-response service `daemon/control`, with an
//! event service of the same name that wakes the daemon on a request and `daemon/control_reply`
//! that wakes the client on the answer. Nothing polls.

use anyhow::{Context, anyhow, bail};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, request_response};
use reckon_ipc_types::registry::DAEMON_CONTROL_SERVICE;
use reckon_ipc_types::{ControlRequest, ControlResponse, FixedText};
use reckon_kit::{Ipc, IpcNode};
use std::time::{Duration, Instant};

/// Longest hang a fault injection may ask for [ms] (10 min).
pub const MAX_HANG_MS: u32 = 600_000;

/// What a control request asks, checked against the services and the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlCommand {
    /// How many services there are.
    Status,
    /// Stop everything and exit.
    Shutdown,
    /// Start (or restart) service `service` (an index into the daemon's list).
    Start { service: usize, restart: bool },
    /// Stop it.
    Stop { service: usize },
    /// Fault injection: send it `signal`.
    Kill {
        service: usize,
        signal: nix::sys::signal::Signal,
    },
    /// Fault injection: SIGSTOP it for `duration_ms`.
    Hang { service: usize, duration_ms: u32 },
}

/// Why a control request is refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ControlRefusal {
    /// No service of that name.
    UnknownService { name: String, known: Vec<String> },
    /// A kill or hang under a configuration without `allow_fault_injection`.
    FaultInjectionOff { service: usize },
    /// A hang outside 1..=[`MAX_HANG_MS`].
    HangDuration(u32),
    /// A signal number Linux does not have.
    UnknownSignal(i32),
    /// An operation code that is not one of [`reckon_ipc_types::control_operation`].
    UnknownOperation(u8),
}

impl ControlRefusal {
    /// The one-line answer; `config` names the configuration for a refused fault injection.
    pub fn message(&self, config: &std::path::Path) -> String {
        match self {
            Self::UnknownService { name, known } => {
                format!("unknown service {name:?}; known: {}", known.join(", "))
            }
            Self::FaultInjectionOff { .. } => format!(
                "fault injection is off in {}: set allow_fault_injection = true to kill or hang services (stop, start and restart work)",
                config.display()
            ),
            Self::HangDuration(ms) => format!("a hang lasts 1 to {MAX_HANG_MS} ms, not {ms}"),
            Self::UnknownSignal(signal) => format!("unknown signal {signal}"),
            Self::UnknownOperation(op) => format!("unknown operation {op}"),
        }
    }
}

/// Decodes `request` for a daemon running `services` (by name): pure, total (every byte
/// pattern gives a command or a refusal).
pub fn decode_request(
    request: &ControlRequest,
    services: &[&str],
    allow_fault_injection: bool,
) -> Result<ControlCommand, ControlRefusal> {
    use reckon_ipc_types::control_operation as op;
    match request.operation {
        op::STATUS => return Ok(ControlCommand::Status),
        op::SHUTDOWN => return Ok(ControlCommand::Shutdown),
        op::START | op::RESTART | op::STOP | op::KILL | op::HANG => {}
        other => {
            // An unknown service is named first, as before the operation was checked.
            let name = request.service.as_str();
            if !services.contains(&name) {
                return Err(unknown(name, services));
            }
            return Err(ControlRefusal::UnknownOperation(other));
        }
    }
    let name = request.service.as_str();
    let Some(service) = services.iter().position(|s| *s == name) else {
        return Err(unknown(name, services));
    };
    match request.operation {
        op::START => Ok(ControlCommand::Start {
            service,
            restart: false,
        }),
        op::RESTART => Ok(ControlCommand::Start {
            service,
            restart: true,
        }),
        op::STOP => Ok(ControlCommand::Stop { service }),
        _ if !allow_fault_injection => Err(ControlRefusal::FaultInjectionOff { service }),
        op::HANG if !(1..=MAX_HANG_MS).contains(&request.duration_ms) => {
            Err(ControlRefusal::HangDuration(request.duration_ms))
        }
        op::HANG => Ok(ControlCommand::Hang {
            service,
            duration_ms: request.duration_ms,
        }),
        _ => nix::sys::signal::Signal::try_from(request.signal)
            .map(|signal| ControlCommand::Kill { service, signal })
            .map_err(|_| ControlRefusal::UnknownSignal(request.signal)),
    }
}

fn unknown(name: &str, services: &[&str]) -> ControlRefusal {
    ControlRefusal::UnknownService {
        name: name.to_string(),
        known: services.iter().map(|s| s.to_string()).collect(),
    }
}

/// The event that wakes a client when the daemon answered.
pub const REPLY_EVENT: &str = "daemon/control_reply";

type Factory = request_response::PortFactory<Ipc, ControlRequest, (), ControlResponse, ()>;

fn name(text: &str) -> anyhow::Result<ServiceName> {
    ServiceName::new(text).map_err(|e| anyhow!("service name {text:?}: {e:?}"))
}

fn rr_service(node: &IpcNode, create: bool) -> anyhow::Result<Factory> {
    let builder = node
        .node
        .service_builder(&name(DAEMON_CONTROL_SERVICE)?)
        .request_response::<ControlRequest, ControlResponse>()
        .max_clients(16)
        .max_servers(1)
        .max_nodes(48);
    if create {
        builder
            .open_or_create()
            .map_err(|e| anyhow!("control service: {e:?}"))
    } else {
        builder.open().map_err(|e| anyhow!("{e:?}"))
    }
}

fn event_service(
    node: &IpcNode,
    service: &str,
    create: bool,
) -> anyhow::Result<event::PortFactory<Ipc>> {
    let builder = node
        .node
        .service_builder(&name(service)?)
        .event()
        .max_notifiers(20)
        .max_listeners(20)
        .max_nodes(48);
    if create {
        builder
            .open_or_create()
            .map_err(|e| anyhow!("event {service}: {e:?}"))
    } else {
        builder.open().map_err(|e| anyhow!("{e:?}"))
    }
}

/// The daemon's side.
pub struct ControlServer {
    server: Server<Ipc, ControlRequest, (), ControlResponse, ()>,
    listener: Listener<Ipc>,
    reply: Notifier<Ipc>,
    _services: (Factory, event::PortFactory<Ipc>, event::PortFactory<Ipc>),
}

impl std::fmt::Debug for ControlServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ControlServer")
    }
}

impl ControlServer {
    /// Serves `daemon/control` on `node`.
    pub fn new(node: &IpcNode) -> anyhow::Result<Self> {
        let rr = rr_service(node, true)?;
        let requests = event_service(node, DAEMON_CONTROL_SERVICE, true)?;
        let replies = event_service(node, REPLY_EVENT, true)?;
        let server = rr
            .server_builder()
            .create()
            .map_err(|e| anyhow!("control server: {e:?}"))?;
        let listener = requests
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("control listener: {e:?}"))?;
        let reply = replies
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("control notifier: {e:?}"))?;
        Ok(Self {
            server,
            listener,
            reply,
            _services: (rr, requests, replies),
        })
    }

    /// The listener that wakes the daemon on a request.
    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Answers every queued request with `handle`.
    pub fn serve(
        &self,
        mut handle: impl FnMut(&ControlRequest) -> ControlResponse,
    ) -> anyhow::Result<usize> {
        let _ = self.listener.try_wait(|_| {});
        let mut served = 0;
        while let Some(request) = self
            .server
            .receive()
            .map_err(|e| anyhow!("control receive: {e:?}"))?
        {
            let mut response = handle(request.payload());
            response.header.sequence = request.payload().header.sequence;
            response.header.published_ns = reckon_kit::monotonic_ns();
            if let Err(error) = request.send_copy(response) {
                tracing::warn!("control reply lost: {error:?}");
            }
            served += 1;
        }
        if served > 0 {
            let _ = self.reply.notify();
        }
        Ok(served)
    }
}

/// A tool's side.
pub struct ControlClient {
    client: iceoryx2::port::client::Client<Ipc, ControlRequest, (), ControlResponse, ()>,
    notifier: Notifier<Ipc>,
    reply: Listener<Ipc>,
    prefix: String,
    _services: (Factory, event::PortFactory<Ipc>, event::PortFactory<Ipc>),
}

impl std::fmt::Debug for ControlClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ControlClient")
    }
}

impl ControlClient {
    /// Connects to the daemon of `node`'s prefix; fails clearly when none runs.
    pub fn connect(node: &IpcNode) -> anyhow::Result<Self> {
        let prefix = node.prefix.as_str().to_string();
        let no_daemon =
            || format!("no daemon is running under prefix {prefix:?} (start one with `reckon up`)");
        let rr = rr_service(node, false).with_context(no_daemon)?;
        let requests =
            event_service(node, DAEMON_CONTROL_SERVICE, false).with_context(no_daemon)?;
        let replies = event_service(node, REPLY_EVENT, false).with_context(no_daemon)?;
        let client = rr
            .client_builder()
            .create()
            .map_err(|e| anyhow!("control client: {e:?}"))?;
        let notifier = requests
            .notifier_builder()
            .create()
            .map_err(|e| anyhow!("{e:?}"))?;
        let reply = replies
            .listener_builder()
            .create()
            .map_err(|e| anyhow!("{e:?}"))?;
        Ok(Self {
            client,
            notifier,
            reply,
            prefix,
            _services: (rr, requests, replies),
        })
    }

    /// Sends `operation` for `service` and waits up to `timeout` for the answer.
    pub fn call(
        &self,
        operation: u8,
        service: &str,
        signal: i32,
        duration_ms: u32,
        timeout: Duration,
    ) -> anyhow::Result<ControlResponse> {
        let request = ControlRequest {
            operation,
            service: FixedText::new(service),
            signal,
            duration_ms,
            header: reckon_ipc_types::SampleHeader {
                sequence: 1,
                acquired_ns: reckon_kit::monotonic_ns(),
                published_ns: reckon_kit::monotonic_ns(),
            },
            ..ControlRequest::default()
        };
        let pending = self
            .client
            .send_copy(request)
            .map_err(|e| anyhow!("sending the request: {e:?}"))?;
        self.notifier
            .notify()
            .map_err(|e| anyhow!("waking the daemon: {e:?}"))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(response) = pending.receive().map_err(|e| anyhow!("{e:?}"))? {
                return Ok(*response.payload());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                bail!(
                    "the daemon under prefix {:?} did not answer within {:.1} s",
                    self.prefix,
                    timeout.as_secs_f64()
                );
            }
            let _ = self
                .reply
                .timed_wait(|_| {}, left.min(Duration::from_millis(100)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::control_operation as op;

    fn request(operation: u8, service: &str, signal: i32, duration_ms: u32) -> ControlRequest {
        ControlRequest {
            operation,
            service: FixedText::new(service),
            signal,
            duration_ms,
            ..ControlRequest::default()
        }
    }

    #[test]
    fn requests_decode_to_commands_or_refusals() {
        let services = ["simulator", "odometry"];
        let decode = |r: &ControlRequest, allow| decode_request(r, &services, allow);
        assert_eq!(
            decode(&request(op::STATUS, "", 0, 0), false),
            Ok(ControlCommand::Status)
        );
        assert_eq!(
            decode(&request(op::RESTART, "odometry", 0, 0), false),
            Ok(ControlCommand::Start {
                service: 1,
                restart: true
            })
        );
        assert!(matches!(
            decode(&request(op::STOP, "ghost", 0, 0), true),
            Err(ControlRefusal::UnknownService { .. })
        ));
        // Fault injection only where the configuration allows it.
        assert_eq!(
            decode(&request(op::KILL, "odometry", 9, 0), false),
            Err(ControlRefusal::FaultInjectionOff { service: 1 })
        );
        assert_eq!(
            decode(&request(op::KILL, "odometry", 9, 0), true),
            Ok(ControlCommand::Kill {
                service: 1,
                signal: nix::sys::signal::Signal::SIGKILL
            })
        );
        assert_eq!(
            decode(&request(op::KILL, "odometry", 12345, 0), true),
            Err(ControlRefusal::UnknownSignal(12345))
        );
        assert_eq!(
            decode(&request(op::HANG, "odometry", 0, u32::MAX), true),
            Err(ControlRefusal::HangDuration(u32::MAX))
        );
        assert_eq!(
            decode(&request(200, "odometry", 0, 0), true),
            Err(ControlRefusal::UnknownOperation(200))
        );
    }
}
