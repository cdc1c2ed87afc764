//! The simulator's command line.

use crate::compass::DeviceKind;
use clap::Parser;
use reckon_kit::CommonArgs;
use reckon_kit::cli::f64_in;
use std::path::PathBuf;

/// Simulated iRobot Create 2 on a pseudo-terminal (speaks the real Open Interface).
///
/// Example: reckon-sim --link /tmp/create2 --left-diameter-scale 1.004 --glitch-rate 0.01
#[derive(Debug, Parser)]
#[command(name = "reckon-sim", version)]
pub struct SimArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Stable path of the serial port (a symlink to the pty); default: `create2` in the stack's private run dir.
    #[arg(long)]
    pub link: Option<PathBuf>,
    /// Seed of every random choice: the same seed gives the same run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Do not quantise wheel speeds to ~28.5 mm/s steps.
    #[arg(long)]
    pub no_quantise: bool,
    /// Motor response time constant [s].
    #[arg(long, default_value_t = 0.05)]
    pub motor_lag_s: f64,
    /// Effective left wheel diameter / nominal (e.g. 1.004 drifts right).
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.2))]
    pub left_diameter_scale: f64,
    /// Effective right wheel diameter / nominal.
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.2))]
    pub right_diameter_scale: f64,
    /// Effective wheelbase / nominal: 1.03 turns 3 % less than the encoders say (a measured
    /// 360° spin is 350° in truth), as real Create 2s do.
    #[arg(long, default_value_t = 1.0, value_parser = f64_in(0.8, 1.25))]
    pub wheelbase_scale: f64,
    /// Carpet-like drift: the floor pushes the robot this fraction of the distance driven
    /// along --carpet-grain-deg, unseen by the encoders (0.001 = 1 mm per metre).
    #[arg(long, default_value_t = 0.0, value_parser = f64_in(0.0, 0.05))]
    pub carpet_drift: f64,
    /// Direction of the carpet's push in the world frame [deg] (ENU, 0 = the start heading).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true, value_parser = f64_in(-360.0, 360.0))]
    pub carpet_grain_deg: f64,
    /// Relative noise of wheel speed over the ground, per 15 ms step.
    #[arg(long, default_value_t = 0.0)]
    pub speed_noise: f64,
    /// Mean fraction of wheel rotation lost to slip.
    #[arg(long, default_value_t = 0.0)]
    pub slip: f64,
    /// Probability per reading and wheel of an encoder glitch (Table III-like jumps).
    #[arg(long, default_value_t = 0.0)]
    pub glitch_rate: f64,
    /// Fraction of glitches that persist.
    #[arg(long, default_value_t = 0.3)]
    pub persistent_glitch_fraction: f64,
    /// Initial left encoder register.
    #[arg(long, default_value_t = 0)]
    pub left_encoder_start: u16,
    /// Initial right encoder register.
    #[arg(long, default_value_t = 0)]
    pub right_encoder_start: u16,
    /// Probability per byte sent of a corrupted byte.
    #[arg(long, default_value_t = 0.0)]
    pub corrupt_rate: f64,
    /// Probability per byte sent of a dropped byte.
    #[arg(long, default_value_t = 0.0)]
    pub drop_rate: f64,
    /// Probability per byte sent of an extra inserted byte.
    #[arg(long, default_value_t = 0.0)]
    pub insert_rate: f64,
    /// Print the firmware's `bat:` telemetry lines while in Off mode.
    #[arg(long)]
    pub bat_text: bool,
    /// Unplug the port this many seconds after start (with --unplug-for-s).
    #[arg(long)]
    pub unplug_at_s: Option<f64>,
    /// How long an unplug lasts [s].
    #[arg(long, default_value_t = 2.0)]
    pub unplug_for_s: f64,
    /// Drive the paper's Table I run N (1–7) by itself: speed and time from Table I.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=7))]
    pub table1_test: Option<u8>,
    /// Unix socket of the simulated I2C bus; default: `i2c-1` in the stack's private run dir.
    #[arg(long)]
    pub i2c_socket: Option<PathBuf>,
    /// What answers on the I2C bus.
    #[arg(long, value_enum, default_value_t = DeviceKind::Hmc5883l)]
    pub compass_device: DeviceKind,
    /// Total earth field [gauss].
    #[arg(long, default_value_t = 0.5)]
    pub field_gauss: f64,
    /// Inclination (dip) of the earth field [deg].
    #[arg(long, default_value_t = 60.0)]
    pub inclination_deg: f64,
    /// Magnetic declination, east positive [deg].
    #[arg(long, default_value_t = 4.0)]
    pub declination_deg: f64,
    /// Hard-iron offset of the compass mount, x,y,z [gauss].
    #[arg(long, value_parser = parse_three, default_value = "0.12,-0.08,0.05")]
    pub hard_iron_gauss: [f64; 3],
    /// Soft iron of the mount on the horizontal axes, symmetric: xx,xy,yy.
    #[arg(long, value_parser = parse_three, default_value = "1.08,0.06,0.93")]
    pub soft_iron: [f64; 3],
    /// Noise per axis of one unaveraged compass sample [gauss].
    #[arg(long, default_value_t = 0.003)]
    pub compass_noise_gauss: f64,
    /// Field disturbance per ampere of motor current [gauss/A].
    #[arg(long, default_value_t = 0.02)]
    pub motor_disturbance_gauss_per_a: f64,
}

/// Three comma-separated numbers, e.g. `0.12,-0.08,0.05`.
pub fn parse_three(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|e| format!("{v:?}: {e}")))
        .collect::<Result<_, _>>()?;
    <[f64; 3]>::try_from(values.as_slice())
        .map_err(|_| format!("{} values; give three, comma-separated", values.len()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_numbers_or_a_clear_error() {
        assert_eq!(parse_three("0.12,-0.08, 0.05"), Ok([0.12, -0.08, 0.05]));
        assert!(parse_three("1,2").unwrap_err().contains("2 values"));
        assert!(parse_three("1,x,3").unwrap_err().contains("\"x\""));
    }
}
