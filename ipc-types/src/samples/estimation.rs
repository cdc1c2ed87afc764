//! The estimates: poses from dead reckoning and the EKF, with their rejections.

use super::SampleHeader;
use crate::layout::wire_struct;
use crate::wire_enum::wire_enum;
use iceoryx2::prelude::ZeroCopySend;

wire_enum! {
    /// Values of [`Pose::estimator`].
    pub mod estimator_kind as EstimatorKind {
        /// Corrected dead reckoning from the encoders alone.
        DEAD_RECKONING(DeadReckoning) = 0, "dead-reckoning";
        /// EKF: encoders fused with the compass.
        FUSED(Fused) = 1, "fused";
    }
}

wire_enum! {
    /// Values of [`Pose::last_rejection_reason`].
    pub mod rejection_reason as RejectionReason {
        /// Nothing rejected yet.
        NONE(None) = 0, "none";
        /// An increment beyond the physical bound (v_max·dt).
        PHYSICAL_BOUND(PhysicalBound) = 1, "physical-bound";
        /// An increment inconsistent with the commanded wheel speeds.
        COMMAND_MISMATCH(CommandMismatch) = 2, "command-mismatch";
        /// A persistent counter jump, taken as the new baseline.
        REBASELINED(Rebaselined) = 3, "rebaselined";
        /// A compass sample with a disturbed field.
        COMPASS_FIELD(CompassField) = 4, "compass-field";
        /// A compass sample outside the innovation gate.
        COMPASS_GATE(CompassGate) = 5, "compass-gate";
        /// A compass sample flagged invalid by its driver.
        COMPASS_INVALID(CompassInvalid) = 6, "compass-invalid";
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
