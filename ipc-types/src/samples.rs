//! Every sample that crosses a process boundary.
//!
//! Rules (docs/design-notes.md, "Samples"): `#[repr(C)]`, `Copy`, `ZeroCopySend`, a stable `#[type_name]`, the
//! common [`SampleHeader`] first, units in field names, the ENU frame (x forward/east,
//! y left/north, yaw counter-clockwise from +x in radians). Every struct is laid out with
//! explicit `reserved` bytes so that it has no implicit padding: its bytes are then exactly
//! its little-endian CDR body, which the logger relies on. Enumerations travel as `u8`
//! with named constants (an out-of-range byte in shared memory can never be undefined
//! behaviour).

use crate::layout::wire_struct;
use crate::text::FixedText;
use iceoryx2::prelude::ZeroCopySend;

/// A service name as carried in samples (at most 32 bytes).
pub type ServiceNameText = FixedText<32>;
/// A human-readable message carried in events (at most 128 bytes).
pub type MessageText = FixedText<128>;

wire_struct! {
    /// The header every sample starts with.
    #[type_name("reckon.SampleHeader")]
    #[schema("reckon_msgs/msg/SampleHeader")]
    pub struct SampleHeader {
        /// Per-topic, per-publisher sequence number, starting at 1. A gap means loss.
        pub sequence: u64,
        /// When the data was acquired (CLOCK_MONOTONIC, ns).
        pub acquired_ns: u64,
        /// When the sample was published (CLOCK_MONOTONIC, ns).
        pub published_ns: u64,
    }
}

/// The state of the serial link to the Create 2, in [`Create2Sensors::link_state`].
pub mod link_state {
    /// The port is not open yet.
    pub const CONNECTING: u8 = 0;
    /// Frames arrive and decode.
    pub const UP: u8 = 1;
    /// The port is open but no good frame arrived within the link timeout.
    pub const SILENT: u8 = 2;
    /// The port vanished or failed (EIO, unplug); the driver is reopening it.
    pub const LOST: u8 = 3;

    /// A name for a link state byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            CONNECTING => "connecting",
            UP => "up",
            SILENT => "silent",
            LOST => "lost",
            _ => "unknown",
        }
    }
}

/// Open Interface modes, as reported in packet 35 and in [`Create2Sensors::oi_mode`].
pub mod oi_mode {
    /// Off: listens only for Start.
    pub const OFF: u8 = 0;
    /// Passive: sensors only, actuators ignored.
    pub const PASSIVE: u8 = 1;
    /// Safe: full control with the safety reflexes.
    pub const SAFE: u8 = 2;
    /// Full: no reflexes.
    pub const FULL: u8 = 3;

    /// A name for a mode byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            OFF => "off",
            PASSIVE => "passive",
            SAFE => "safe",
            FULL => "full",
            _ => "unknown",
        }
    }
}

wire_struct! {
    /// One decoded Create 2 sensor frame, published by the serial driver per good frame.
    #[type_name("reckon.Create2Sensors")]
    #[schema("reckon_msgs/msg/Create2Sensors")]
    pub struct Create2Sensors {
        /// Common header; `acquired_ns` is when the frame's last byte arrived.
        pub header: SampleHeader,
        /// Frames decoded with a good checksum since the driver started.
        pub good_frames: u64,
        /// Frames or bytes rejected (bad checksum, bad length, garbage) since the driver started.
        pub bad_frames: u64,
        /// Battery voltage (packet 22) [mV].
        pub battery_voltage_mv: u16,
        /// Battery current (packet 23), negative when discharging [mA].
        pub battery_current_ma: i16,
        /// Battery charge (packet 25) [mAh].
        pub battery_charge_mah: u16,
        /// Battery capacity (packet 26) [mAh].
        pub battery_capacity_mah: u16,
        /// Left encoder (packet 43): raw 16-bit counter that wraps.
        pub left_encoder_counts: u16,
        /// Right encoder (packet 44): raw 16-bit counter that wraps.
        pub right_encoder_counts: u16,
        /// Requested left wheel velocity (packet 42) [mm/s].
        pub requested_left_mm_s: i16,
        /// Requested right wheel velocity (packet 41) [mm/s].
        pub requested_right_mm_s: i16,
        /// Requested velocity of the last Drive command (packet 39) [mm/s].
        pub requested_velocity_mm_s: i16,
        /// Requested radius of the last Drive command (packet 40) [mm].
        pub requested_radius_mm: i16,
        /// Left wheel motor current (packet 54) [mA].
        pub left_motor_current_ma: i16,
        /// Right wheel motor current (packet 55) [mA].
        pub right_motor_current_ma: i16,
        /// Bumps and wheel drops (packet 7): bit0 bump R, bit1 bump L, bit2 drop R, bit3 drop L.
        pub bumps_wheel_drops: u8,
        /// Cliff sensors (packets 9-12): bit0 left, bit1 front left, bit2 front right, bit3 right.
        pub cliffs: u8,
        /// OI mode (packet 35), see [`oi_mode`].
        pub oi_mode: u8,
        /// Charging state (packet 21): 0 not charging .. 5 fault.
        pub charging_state: u8,
        /// Battery temperature (packet 24) [°C].
        pub battery_temperature_c: i8,
        /// Stasis (packet 58): 1 = making forward progress.
        pub stasis: u8,
        /// Light bumper bits (packet 45).
        pub light_bumper: u8,
        /// State of the serial link, see [`link_state`].
        pub link_state: u8,
        /// Wheel commands the serial driver ignored because the safe stop was latched (since
        /// it started).
        pub commands_ignored_latched: u32,
        /// 1 while the serial driver holds the safe-stop latch (drives 0/0).
        pub safe_stop_latched: u8,
        /// Zero.
        pub reserved: [u8; 3],
    }
}

impl Create2Sensors {
    /// Bit of [`Self::bumps_wheel_drops`]: right bumper.
    pub const BUMP_RIGHT: u8 = 1 << 0;
    /// Bit of [`Self::bumps_wheel_drops`]: left bumper.
    pub const BUMP_LEFT: u8 = 1 << 1;
    /// Bit of [`Self::bumps_wheel_drops`]: right wheel dropped.
    pub const DROP_RIGHT: u8 = 1 << 2;
    /// Bit of [`Self::bumps_wheel_drops`]: left wheel dropped.
    pub const DROP_LEFT: u8 = 1 << 3;

    /// True when either bumper is pressed.
    pub fn bumper_pressed(&self) -> bool {
        self.bumps_wheel_drops & (Self::BUMP_LEFT | Self::BUMP_RIGHT) != 0
    }

    /// True when either wheel has dropped.
    pub fn wheel_dropped(&self) -> bool {
        self.bumps_wheel_drops & (Self::DROP_LEFT | Self::DROP_RIGHT) != 0
    }
}

wire_struct! {
    /// Wheel speeds to drive, published by the heading controller (or a tool).
    #[type_name("reckon.WheelSpeedCommand")]
    #[schema("reckon_msgs/msg/WheelSpeedCommand")]
    pub struct WheelSpeedCommand {
        /// Common header.
        pub header: SampleHeader,
        /// The command is void after this time (CLOCK_MONOTONIC, ns); the serial driver's
        /// dead-man timer also stops the wheels when commands stop arriving.
        pub valid_until_ns: u64,
        /// Left wheel speed [mm/s], ±500.
        pub left_mm_s: i16,
        /// Right wheel speed [mm/s], ±500.
        pub right_mm_s: i16,
        /// Zero.
        pub reserved: [u8; 4],
    }
}

/// Bits of [`Compass::flags`].
pub mod compass_flags {
    /// An axis read −4096: ADC overflow.
    pub const OVERFLOW: u8 = 1 << 0;
    /// The field strength differs from the calibration's reference (disturbance).
    pub const FIELD_DISTURBED: u8 = 1 << 1;
    /// No calibration is applied.
    pub const UNCALIBRATED: u8 = 1 << 2;
    /// The I2C transaction failed; the values are stale.
    pub const BUS_ERROR: u8 = 1 << 3;
}

wire_struct! {
    /// One HMC5883L measurement and the heading derived from it.
    #[type_name("reckon.Compass")]
    #[schema("reckon_msgs/msg/Compass")]
    pub struct Compass {
        /// Common header.
        pub header: SampleHeader,
        /// Heading as ENU yaw: counter-clockwise from east [rad], in (−π, π].
        pub yaw_rad: f64,
        /// Compass heading: clockwise from true north, declination applied [deg], [0, 360).
        pub heading_deg: f32,
        /// Variance of `yaw_rad` [rad²].
        pub yaw_variance_rad2: f32,
        /// Calibrated field, sensor x axis [gauss].
        pub field_x_gauss: f32,
        /// Calibrated field, sensor y axis [gauss].
        pub field_y_gauss: f32,
        /// Calibrated field, sensor z axis [gauss].
        pub field_z_gauss: f32,
        /// Horizontal field strength divided by the calibration's reference (1.0 = as calibrated).
        pub field_norm_ratio: f32,
        /// Overflowed readings since the driver started.
        pub overflow_count: u32,
        /// Raw X register (counts).
        pub raw_x_counts: i16,
        /// Raw Y register (counts).
        pub raw_y_counts: i16,
        /// Raw Z register (counts).
        pub raw_z_counts: i16,
        /// Gain the raw counts were measured with [LSB/gauss].
        pub gain_lsb_per_gauss: u16,
        /// 1 when the heading can be used.
        pub valid: u8,
        /// See [`compass_flags`].
        pub flags: u8,
        /// Zero.
        pub reserved: [u8; 2],
    }
}

/// Values of [`Pose::estimator`].
pub mod estimator_kind {
    /// Corrected dead reckoning from the encoders alone.
    pub const DEAD_RECKONING: u8 = 0;
    /// EKF: encoders fused with the compass.
    pub const FUSED: u8 = 1;
}

/// Values of [`Pose::last_rejection_reason`].
pub mod rejection_reason {
    /// Nothing rejected yet.
    pub const NONE: u8 = 0;
    /// An increment beyond the physical bound (v_max·dt).
    pub const PHYSICAL_BOUND: u8 = 1;
    /// An increment inconsistent with the commanded wheel speeds.
    pub const COMMAND_MISMATCH: u8 = 2;
    /// A persistent counter jump, taken as the new baseline.
    pub const REBASELINED: u8 = 3;
    /// A compass sample with a disturbed field.
    pub const COMPASS_FIELD: u8 = 4;
    /// A compass sample outside the innovation gate.
    pub const COMPASS_GATE: u8 = 5;
    /// A compass sample flagged invalid by its driver.
    pub const COMPASS_INVALID: u8 = 6;

    /// A name for a reason byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            NONE => "none",
            PHYSICAL_BOUND => "physical-bound",
            COMMAND_MISMATCH => "command-mismatch",
            REBASELINED => "rebaselined",
            COMPASS_FIELD => "compass-field",
            COMPASS_GATE => "compass-gate",
            COMPASS_INVALID => "compass-invalid",
            _ => "unknown",
        }
    }
}

wire_struct! {
    /// A planar pose estimate in the odom frame (ENU), with covariance and diagnostics.
    #[type_name("reckon.Pose")]
    #[schema("reckon_msgs/msg/Pose")]
    pub struct Pose {
        /// Common header; `acquired_ns` is the acquisition time of the input it follows.
        pub header: SampleHeader,
        /// Position, x (forward at start) [m].
        pub x_m: f64,
        /// Position, y (left at start) [m].
        pub y_m: f64,
        /// Heading, counter-clockwise from +x [rad], in (−π, π].
        pub yaw_rad: f64,
        /// Forward speed [m/s].
        pub linear_speed_m_s: f64,
        /// Yaw rate [rad/s].
        pub yaw_rate_rad_s: f64,
        /// Covariance of (x, y, yaw), row-major [m², m·rad, rad²].
        pub covariance: [f64; 9],
        /// Distance travelled (sum of |ds|) [m].
        pub odometer_m: f64,
        /// Last compass innovation (measured − predicted yaw, wrapped) [rad].
        pub compass_innovation_rad: f64,
        /// Normalised innovation squared of the last compass update.
        pub compass_nis: f64,
        /// The wheel-diameter ratio E_d = D_R / D_L this estimate drives with (the fused pose: the
        /// EKF's online estimate; dead reckoning: the configured calibration).
        pub diameter_ratio: f64,
        /// Its variance (0 for dead reckoning: fixed).
        pub diameter_ratio_variance: f64,
        /// The effective-wheelbase scale E_b = b_actual / b_nominal this estimate drives with.
        pub wheelbase_scale: f64,
        /// Its variance (0 for dead reckoning: fixed).
        pub wheelbase_scale_variance: f64,
        /// Encoder readings rejected, all reasons.
        pub glitches_rejected: u32,
        /// Of those, beyond the physical bound.
        pub bound_rejections: u32,
        /// Of those, inconsistent with the commanded speeds.
        pub command_rejections: u32,
        /// Persistent counter jumps taken as a new baseline.
        pub rebaselines: u32,
        /// Compass samples fused.
        pub compass_accepted: u32,
        /// Compass samples rejected (field check, gate or invalid).
        pub compass_rejected: u32,
        /// Heading resets after a lock-out of the compass gate.
        pub compass_resets: u32,
        /// See [`rejection_reason`].
        pub last_rejection_reason: u8,
        /// 1 when the estimate can be used.
        pub valid: u8,
        /// See [`estimator_kind`].
        pub estimator: u8,
        /// Zero.
        pub reserved: u8,
    }
}

/// Values of [`HeadingSetpoint::mode`].
pub mod setpoint_mode {
    /// Stop the robot.
    pub const STOP: u8 = 0;
    /// Hold `yaw_rad` while driving at `speed_mm_s`.
    pub const HOLD_HEADING: u8 = 1;
    /// Turn in place until the heading is `yaw_rad`, then stop.
    pub const TURN_IN_PLACE: u8 = 2;
    /// Spin in place with each wheel at `speed_mm_s` (positive = counter-clockwise) until the
    /// deadline, ignoring the heading (e.g. to calibrate the compass).
    pub const SPIN: u8 = 3;

    /// A name for a mode byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            STOP => "stop",
            HOLD_HEADING => "hold-heading",
            TURN_IN_PLACE => "turn-in-place",
            SPIN => "spin",
            _ => "unknown",
        }
    }
}

wire_struct! {
    /// What the heading controller should do.
    #[type_name("reckon.HeadingSetpoint")]
    #[schema("reckon_msgs/msg/HeadingSetpoint")]
    pub struct HeadingSetpoint {
        /// Common header.
        pub header: SampleHeader,
        /// Heading to hold or turn to: ENU yaw [rad].
        pub yaw_rad: f64,
        /// Forward speed while holding [mm/s].
        pub speed_mm_s: f64,
        /// The setpoint expires at this time (CLOCK_MONOTONIC, ns); 0 = never.
        pub deadline_ns: u64,
        /// See [`setpoint_mode`].
        pub mode: u8,
        /// Zero.
        pub reserved: [u8; 7],
    }
}

wire_struct! {
    /// The simulator's ground truth.
    #[type_name("reckon.SimTruth")]
    #[schema("reckon_msgs/msg/SimTruth")]
    pub struct SimTruth {
        /// Common header.
        pub header: SampleHeader,
        /// True position x [m].
        pub x_m: f64,
        /// True position y [m].
        pub y_m: f64,
        /// True heading, counter-clockwise from +x [rad].
        pub yaw_rad: f64,
        /// True speed of the left wheel over the ground [mm/s].
        pub left_speed_mm_s: f64,
        /// True speed of the right wheel over the ground [mm/s].
        pub right_speed_mm_s: f64,
        /// Signed distance the left wheel rolled over the ground [mm].
        pub left_travel_mm: f64,
        /// Signed distance the right wheel rolled over the ground [mm].
        pub right_travel_mm: f64,
        /// Distance the robot's centre travelled (sum of |ds|) [mm].
        pub odometer_mm: f64,
        /// The left encoder register as the robot reports it (glitches excluded).
        pub left_encoder_counts: u16,
        /// The right encoder register as the robot reports it (glitches excluded).
        pub right_encoder_counts: u16,
        /// OI mode of the simulated robot.
        pub oi_mode: u8,
        /// Bumps and wheel drops, as in packet 7.
        pub bumps_wheel_drops: u8,
        /// 1 while a client has the serial port open.
        pub client_connected: u8,
        /// Zero.
        pub reserved: u8,
    }
}

/// Values of [`Heartbeat::state`].
pub mod heartbeat_state {
    /// Started, inputs not seen yet.
    pub const STARTING: u8 = 0;
    /// Working.
    pub const RUNNING: u8 = 1;
    /// Working, but an input or the hardware is missing (e.g. the serial link is lost).
    pub const DEGRADED: u8 = 2;
    /// Shutting down.
    pub const STOPPING: u8 = 3;
    /// A warm standby: started, its ports open, waiting to be promoted (`RECKON_STANDBY`).
    pub const STANDBY: u8 = 4;

    /// A name for a state byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            STARTING => "starting",
            RUNNING => "running",
            DEGRADED => "degraded",
            STOPPING => "stopping",
            STANDBY => "standby",
            _ => "unknown",
        }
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

/// Values of [`ServiceStatusRow::state`].
pub mod service_state {
    /// Not started (yet, or by request).
    pub const STOPPED: u8 = 0;
    /// Spawned, waiting for its first heartbeat or sample.
    pub const STARTING: u8 = 1;
    /// Ready and alive.
    pub const RUNNING: u8 = 2;
    /// Dead, waiting out its backoff before the restart.
    pub const BACKOFF: u8 = 3;
    /// Being stopped.
    pub const STOPPING: u8 = 4;
    /// Gave up after too many restarts.
    pub const FAILED: u8 = 5;
    /// Ended and not restarted (policy `never`, or `on-failure` after a clean exit).
    pub const EXITED: u8 = 6;

    /// A name for a state byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            STOPPED => "stopped",
            STARTING => "starting",
            RUNNING => "running",
            BACKOFF => "backoff",
            STOPPING => "stopping",
            FAILED => "failed",
            EXITED => "exited",
            _ => "unknown",
        }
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

/// Values of [`ServiceStatusRow::sched_policy`].
pub mod sched_policy {
    /// `SCHED_OTHER`, time-sharing (also: not running).
    pub const OTHER: u8 = 0;
    /// `SCHED_BATCH`.
    pub const BATCH: u8 = 1;
    /// `SCHED_IDLE`.
    pub const IDLE: u8 = 2;
    /// `SCHED_FIFO`, realtime.
    pub const FIFO: u8 = 3;
    /// `SCHED_RR`, realtime.
    pub const RR: u8 = 4;

    /// A name for a policy byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            OTHER => "other",
            BATCH => "batch",
            IDLE => "idle",
            FIFO => "fifo",
            RR => "rr",
            _ => "unknown",
        }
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

/// Values of [`DaemonEvent::kind`].
pub mod event_kind {
    /// A service was spawned.
    pub const SPAWNED: u8 = 0;
    /// A service became ready.
    pub const READY: u8 = 1;
    /// A service's process ended.
    pub const EXITED: u8 = 2;
    /// A service stopped sending heartbeats and was killed.
    pub const HUNG: u8 = 3;
    /// A service is being restarted after its backoff.
    pub const RESTARTING: u8 = 4;
    /// A service exceeded its restart intensity.
    pub const FAILED: u8 = 5;
    /// The escalation of a failed service ran (e.g. safe stop).
    pub const ESCALATED: u8 = 6;
    /// A fault was injected by a tool.
    pub const FAULT_INJECTED: u8 = 7;
    /// An operator command (start, stop, restart, shutdown).
    pub const COMMAND: u8 = 8;
    /// Anything else worth a line in the log.
    pub const INFO: u8 = 9;
    /// Data was lost (e.g. a sequence gap the logger could not fill).
    pub const DATA_LOSS: u8 = 10;

    /// A name for a kind byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            SPAWNED => "spawned",
            READY => "ready",
            EXITED => "exited",
            HUNG => "hung",
            RESTARTING => "restarting",
            FAILED => "failed",
            ESCALATED => "escalated",
            FAULT_INJECTED => "fault-injected",
            COMMAND => "command",
            INFO => "info",
            DATA_LOSS => "data-loss",
            _ => "unknown",
        }
    }
}

/// Values of [`DaemonEvent::level`], as in foxglove_msgs/Log.
pub mod log_level {
    /// Debug.
    pub const DEBUG: u8 = 1;
    /// Info.
    pub const INFO: u8 = 2;
    /// Warning.
    pub const WARNING: u8 = 3;
    /// Error.
    pub const ERROR: u8 = 4;
    /// Fatal.
    pub const FATAL: u8 = 5;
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

/// Values of [`SimFault::kind`].
pub mod sim_fault_kind {
    /// Corrupt bytes on the serial line at `rate` per byte.
    pub const SERIAL_CORRUPT: u8 = 0;
    /// Drop bytes at `rate` per byte.
    pub const SERIAL_DROP: u8 = 1;
    /// Insert bytes at `rate` per byte.
    pub const SERIAL_INSERT: u8 = 2;
    /// Print `bat:` lines into the stream.
    pub const SERIAL_BAT_TEXT: u8 = 3;
    /// Make the port vanish.
    pub const SERIAL_UNPLUG: u8 = 4;
    /// Make encoder readings jump (glitch), `rate` per reading.
    pub const ENCODER_GLITCH: u8 = 5;
    /// Disturb the magnetic field (EMI burst).
    pub const COMPASS_EMI: u8 = 6;
    /// Fail I2C transactions at `rate`.
    pub const COMPASS_BUS_ERROR: u8 = 7;

    /// A name for a kind byte.
    pub fn name(value: u8) -> &'static str {
        match value {
            SERIAL_CORRUPT => "serial-corrupt",
            SERIAL_DROP => "serial-drop",
            SERIAL_INSERT => "serial-insert",
            SERIAL_BAT_TEXT => "serial-bat-text",
            SERIAL_UNPLUG => "serial-unplug",
            ENCODER_GLITCH => "encoder-glitch",
            COMPASS_EMI => "compass-emi",
            COMPASS_BUS_ERROR => "compass-bus-error",
            _ => "unknown",
        }
    }
}

wire_struct! {
    /// A fault for the simulator to inject, sent by `reckon fault`.
    #[type_name("reckon.SimFault")]
    #[schema("reckon_msgs/msg/SimFault")]
    pub struct SimFault {
        /// Common header.
        pub header: SampleHeader,
        /// Probability per byte or per reading, where the kind uses one.
        pub rate: f64,
        /// How long the fault lasts [ms].
        pub duration_ms: u32,
        /// See [`sim_fault_kind`].
        pub kind: u8,
        /// Zero.
        pub reserved: [u8; 3],
    }
}

/// Values of [`ControlRequest::operation`].
pub mod control_operation {
    /// Reply with the status only.
    pub const STATUS: u8 = 0;
    /// Start a stopped or failed service.
    pub const START: u8 = 1;
    /// Stop a service (it stays stopped).
    pub const STOP: u8 = 2;
    /// Stop and start a service.
    pub const RESTART: u8 = 3;
    /// Send a signal to a service's process (`signal`).
    pub const KILL: u8 = 4;
    /// SIGSTOP a service for `duration_ms`, then SIGCONT (unless the daemon restarted it).
    pub const HANG: u8 = 5;
    /// Stop every service and end the daemon.
    pub const SHUTDOWN: u8 = 6;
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
