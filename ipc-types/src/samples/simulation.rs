//! The simulator: its ground truth and the faults it is asked to inject.

use super::SampleHeader;
use crate::layout::wire_struct;
use crate::wire_enum::wire_enum;
use iceoryx2::prelude::ZeroCopySend;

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

wire_enum! {
    /// Values of [`SimFault::kind`].
    pub mod sim_fault_kind as SimFaultKind {
        /// Corrupt bytes on the serial line at `rate` per byte.
        SERIAL_CORRUPT(SerialCorrupt) = 0, "serial-corrupt";
        /// Drop bytes at `rate` per byte.
        SERIAL_DROP(SerialDrop) = 1, "serial-drop";
        /// Insert bytes at `rate` per byte.
        SERIAL_INSERT(SerialInsert) = 2, "serial-insert";
        /// Print `bat:` lines into the stream.
        SERIAL_BAT_TEXT(SerialBatText) = 3, "serial-bat-text";
        /// Make the port vanish.
        SERIAL_UNPLUG(SerialUnplug) = 4, "serial-unplug";
        /// Make encoder readings jump (glitch), `rate` per reading.
        ENCODER_GLITCH(EncoderGlitch) = 5, "encoder-glitch";
        /// Disturb the magnetic field (EMI burst).
        COMPASS_EMI(CompassEmi) = 6, "compass-emi";
        /// Fail I2C transactions at `rate`.
        COMPASS_BUS_ERROR(CompassBusError) = 7, "compass-bus-error";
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
