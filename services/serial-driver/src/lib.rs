//! # reckon-serial-driver
//!
//! - [`oi`]: the Create 2 Open Interface codec (pure);
//! - [`ascii`]: the seed paper's Arduino line format (`heading,left,right`);
//! - [`core`]: the driver's decisions (dead-man timer, wheel-drop stop), fed times and samples.
//!
//! `main.rs` wires them to the serial port and iceoryx2.

pub mod ascii;
pub mod core;
pub mod oi;
