//! # reckon-serial-driver
//!
//! - [`oi`]: the Create 2 Open Interface codec (pure; the `reckon-create2-oi` crate, which the
//!   simulator shares);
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
/// The Open Interface codec (the `reckon-create2-oi` crate).
pub use reckon_create2_oi as oi;
pub mod port;
pub mod reader;
