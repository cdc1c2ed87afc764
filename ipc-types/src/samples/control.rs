//! What the controller is asked to do: heading setpoints.

use super::SampleHeader;
use crate::layout::wire_struct;
use crate::wire_enum::wire_enum;
use iceoryx2::prelude::ZeroCopySend;

wire_enum! {
    /// Values of [`HeadingSetpoint::mode`].
    pub mod setpoint_mode as SetpointMode {
        /// Stop the robot.
        STOP(Stop) = 0, "stop";
        /// Hold `yaw_rad` while driving at `speed_mm_s`.
        HOLD_HEADING(HoldHeading) = 1, "hold-heading";
        /// Turn in place until the heading is `yaw_rad`, then stop.
        TURN_IN_PLACE(TurnInPlace) = 2, "turn-in-place";
        /// Spin in place with each wheel at `speed_mm_s` (positive = counter-clockwise) until the
        /// deadline, ignoring the heading (e.g. to calibrate the compass).
        SPIN(Spin) = 3, "spin";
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
