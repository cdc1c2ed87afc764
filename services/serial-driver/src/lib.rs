//! # reckon-serial-driver
//!
//! - [`oi`]: the Create 2 Open Interface codec (pure);
//! - [`ascii`]: the seed paper's Arduino line format (`heading,left,right`);
//! - [`core`]: the driver's decisions (dead-man timer, wheel-drop stop, the link's health),
//!   fed times and samples;
//! - [`frames`]: a read's bytes into stamped sensor frames (pure);
//! - [`port`], [`reader`], [`commands`]: the I/O shell — the serial port and the two threads
//!   around it, wired by `main.rs`.

pub mod ascii;
pub mod commands;
pub mod core;
pub mod frames;
pub mod oi;
pub mod port;
pub mod reader;
