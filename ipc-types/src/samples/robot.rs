//! The robot: the Create 2's sensor frames and wheel commands, and the compass.

use super::SampleHeader;
use crate::layout::wire_struct;
use crate::wire_enum::wire_enum;
use iceoryx2::prelude::ZeroCopySend;

wire_enum! {
    /// The state of the serial link to the Create 2, in [`Create2Sensors::link_state`].
    pub mod link_state as LinkState {
        /// The port is not open yet.
        CONNECTING(Connecting) = 0, "connecting";
        /// Frames arrive and decode.
        UP(Up) = 1, "up";
        /// The port is open but no good frame arrived within the link timeout.
        SILENT(Silent) = 2, "silent";
        /// The port vanished or failed (EIO, unplug); the driver is reopening it.
        LOST(Lost) = 3, "lost";
    }
}

wire_enum! {
    /// Open Interface modes, as reported in packet 35 and in [`Create2Sensors::oi_mode`].
    pub mod oi_mode as OiMode {
        /// Off: listens only for Start.
        OFF(Off) = 0, "off";
        /// Passive: sensors only, actuators ignored.
        PASSIVE(Passive) = 1, "passive";
        /// Safe: full control with the safety reflexes.
        SAFE(Safe) = 2, "safe";
        /// Full: no reflexes.
        FULL(Full) = 3, "full";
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
