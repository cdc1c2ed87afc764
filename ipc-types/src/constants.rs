//! The robot's constants, each defined once, with its source.
//!
//! Everything else in reckon uses these by name. Sources: the iRobot Create 2 Open
//! Interface specification (2016), libcreate's `CREATE_2` model, and the seed paper
//! (Tan, Anglea, Wang), with the corrections recorded in `docs/design-notes.md`.

/// Wheel diameter [mm] (OI spec conversion formula; libcreate `CREATE_2`).
pub const WHEEL_DIAMETER_MM: f64 = 72.0;
/// Encoder counts per wheel revolution (OI spec; libcreate `V_3_TICKS_PER_REV`).
pub const COUNTS_PER_WHEEL_REV: f64 = 508.8;
/// Distance between the wheels' contact points [mm] (libcreate, pycreate2 `WHEEL_BASE`).
pub const WHEEL_BASE_MM: f64 = 235.0;
/// Diameter of the Create 2's round body [mm] (iRobot Create 2 Owner's Guide: 34 cm).
pub const BODY_DIAMETER_MM: f64 = 340.0;
/// Height of the Create 2's body [mm] (iRobot Create 2 Owner's Guide: 9.2 cm).
pub const BODY_HEIGHT_MM: f64 = 92.0;
/// Largest wheel speed the Drive Direct command accepts [mm/s] (OI spec).
pub const MAX_WHEEL_SPEED_MM_S: i16 = 500;
/// Time constant of the wheels' response to a speed command [s]: the simulator's motors lag
/// by it, and the estimator uses it to know which way a wheel still turns after its command
/// went to zero or changed sign (the encoders count in the commanded direction).
pub const MOTOR_TIME_CONSTANT_S: f64 = 0.05;
/// The wheel speed controller's resolution [mm/s] (OI spec: "steps of about 28.5 mm/s").
pub const WHEEL_SPEED_STEP_MM_S: f64 = 28.5;
/// Period of the Create 2 sensor stream [ns] (OI spec: "updates these values every 15 ms").
pub const STREAM_PERIOD_NS: u64 = 15_000_000;
/// Default serial rate of the Create 2 [baud] (OI spec).
pub const OI_BAUD: u32 = 115_200;
/// The encoder counters are one 16-bit register that wraps.
pub const ENCODER_MODULUS: u32 = 1 << 16;

/// Millimetres travelled per encoder count: π·72 / 508.8 = 0.444565 mm.
pub const MM_PER_COUNT: f64 = core::f64::consts::PI * WHEEL_DIAMETER_MM / COUNTS_PER_WHEEL_REV;
/// Encoder counts per millimetre (the paper's `d`, Eq. 1): 2.2494 counts/mm.
pub const COUNTS_PER_MM: f64 = COUNTS_PER_WHEEL_REV / (core::f64::consts::PI * WHEEL_DIAMETER_MM);
/// Counts of (ΔR − ΔL) per radian of robot rotation: d·b = 528.6 counts/rad.
/// (The paper's Eq. 2 gives 9.226 "counts/rad", which is counts per degree.)
pub const DIFF_COUNTS_PER_RAD: f64 = COUNTS_PER_MM * WHEEL_BASE_MM;

/// Range a wheel-diameter ratio calibration (E_d = D_R / D_L, UMBmark) may take: a Create 2
/// whose wheels differ by more than 5 % needs a mechanic, not a calibration.
pub const DIAMETER_RATIO_RANGE: (f64, f64) = (0.95, 1.05);
/// Range an effective-wheelbase scale (E_b = b_actual / b_nominal, UMBmark) may take: real
/// Create 2s read a 360° spin as about 420° (create_robot issue 84), a scale near 1.17.
pub const WHEELBASE_SCALE_RANGE: (f64, f64) = (0.8, 1.25);

/// The seed paper's Table I test runs: (commanded speed [mm/s], time [s]).
pub const TABLE_1_RUNS: [(f64, f64); 7] = [
    (75.0, 65.0),
    (75.0, 65.0),
    (100.0, 41.0),
    (100.0, 52.0),
    (50.0, 91.0),
    (50.0, 90.0),
    (150.0, 39.0),
];

/// Wraps an angle to (−π, π].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let mut wrapped = angle_rad % core::f64::consts::TAU;
    if wrapped > core::f64::consts::PI {
        wrapped -= core::f64::consts::TAU;
    } else if wrapped <= -core::f64::consts::PI {
        wrapped += core::f64::consts::TAU;
    }
    wrapped
}

/// Signed difference of two readings of a wrapping 16-bit counter.
#[inline]
pub const fn encoder_delta(current: u16, previous: u16) -> i16 {
    current.wrapping_sub(previous) as i16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derived_constants_match_design_md() {
        assert!((COUNTS_PER_MM - 2.2494).abs() < 1e-4);
        assert!((MM_PER_COUNT - 0.444565).abs() < 1e-6);
        assert!((DIFF_COUNTS_PER_RAD - 528.6).abs() < 0.1);
        // The paper's Ø is counts per degree of rotation: 3321.6 / 360.
        let per_degree = DIFF_COUNTS_PER_RAD * core::f64::consts::PI / 180.0;
        assert!((per_degree - 9.226).abs() < 1e-3);
    }

    #[test]
    fn encoder_delta_wraps_both_ways() {
        assert_eq!(encoder_delta(5, 65530), 11);
        assert_eq!(encoder_delta(65530, 5), -11);
        assert_eq!(encoder_delta(100, 100), 0);
    }
}
