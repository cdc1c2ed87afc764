//! The topic registry: one table naming every topic. Tools and the logger walk it, so a new
//! topic needs no change anywhere else.

use crate::layout::{Fnv1a, Layout, fingerprint_type};
use crate::samples::*;

/// A sample type: a wire struct that starts with a [`SampleHeader`].
pub trait Sample:
    Layout
    + iceoryx2::prelude::ZeroCopySend
    + Copy
    + Default
    + core::fmt::Debug
    + serde::Serialize
    + serde::de::DeserializeOwned
    + PartialEq
    + Send
    + 'static
{
    /// The common header.
    fn header(&self) -> &SampleHeader;
    /// The common header, to stamp it.
    fn header_mut(&mut self) -> &mut SampleHeader;
}

macro_rules! samples_with_header {
    ($($ty:ty),* $(,)?) => {
        $(impl Sample for $ty {
            fn header(&self) -> &SampleHeader { &self.header }
            fn header_mut(&mut self) -> &mut SampleHeader { &mut self.header }
        })*
    };
}
samples_with_header!(
    Create2Sensors,
    WheelSpeedCommand,
    Compass,
    Pose,
    HeadingSetpoint,
    SimTruth,
    Heartbeat,
    DaemonStatus,
    DaemonEvent,
    SimFault,
    SafeStop,
    ControlRequest,
    ControlResponse,
);

/// Which payload type a topic carries; [`visit`] turns it back into the type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PayloadKind {
    /// [`Create2Sensors`]
    Create2Sensors,
    /// [`WheelSpeedCommand`]
    WheelSpeedCommand,
    /// [`Compass`]
    Compass,
    /// [`Pose`]
    Pose,
    /// [`HeadingSetpoint`]
    HeadingSetpoint,
    /// [`SimTruth`]
    SimTruth,
    /// [`Heartbeat`]
    Heartbeat,
    /// [`DaemonStatus`]
    DaemonStatus,
    /// [`DaemonEvent`]
    DaemonEvent,
    /// [`SimFault`]
    SimFault,
    /// [`SafeStop`]
    SafeStop,
}

/// One topic: an iceoryx2 publish-subscribe service plus an event service of the same name.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Topic {
    /// Service name, e.g. `create2/sensors`.
    pub name: &'static str,
    /// Payload type.
    pub kind: PayloadKind,
    /// Nominal rate [Hz]; 0 for topics published on demand.
    pub rate_hz: f64,
    /// Samples a late subscriber can still get (at least 5 s of the topic, for the logger).
    pub history_depth: usize,
    /// Publishers the service allows at once (several for shared topics).
    pub max_publishers: usize,
    /// Who publishes it.
    pub publisher: &'static str,
    /// What it is, for `reckon list`.
    pub description: &'static str,
}

/// Create 2 sensor frames from the serial driver.
pub const CREATE2_SENSORS: &Topic = &Topic {
    name: "create2/sensors",
    kind: PayloadKind::Create2Sensors,
    rate_hz: 66.7,
    history_depth: 400,
    max_publishers: 2,
    publisher: "serial-driver",
    description: "Create 2 sensor frames (encoders, bumps, battery, link state)",
};
/// Wheel speed commands to the serial driver.
pub const WHEEL_SPEEDS: &Topic = &Topic {
    name: "control/wheel_speeds",
    kind: PayloadKind::WheelSpeedCommand,
    rate_hz: 66.7,
    history_depth: 400,
    max_publishers: 4,
    publisher: "heading-controller",
    description: "wheel speed commands (left/right mm/s, valid-until)",
};
/// Compass samples from the compass driver.
pub const COMPASS_HEADING: &Topic = &Topic {
    name: "compass/heading",
    kind: PayloadKind::Compass,
    rate_hz: 75.0,
    history_depth: 400,
    max_publishers: 2,
    publisher: "compass-driver",
    description: "HMC5883L field and heading (ENU yaw, validity, variance)",
};
/// Corrected dead reckoning from the encoders alone.
pub const DEAD_RECKONING: &Topic = &Topic {
    name: "odometry/dead_reckoning",
    kind: PayloadKind::Pose,
    rate_hz: 66.7,
    history_depth: 400,
    max_publishers: 2,
    publisher: "odometry",
    description: "pose by corrected dead reckoning (encoders only)",
};
/// The EKF's pose: encoders fused with the compass.
pub const FUSED_POSE: &Topic = &Topic {
    name: "odometry/fused",
    kind: PayloadKind::Pose,
    rate_hz: 66.7,
    history_depth: 400,
    max_publishers: 2,
    publisher: "odometry",
    description: "pose by the EKF (encoders + compass), with covariance",
};
/// Heading setpoints for the controller.
pub const SETPOINT: &Topic = &Topic {
    name: "control/setpoint",
    kind: PayloadKind::HeadingSetpoint,
    rate_hz: 0.0,
    // Tools send setpoints at 10 Hz: 6 s of them for a logger that restarts.
    history_depth: 64,
    max_publishers: 4,
    publisher: "reckon drive/turn",
    description: "heading setpoints (hold, turn in place, stop)",
};
/// Ground truth of the simulator.
pub const SIM_TRUTH: &Topic = &Topic {
    name: "sim/truth",
    kind: PayloadKind::SimTruth,
    rate_hz: 66.7,
    history_depth: 400,
    max_publishers: 2,
    publisher: "simulator",
    description: "the simulated robot's true pose and wheel travel",
};
/// Faults for the simulator to inject.
pub const SIM_FAULTS: &Topic = &Topic {
    name: "sim/faults",
    kind: PayloadKind::SimFault,
    rate_hz: 0.0,
    history_depth: 0,
    max_publishers: 4,
    publisher: "reckon fault",
    description: "fault injections for the simulator (link, encoders, compass)",
};
/// Heartbeats of every service.
pub const HEARTBEAT: &Topic = &Topic {
    name: "reckon/heartbeat",
    kind: PayloadKind::Heartbeat,
    rate_hz: 10.0,
    history_depth: 50,
    max_publishers: 16,
    publisher: "every service",
    description: "service heartbeats (10 Hz each)",
};
/// The daemon's status table.
pub const DAEMON_STATUS: &Topic = &Topic {
    name: "daemon/status",
    kind: PayloadKind::DaemonStatus,
    rate_hz: 2.0,
    history_depth: 10,
    max_publishers: 1,
    publisher: "reckond",
    description: "a row per supervised service (state, pid, restarts, latency)",
};
/// Every transition and notable event.
pub const DAEMON_EVENTS: &Topic = &Topic {
    name: "daemon/events",
    kind: PayloadKind::DaemonEvent,
    rate_hz: 0.0,
    history_depth: 64,
    max_publishers: 8,
    publisher: "reckond, reckon-sim (faults applied)",
    description: "supervision transitions, fault injections, data loss",
};

/// The safe-stop latch at the motors: the daemon is its only publisher.
pub const SAFE_STOP: &Topic = &Topic {
    name: "daemon/safe_stop",
    kind: PayloadKind::SafeStop,
    rate_hz: 2.0,
    history_depth: 10,
    max_publishers: 1,
    publisher: "reckond",
    description: "the safe-stop latch at the motors (latched, cause); one publisher, the daemon",
};

/// Every topic of the stack.
pub const TOPICS: &[&Topic] = &[
    CREATE2_SENSORS,
    WHEEL_SPEEDS,
    COMPASS_HEADING,
    DEAD_RECKONING,
    FUSED_POSE,
    SETPOINT,
    SIM_TRUTH,
    SIM_FAULTS,
    HEARTBEAT,
    DAEMON_STATUS,
    DAEMON_EVENTS,
    SAFE_STOP,
];

/// The request-response service of the daemon's control API.
pub const DAEMON_CONTROL_SERVICE: &str = "daemon/control";

/// Finds a topic by name (with or without a leading `/`).
pub fn find(name: &str) -> Option<&'static Topic> {
    let name = name.strip_prefix('/').unwrap_or(name);
    TOPICS.iter().copied().find(|topic| topic.name == name)
}

/// Code that works on any topic, for the payload type it carries.
pub trait TopicVisitor {
    /// What the visit returns.
    type Output;
    /// Called with `T` = the topic's payload type.
    fn visit<T: Sample>(self, topic: &'static Topic) -> Self::Output;
}

/// Calls `visitor` with the payload type of `topic`.
pub fn visit<V: TopicVisitor>(topic: &'static Topic, visitor: V) -> V::Output {
    match topic.kind {
        PayloadKind::Create2Sensors => visitor.visit::<Create2Sensors>(topic),
        PayloadKind::WheelSpeedCommand => visitor.visit::<WheelSpeedCommand>(topic),
        PayloadKind::Compass => visitor.visit::<Compass>(topic),
        PayloadKind::Pose => visitor.visit::<Pose>(topic),
        PayloadKind::HeadingSetpoint => visitor.visit::<HeadingSetpoint>(topic),
        PayloadKind::SimTruth => visitor.visit::<SimTruth>(topic),
        PayloadKind::Heartbeat => visitor.visit::<Heartbeat>(topic),
        PayloadKind::DaemonStatus => visitor.visit::<DaemonStatus>(topic),
        PayloadKind::DaemonEvent => visitor.visit::<DaemonEvent>(topic),
        PayloadKind::SimFault => visitor.visit::<SimFault>(topic),
        PayloadKind::SafeStop => visitor.visit::<SafeStop>(topic),
    }
}

/// Hash over every wire type's name, size, alignment and field offsets. Two binaries with
/// different fingerprints must not talk.
pub fn layout_fingerprint() -> u64 {
    let mut hash = Fnv1a::default();
    fingerprint_type::<SampleHeader>(&mut hash);
    fingerprint_type::<Create2Sensors>(&mut hash);
    fingerprint_type::<WheelSpeedCommand>(&mut hash);
    fingerprint_type::<Compass>(&mut hash);
    fingerprint_type::<Pose>(&mut hash);
    fingerprint_type::<HeadingSetpoint>(&mut hash);
    fingerprint_type::<SimTruth>(&mut hash);
    fingerprint_type::<Heartbeat>(&mut hash);
    fingerprint_type::<ServiceStatusRow>(&mut hash);
    fingerprint_type::<DaemonStatus>(&mut hash);
    fingerprint_type::<DaemonEvent>(&mut hash);
    fingerprint_type::<SimFault>(&mut hash);
    fingerprint_type::<ControlRequest>(&mut hash);
    fingerprint_type::<ControlResponse>(&mut hash);
    for topic in TOPICS {
        hash.write(topic.name.as_bytes());
    }
    hash.finish()
}
