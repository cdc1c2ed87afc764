//! # reckon-compass-driver
//!
//! The HMC5883L magnetometer: [`hmc5883l`] (the driver, generic over embedded-hal 1.0 `I2c`),
//! [`sim_bus`] (I2C transactions over a Unix socket to the simulator), [`heading`] (calibration,
//! declination, ENU yaw), [`fit`] (hard- and soft-iron calibration from a spin) and [`config`]
//! (the `[compass]` table), [`acquisition`] (when to connect, poll and give up on the device),
//! all pure; [`service`] (the driver's loop around them: the I/O shell `main.rs` starts).

pub mod acquisition;
pub mod config;
pub mod fit;
pub mod heading;
pub mod hmc5883l;
pub mod service;
pub mod sim_bus;
