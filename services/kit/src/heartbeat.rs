//! The heartbeat every service publishes, which the daemon uses for readiness and hangs.

use crate::{IpcNode, TopicPublisher};
use reckon_ipc_types::{FixedText, Heartbeat, registry};
use std::time::Duration;

/// How often a service beats.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

/// The environment variable in which the daemon hands a service its spawn generation.
pub const GENERATION_ENV: &str = "RECKON_GENERATION";

/// This process's spawn generation (0 without one: started by hand, not by the daemon).
pub fn spawn_generation() -> u32 {
    std::env::var(GENERATION_ENV)
        .ok()
        .and_then(|text| text.parse().ok())
        .unwrap_or(0)
}

/// Publishes this process's heartbeat on `reckon/heartbeat`.
#[derive(Debug)]
pub struct HeartbeatPublisher {
    publisher: TopicPublisher<Heartbeat>,
    template: Heartbeat,
    /// A warm standby not promoted yet ([`crate::standby`]).
    standby: bool,
}

impl HeartbeatPublisher {
    /// A heartbeat for `service_name`.
    pub fn new(node: &IpcNode, service_name: &str) -> anyhow::Result<Self> {
        let publisher = TopicPublisher::new(node, registry::HEARTBEAT)?;
        let template = Heartbeat {
            pid: std::process::id(),
            generation: spawn_generation(),
            service: FixedText::new(service_name),
            ..Heartbeat::default()
        };
        let standby = crate::standby::is_standby();
        let mut heartbeat = Self {
            publisher,
            template,
            standby,
        };
        // The first beat at once: the daemon takes it as "ready" and times restarts by it. A
        // standby's first beat comes from `standby::hold`, once every port is open.
        if !standby {
            heartbeat.beat(reckon_ipc_types::heartbeat_state::STARTING)?;
        }
        Ok(heartbeat)
    }

    /// True while this process is a standby waiting to be promoted.
    pub fn is_standby(&self) -> bool {
        self.standby
    }

    /// Ends the standby: the first beat as the active process, at once.
    pub(crate) fn promote(&mut self) -> anyhow::Result<()> {
        self.standby = false;
        self.beat(reckon_ipc_types::heartbeat_state::STARTING)
    }

    /// Beats in `state`, logging (not returning) a failure: a lost beat is the daemon's to
    /// notice, not a reason for the service to stop.
    pub fn beat_or_warn(&mut self, state: u8) {
        if let Err(error) = self.beat(state) {
            tracing::warn!("heartbeat: {error:#}");
        }
    }

    /// Publishes one beat in `state` (see `heartbeat_state`).
    pub fn beat(&mut self, state: u8) -> anyhow::Result<()> {
        let sample = Heartbeat {
            state,
            ..self.template
        };
        self.publisher.publish(sample, crate::monotonic_ns())?;
        Ok(())
    }
}
